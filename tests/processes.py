"""Helpers for tests that run fglocal: a signalled child process, the CLI in-process."""

import signal


def default_sigint() -> None:
    """``preexec_fn`` that gives the child the default SIGINT. A shell without job control starts
    background commands with SIGINT ignored, the child inherits that, and Python then installs no
    KeyboardInterrupt handler, so a test's Ctrl-C would be lost (seen when CI ran in the background)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_cli(argv, capsys) -> tuple[int, str]:
    """``fglocal ARGV`` in-process: (exit code, what it printed on stderr); argparse's exits included."""
    from fglocal.cli.main import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err
