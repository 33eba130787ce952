"""One exception root for fglocal, one subclass per concern.

The CLI catches :class:`FglocalError`, prints its one-line message and exits 1; anything else
is a bug and shows a traceback.
"""


class FglocalError(Exception):
    """Root of every error fglocal raises on purpose. The message says what is wrong and how to fix it."""


class InputError(FglocalError, ValueError):
    """A file, field or array given by the caller is malformed (names the field and the fix)."""


class ProblemError(FglocalError, ValueError):
    """The measurements are well formed but cannot determine a solution (too few, degenerate)."""


class SolverError(FglocalError, RuntimeError):
    """A numerical stage failed in a way that no fallback could recover."""
