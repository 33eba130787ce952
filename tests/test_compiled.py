"""Ctrl-C during a compiled kernel stays a KeyboardInterrupt (fglocal.core.compiled)."""

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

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


# --------------------------------------------------------------------------- when kernels run compiled (issue 22)


class _FakeDispatcher:
    """A numba dispatcher's surface as :class:`Kernel` uses it: ``overloads`` and a call."""

    def __init__(self):
        self.overloads: dict = {}

    def __call__(self, *args):
        return "compiled"


def _policy(monkeypatch, cached: bool, mode: str = "auto"):
    from fglocal.core import compiled

    monkeypatch.setattr(compiled, "_MODE", mode)
    monkeypatch.setattr(compiled, "in_numba_cache", lambda dispatcher: cached)
    return compiled.Kernel(_FakeDispatcher(), cached_calls=3, compile_calls=10, reference=lambda *args: "numpy")


def test_auto_runs_numpy_until_a_cached_kernel_pays(monkeypatch):
    kern = _policy(monkeypatch, cached=True)
    assert [kern() for _ in range(5)] == ["numpy", "numpy", "compiled", "compiled", "compiled"]


def test_auto_compiles_an_uncached_kernel_only_once_the_compile_pays(monkeypatch):
    kern = _policy(monkeypatch, cached=False)
    assert [kern() for _ in range(11)] == ["numpy"] * 9 + ["compiled"] * 2


def test_announced_calls_apply_the_policy_ahead(monkeypatch):
    """compiled.expected_calls(n) (a network of n agents): a cached kernel that n calls would pay
    for runs compiled from its first call; an uncached one still waits for its compile threshold;
    the announcement ends with the block."""
    from fglocal.core import compiled

    kern = _policy(monkeypatch, cached=True)
    with compiled.expected_calls(5):
        assert kern() == "compiled"
    kern = _policy(monkeypatch, cached=False)
    with compiled.expected_calls(5):
        assert [kern() for _ in range(6)] == ["numpy"] * 4 + ["compiled"] * 2  # 5 announced + the 5th call reach 10
    kern = _policy(monkeypatch, cached=True)
    assert kern() == "numpy"  # no announcement outside the block


def test_a_kernel_compiled_in_this_process_runs_compiled_at_once(monkeypatch):
    kern = _policy(monkeypatch, cached=False)
    kern.dispatcher.overloads["sig"] = object()
    assert kern() == "compiled"


@pytest.mark.parametrize("mode, expected", [("always", "compiled"), ("never", "numpy")])
def test_the_mode_overrides_the_policy(monkeypatch, mode, expected):
    kern = _policy(monkeypatch, cached=True, mode=mode)
    assert {kern() for _ in range(20)} == {expected}


def test_a_bad_mode_is_one_line_naming_the_variable(monkeypatch):
    from fglocal.core import compiled
    from fglocal.errors import InputError

    monkeypatch.setattr(compiled, "_MODE", None)
    monkeypatch.setenv("FGLOCAL_COMPILED", "sometimes")
    with pytest.raises(InputError, match=r"FGLOCAL_COMPILED must be one of auto, always, never \(or unset it for auto\), got 'sometimes'"):
        compiled.get_mode()
    with pytest.raises(InputError, match="compiled mode must be one of auto, always, never, got 'fast'"):
        compiled.set_mode("fast")


def test_the_range_terms_reference_is_the_kernel(rng):
    """The numpy form the factors run until the kernel pays: the kernel's distances and columns,
    a zero range (row 0) included, with and without the Jacobian."""
    import numpy as np

    from fglocal.core.so3 import random_rotation
    from fglocal.factors.range_kernel import range_terms, range_terms_numpy

    rot, trans = random_rotation(rng), rng.normal(scale=300.0, size=3)
    ref, local = rng.normal(scale=500.0, size=(9, 3)), rng.normal(scale=500.0, size=(9, 3))
    ref[4] = rot @ local[4] + trans
    for columns in (np.arange(6), np.array([2, 6, 7, 8]), np.array([2, 6, 7])):
        for want in (True, False):
            numpy_dist, numpy_jac = range_terms_numpy(rot, trans, ref, local, columns, 0.25, want)  # a range scale error k = 0.25
            dist, jac = range_terms(rot, trans, ref, local, columns, 0.25, want)  # compiled (conftest: always)
            np.testing.assert_allclose(numpy_dist, dist, rtol=1e-14, atol=1e-9)
            np.testing.assert_allclose(numpy_jac, jac, rtol=1e-12, atol=1e-12)
            assert numpy_jac.shape == jac.shape


def test_every_kernel_has_one_specialisation(rng):
    """Fortran-order and read-only arrays (gtsam's matrices, frozen problems) reach each kernel as
    C-contiguous ones: the pipeline's solves with every model and calibration compile each once
    (the range factor had two, the region's poses two, before issue 22)."""
    import numpy as np

    from fglocal.factors.range_kernel import range_terms
    from fglocal.pipeline.compile import compile_kernels

    report = compile_kernels()
    rot = np.asfortranarray(np.eye(3))
    trans = np.zeros(3)
    trans.flags.writeable = False
    range_terms(rot, trans, rng.normal(size=(7, 3)), rng.normal(size=(7, 3)), np.arange(6), 0.0, True)
    assert report.specialisations == {name: 1 for name in report.specialisations}
    assert len(range_terms.dispatcher.overloads) == 1


def test_a_first_solve_compiles_nothing(tmp_path):
    """`fglocal solve` on the real flight with an empty numba cache, as after a fresh install: it
    answers on the numpy references and leaves the cache empty (before issue 22 it compiled every
    kernel, about a minute)."""
    import os

    cache = tmp_path / "numba_cache"
    cache.mkdir()
    env = dict(os.environ, FGLOCAL_COMPILED="auto", NUMBA_CACHE_DIR=str(cache))
    flight = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
    out = subprocess.run([sys.executable, "-m", "fglocal", "solve", str(flight), "--json", str(tmp_path / "x.json")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "agent uav2: ambiguous" in out.stdout
    assert not [p for p in cache.rglob("*") if p.is_file()]


def test_the_cache_lookup_sees_every_compiled_kernel(capsys):
    """`fglocal compile` fills numba's cache and :func:`in_numba_cache` finds each kernel there
    (numba's internals it reads: if they moved, auto mode would compile instead of loading)."""
    from fglocal.cli.main import main
    from fglocal.core.compiled import in_numba_cache
    from fglocal.pipeline.compile import KERNELS

    assert main(["compile"]) == 0
    assert capsys.readouterr().out.startswith("compiled or loaded in ")
    assert {name: in_numba_cache(k.dispatcher) for name, k in KERNELS.items()} == {name: True for name in KERNELS}
