"""The ``fglocal`` command: a thin layer that turns arguments into library calls, one module per
command (:mod:`fglocal.cli.solve`, ``simulate``, ``sweep``, ``plan``).

Known errors (:class:`fglocal.errors.FglocalError`) print one line on stderr and exit 1; bad
arguments one line and exit 2; Ctrl-C one line and exit 130; anything else is a bug and shows its
traceback.
"""

from __future__ import annotations

import sys

from fglocal.cli import plan, simulate, solve, sweep
from fglocal.cli.common import Parser
from fglocal.errors import FglocalError

COMMANDS = (solve, simulate, sweep, plan)


def build_parser() -> Parser:
    from fglocal import __version__

    parser = Parser(prog="fglocal", description="Factor-graph localization from distance-only measurements.")
    parser.add_argument("--version", action="version", version=f"fglocal {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return args.run(args)
    except FglocalError as exc:
        print(f"fglocal: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("fglocal: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
