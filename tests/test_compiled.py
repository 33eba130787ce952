"""Ctrl-C during a compiled kernel stays a KeyboardInterrupt (fglocal.core.compiled)."""

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from fglocal.core.compiled import interruptible
from tests.processes import default_sigint


def _boxing_interrupted():
    """What numba raises when a pending SIGINT is handled while it boxes a kernel's results."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as interrupt:
        raise SystemError("<function _numba_unpickle> returned a result with an exception set") from interrupt


def test_a_system_error_caused_by_an_interrupt_is_the_interrupt():
    with pytest.raises(KeyboardInterrupt):
        interruptible(_boxing_interrupted)()


def test_other_system_errors_pass_through():
    def broken():
        raise SystemError("something else")

    with pytest.raises(SystemError, match="something else"):
        interruptible(broken)()
    assert interruptible(lambda x: x + 1)(1) == 2


LOOP = textwrap.dedent("""
    import warnings
    import numpy as np
    from fglocal import RangeProblem
    from fglocal.core.normalization import Normalization
    from fglocal.initialization.sdp import SdpSettings, lifted_cost, solve_relaxation_matrix
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(0)
    ref, local = rng.uniform(-800, 800, (12, 3)), rng.uniform(-300, 300, (12, 3))
    problem = RangeProblem(ref, local, np.linalg.norm(local + [900.0, 100.0, 50.0] - ref, axis=1) + rng.normal(size=12), sigma_m=1.0)
    cost = lifted_cost(problem, Normalization.for_problem(problem))
    solve_relaxation_matrix(cost, SdpSettings())
    print("ready", flush=True)
    try:
        while True:  # the compiled interior-point loop, which returns arrays, back to back
            solve_relaxation_matrix(cost, SdpSettings())
    except KeyboardInterrupt:
        print("interrupted")
""")

def test_ctrl_c_during_solves_is_a_keyboard_interrupt():
    """SIGINT at five points of back-to-back SDP solves (most land in the compiled loop): always a
    clean KeyboardInterrupt, never numba's SystemError (18 of 20 such runs raised it before)."""
    outcomes = []
    for delay in (0.05, 0.13, 0.21, 0.29, 0.37):
        child = subprocess.Popen([sys.executable, "-c", LOOP], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        time.sleep(delay)
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=60)
        outcomes.append((out.strip(), err.strip().splitlines()[-1:] if err.strip() else []))
    assert all(o == ("interrupted", []) for o in outcomes), outcomes
