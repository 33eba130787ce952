"""Python entry points of the numba kernels: compiled only once they pay for themselves, and Ctrl-C
stays a KeyboardInterrupt.

*When to compile (issue 22).* Compiling every kernel costs about a minute of CPU on a fresh
install, loading them from numba's cache about 0.1 s each, and one solve saves a few milliseconds
per kernel: a single `fglocal solve` is faster on the numpy references. So each :class:`Kernel`
counts its calls in the process and runs compiled from the call at which the compiled form has
paid for itself: ``cached_calls`` when numba's cache already holds it (a load), ``compile_calls``
when it would compile (the kernels' figures are beside their decorators). The call sites keep
their numpy reference and ask :meth:`Kernel.ready`. ``FGLOCAL_COMPILED`` (or :func:`set_mode`)
overrides the policy: ``always`` (every call compiled, the tests and benchmarks), ``never``
(numpy only), ``auto`` (the default). ``fglocal compile`` fills the cache ahead of use.

*Ctrl-C.* A kernel that returns arrays runs Python code while boxing its results (numba unpickles
the array types there). A SIGINT that arrived during the compiled loop is handled at that point,
and the KeyboardInterrupt raised inside the boxing comes out as ``SystemError: ... returned a
result with an exception set`` (seen from a sweep interrupted mid-solve). :func:`interruptible`
re-raises the KeyboardInterrupt (or its SIGTERM subclass) found in that chain, so the callers'
clean-up and the command line's exit codes see what happened.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Callable, Iterator

import numpy as np

from fglocal.core.options import CompileMode

_MODE: str | None = None  # None: read FGLOCAL_COMPILED at the first kernel call


def set_mode(mode: str) -> str:
    """Set when kernels run compiled (``auto``, ``always`` or ``never``); returns the previous mode."""
    global _MODE
    mode = CompileMode.parse(mode, "compiled mode")
    previous, _MODE = get_mode(), mode
    return previous


def get_mode() -> str:
    """The current policy (see :func:`set_mode`; at first ``FGLOCAL_COMPILED``, default auto)."""
    global _MODE
    if _MODE is None:
        mode = os.environ.get("FGLOCAL_COMPILED", "").strip().lower() or "auto"
        _MODE = CompileMode.parse(mode, "FGLOCAL_COMPILED", " (or unset it for auto)")
    return _MODE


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


def in_numba_cache(dispatcher) -> bool:
    """Does numba's on-disk cache hold a compiled form of ``dispatcher`` for this source and
    machine? Reads the cache's index only (numba's internals; False when they change)."""
    try:
        cache = dispatcher._cache
        current = cache._index_key(None, dispatcher.targetctx.codegen())[1:]
        return any(key[1:] == current for key in cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - an internal API that moved: behave as if not cached
        return False


class Kernel:
    """A numba kernel's entry point: interruptible calls on C-contiguous arrays (one specialisation
    per kernel), and :meth:`ready` (the policy above).

    ``reference``: a function with the kernel's signature and results that :meth:`__call__` runs
    instead of the compiled form until :meth:`ready` (None: calls are always compiled and the
    caller asks :meth:`ready` to pick its own numpy path).
    """

    def __init__(self, dispatcher, cached_calls: int, compile_calls: int, reference: Callable | None = None):
        self.dispatcher = dispatcher
        self.cached_calls = cached_calls
        self.compile_calls = compile_calls
        self.reference = reference
        self.calls = 0
        self._compiled = False
        self._cached: bool | None = None  # in numba's cache? (looked up once)
        self._call = interruptible(dispatcher)
        functools.update_wrapper(self, dispatcher)

    def ready(self) -> bool:
        """Should this call run compiled? Counts the call (``auto``)."""
        mode = get_mode()
        if mode != "auto":
            return mode == "always"
        if not self._compiled:
            self.calls += 1
            calls = self.calls + _EXPECTED_CALLS  # the calls this one is counted with, the announced ones included
            if self.dispatcher.overloads:  # compiled in this process already
                self._compiled = True
            elif calls >= self.compile_calls:
                self._compiled = True
            elif calls >= self.cached_calls:
                if self._cached is None:
                    self._cached = in_numba_cache(self.dispatcher)
                self._compiled = self._cached
        return self._compiled

    def __call__(self, *args):
        if self.reference is not None and not self.ready():
            return self.reference(*args)
        return self._call(*_one_layout(args))


_EXPECTED_CALLS = 0


@contextlib.contextmanager
def expected_calls(calls: int) -> Iterator[None]:
    """Announce that the block will call each kernel about ``calls`` times more (a network of that
    many agents, a chunk of them in a worker): :meth:`Kernel.ready` counts them as made, so a
    kernel that will pay for itself runs compiled from its first call instead of after its
    threshold's worth of numpy calls (the policy above, applied ahead)."""
    global _EXPECTED_CALLS
    previous, _EXPECTED_CALLS = _EXPECTED_CALLS, max(_EXPECTED_CALLS, int(calls))
    try:
        yield
    finally:
        _EXPECTED_CALLS = previous


def _one_layout(args: tuple) -> list:
    """Every array C-contiguous, aligned and writeable (a copy where it is not: ``flags.carray``):
    numba compiles a specialisation per layout and read-only flag, so gtsam's Fortran-order
    matrices or a read-only view would each cost another compile of the same kernel (2 us per
    call for 7 arguments)."""
    return [a if type(a) is not _NDARRAY or a.flags.carray else np.array(a, order="C") for a in args]


_NDARRAY = np.ndarray


def kernel(cached_calls: int, compile_calls: int, reference: Callable | None = None):
    """Decorator over ``numba.njit(...)(f)``: a :class:`Kernel` with these thresholds."""

    def wrap(dispatcher) -> Kernel:
        return Kernel(dispatcher, cached_calls, compile_calls, reference)

    return wrap
