"""Helpers for tests that signal a child process."""

import signal


def default_sigint() -> None:
    """``preexec_fn`` that gives the child the default SIGINT. A shell without job control starts
    background commands with SIGINT ignored, the child inherits that, and Python then installs no
    KeyboardInterrupt handler, so a test's Ctrl-C would be lost (seen when CI ran in the background)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
