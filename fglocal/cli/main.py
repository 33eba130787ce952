"""The ``fglocal`` command: a thin layer that turns arguments into library calls, one module per
command (:mod:`fglocal.cli.solve`, ``track``, ``simulate``, ``sweep``, ``plan``, ``compiling``).

Known errors (:class:`fglocal.errors.FglocalError`) print one line on stderr and exit 1; bad
arguments one line and exit 2; Ctrl-C one line and exit 130; anything else is a bug and shows its
traceback.
"""

from __future__ import annotations

import signal
import sys

from fglocal.cli import compiling, plan, simulate, solve, sweep, track
from fglocal.cli.common import Parser
from fglocal.errors import FglocalError

COMMANDS = (solve, track, simulate, sweep, plan, compiling)


def build_parser() -> Parser:
    from fglocal import __version__

    parser = Parser(prog="fglocal", description="Factor-graph localization from distance-only measurements.")
    parser.add_argument("--version", action="version", version=f"fglocal {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.add_parser(commands)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same clean-up runs (workers stopped, trials kept)."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        args = build_parser().parse_args(argv)
        code = args.run(args)
    except FglocalError as exc:
        print(f"fglocal: error: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt as exc:
        print("fglocal: terminated" if isinstance(exc, Terminated) else "fglocal: interrupted", file=sys.stderr)
        code = 143 if isinstance(exc, Terminated) else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return code


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
