"""Python entry points of the numba kernels: Ctrl-C stays a KeyboardInterrupt.

A kernel that returns arrays runs Python code while boxing its results (numba unpickles the array
types there). A SIGINT that arrived during the compiled loop is handled at that point, and the
KeyboardInterrupt raised inside the boxing comes out as ``SystemError: ... returned a result with
an exception set`` (seen from a sweep interrupted mid-solve). :func:`interruptible` re-raises the
KeyboardInterrupt (or its SIGTERM subclass) found in that chain, so the callers' clean-up and the
command line's exit codes see what happened.
"""

from __future__ import annotations

import functools


def interruptible(kernel):
    """``kernel`` (a numba dispatcher) behind a wrapper that turns a SystemError caused by a pending
    KeyboardInterrupt back into that KeyboardInterrupt."""

    @functools.wraps(kernel)
    def call(*args):
        try:
            return kernel(*args)
        except SystemError as exc:
            cause: BaseException | None = exc
            while cause is not None and not isinstance(cause, KeyboardInterrupt):
                cause = cause.__cause__ or cause.__context__
            if cause is None:
                raise
            raise cause from None

    return call
