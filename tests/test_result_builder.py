"""The one result builder (AgentResult.compose): its rule of what a result may report, and that
every solver's result comes through it (one agent, planning, failures)."""

import numpy as np
import pytest

import fglocal
from fglocal.core.findings import Code, Effect, Finding
from fglocal.pipeline.result import AgentResult, CalibrationPart, DiagnosticsPart, FitPart, PosePart, Status, UncertaintyPart

LOCAL = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 1.0], [0.0, 10.0, 2.0], [5.0, 5.0, 8.0]])
ROT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
TRANS = np.array([100.0, -50.0, 20.0])


def _compose(status: Status, findings=(), **parts):
    return AgentResult.compose("a", status, "why", num_measurements=4, model="6dof", dof=8,
                               pose=PosePart(ROT, TRANS, LOCAL), fit=FitPart(np.array([0.1, -0.2, 0.3, 0.0]), 0.5, 0.5, False),
                               calibration=CalibrationPart(True, 0.7, 0.04, True, 1e-3, 1e-8),
                               uncertainty=UncertaintyPart(np.eye(6) * 1e-4, np.eye(6) * 1e-4), diagnostics=DiagnosticsPart(tuple(findings)),
                               **parts)


def test_a_determined_result_reports_every_part():
    r = _compose(Status.OK)
    assert np.allclose(r.waypoints_world_m, LOCAL @ ROT.T + TRANS)
    assert r.cost == pytest.approx(0.5 * np.sum((np.array([0.1, -0.2, 0.3, 0.0]) / 0.5) ** 2))
    assert r.residual_rms_m == pytest.approx(np.sqrt(np.mean(np.array([0.1, -0.2, 0.3, 0.0]) ** 2)))
    assert r.range_bias_m == 0.7 and r.range_bias_sigma_m == pytest.approx(0.2) and r.range_scale_sigma == pytest.approx(1e-4)
    assert r.world_sigmas is not None and r.world_sigmas.waypoint_sigma_m.shape == (4, 3)  # computed from the covariance


@pytest.mark.parametrize("status, findings", [
    (Status.UNOBSERVABLE, ()),
    (Status.INCONSISTENT, (Finding(Code.INCONSISTENT_RANGES, "impossible"),)),
])
def test_what_the_geometry_does_not_fix_is_withheld(status, findings):
    r = _compose(status, findings)
    withheld = [r.world_R_local, r.world_t_local, r.covariance, r.model_covariance, r.world_sigmas, r.waypoints_world_m,
                r.range_bias_m, r.range_bias_sigma_m, r.range_scale, r.range_scale_sigma, r.region]
    assert all(v is None for v in withheld) and r.alternatives == ()
    assert r.residuals_m is not None and r.cost is not None  # the fit itself is data, always reported


def test_warnings_are_the_notes_and_the_warning_findings():
    warning = Finding(Code.REFINEMENT_CAP, "capped")
    assert warning.effect == Effect.WARNING
    r = _compose(Status.OK, (warning,), )
    assert r.warnings == ("capped",)
    failed = AgentResult.failed("a", "no estimate", 3)
    assert failed.status == Status.FAILED and failed.warnings == ("no estimate",) and failed.world_R_local is None and failed.cost is None


def test_solvers_build_through_the_one_builder(monkeypatch):
    calls = []
    original = AgentResult.compose.__func__

    def spy(cls, *args, **kwargs):
        calls.append(args[0])
        return original(cls, *args, **kwargs)

    monkeypatch.setattr(AgentResult, "compose", classmethod(spy))
    scenario = fglocal.simulate(12, snr_db=40, seed=3)
    fglocal.solve_agent(scenario.problem(), fglocal.SolveParams(region=None))
    assert len(calls) == 1
    from fglocal.network.simulation import simulate_network
    from fglocal.network.solver import NetworkParams, solve_network

    calls.clear()
    problem, _ = simulate_network(np.random.default_rng(0), {"a": 10, "b": 10}, sigma_m=1.0)
    solve_network(problem, NetworkParams(workers=1, region=None))
    assert sorted(calls) == ["a", "a", "b", "b"]  # its own initialization (solve_rigid), then its joint result


def test_no_module_but_the_builder_calls_the_constructor():
    import ast
    from pathlib import Path

    root = Path(fglocal.__file__).parent
    callers = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "AgentResult":
                callers.append(str(path.relative_to(root)))
    assert callers == [], callers  # result.py builds through cls(...)
