"""The capability matrix (issue 20): every entry point {solve, track, plan, sweep, network} against
every option {4dof, planar, robust, bias, scale, drift, region}. Each cell either works or is
refused in one line with its reason; this file holds the table and checks every cell.

A working rigid cell is checked three ways on seeded problems whose truth is one of the model's
poses (tests.test_models.model_problem):
  * noise-free recovery: the truth back to named tolerances;
  * covariance: the reported model covariance (and the calibration's variances) equal
    sigma^2 (J^T J)^-1 with J the central-difference Jacobian of the ranges in the model's
    parameters and the calibration (d = (1 + k) |p - x| + b: columns 1 and |p - x|), computed here;
  * coverage: on a small seeded batch at sigma 3 m, the share of true waypoints inside the
    reported 95 % region (the Gaussian ellipsoid where no region is reported) is at least
    COVERAGE_FLOOR (10 problems x 20 waypoints; the waypoints of one problem are correlated, so
    the band is wide: a 95 % region at 85 % or less on this batch would be a failure).
A plan reports the covariance it predicts, not an estimate: its cells are checked on the
covariance (the predicted bound at the assumed transform). A sweep cell runs solve_rigid on its
trial and is checked on the record's recovery at 160 dB and its region coverage. Drift cells
and network cells are checked by the tests named in the table (noise-free recovery and the
covariance against numerical sigma^2 (J^T J)^-1 there too; tests/test_drift.py,
tests/test_drift_regions.py, tests/test_planning.py, tests/test_sweep.py, tests/test_network*.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

import fglocal
from fglocal.core.measurement import range_geometry
from fglocal.core.problem import Trajectories
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.models import get_model
from fglocal.planning.plan import PlanParams, plan_agent
from tests.processes import run_cli
from tests.test_models import _numerical_jacobian, model_problem

COVERAGE_FLOOR = 0.85
BATCH, BATCH_N, BATCH_SIGMA_M = 10, 20, 3.0
COVARIANCE_REL = 1e-4  # central differences in the parameters limit the agreement to ~1e-6
RECOVERY_ROTATION_RAD, RECOVERY_TRANSLATION_REL = 1e-6, 1e-6

#: option -> the SolveParams it sets (the 6-DOF least-squares baseline otherwise)
OPTIONS = {
    "4dof": dict(model="4dof"), "planar": dict(model="planar"), "robust": dict(robust="huber"),
    "bias": dict(estimate_bias=True), "scale": dict(estimate_scale=True), "region": dict(),
}
#: (entry point, option) -> how the cell is checked here ("rigid": the three checks above, "plan": the
#: covariance, "sweep": recovery and coverage) or the test that checks it
MATRIX = {
    **{("solve", o): "rigid" for o in OPTIONS}, ("solve", "drift"): "tests/test_drift.py",
    **{("track", o): "rigid" for o in OPTIONS}, ("track", "drift"): "refused",
    **{("plan", o): "plan" for o in OPTIONS}, ("plan", "drift"): "tests/test_planning.py",
    **{("sweep", o): "sweep" for o in OPTIONS}, ("sweep", "drift"): "tests/test_sweep.py",
    ("network", "region"): "tests/test_network_regions.py", ("network", "4dof"): "tests/test_network_models.py",
    ("network", "planar"): "tests/test_network_models.py", ("network", "bias"): "tests/test_network_models.py",
    ("network", "scale"): "tests/test_network_models.py", ("network", "robust"): "tests/test_network_robust.py",
    ("network", "drift"): "refused",
}
#: refused cells: the command and a phrase of its one-line reason
REFUSALS = {
    ("track", "drift"): (["track", "{flight}", "--ins-drift"], "adds a pose variable with every waypoint"),
    ("network", "drift"): (["solve", "{flight}", "--network", "--ins-drift"], "the joint graph holds one rigid frame per agent"),
}


def _params(option: str, **extra) -> fglocal.SolveParams:
    return fglocal.SolveParams(**OPTIONS[option], **extra)


def _truth_calibration(option: str) -> tuple[float, float]:
    return (4.0 if option == "bias" else 0.0), (0.01 if option == "scale" else 0.0)


def _problem(option: str, seed: int, sigma_m: float, n: int = BATCH_N):
    """A seeded problem of the option's model with the option's true calibration: (problem, R, T)."""
    params = _params(option)
    problem, rot, trans = model_problem(params.model, np.random.default_rng(seed), n)
    bias, scale = _truth_calibration(option)
    exact = (1.0 + scale) * range_geometry(rot, trans, problem.ref_position_m, problem.local_position_m)[1] + bias
    noise = sigma_m * np.random.default_rng([seed, 1]).normal(size=n)
    ranges = np.abs(exact + noise)
    return dataclasses.replace(problem, range_m=ranges, sigma_m=np.full(n, sigma_m) if sigma_m > 0 else None), rot, trans


def _solve(entry: str, problem, params) -> fglocal.AgentResult:
    if entry == "solve":
        return fglocal.solve_agent(problem, params)
    tracker = fglocal.RangeTracker(params=params)
    sigma = None if problem.sigma_m is None else np.broadcast_to(problem.sigma_m, (problem.num_measurements,))
    for k in range(problem.num_measurements):
        tracker.add(problem.ref_position_m[k], problem.local_position_m[k], float(problem.range_m[k]), t=float(k),
                    sigma_m=None if sigma is None else float(sigma[k]))
    return tracker.finalize()["agent"]


def _jacobian(model, problem, rot, trans, scale: float, calibration) -> np.ndarray:
    """d ranges / d (model parameters, free calibration) by central differences: d/dtheta of
    (1 + k) |p - x| + b is (1 + k) times the distance's, then the columns 1 (b) and |p - x| (k)."""
    columns = [(1.0 + scale) * _numerical_jacobian(model, problem, rot, trans)]
    distance = range_geometry(rot, trans, problem.ref_position_m, problem.local_position_m)[1]
    if calibration.bias:
        columns.append(np.ones((problem.num_measurements, 1)))
    if calibration.scale:
        columns.append(distance[:, None])
    return np.hstack(columns)


def _check_covariance(result, problem, params, sigma_m: float) -> None:
    model = params.model
    scale = result.range_scale or 0.0
    jac = _jacobian(model, problem, result.world_R_local, np.asarray(result.world_t_local), scale, params.calibration)
    expected = sigma_m**2 * np.linalg.inv(jac.T @ jac)
    block = expected[:model.dof, :model.dof]
    assert np.linalg.norm(result.model_covariance - block) < COVARIANCE_REL * np.linalg.norm(block)
    extra = np.diagonal(expected)[model.dof:]
    names = params.calibration.names
    for name, variance in zip(names, extra):
        sigma = result.range_bias_sigma_m if name == "bias" else result.range_scale_sigma
        assert sigma == pytest.approx(np.sqrt(variance), rel=COVARIANCE_REL), name


def _inside(result, waypoints: np.ndarray) -> np.ndarray:
    if result.region is not None:
        return result.region.contains_waypoints(waypoints)
    dims = get_model(result.model).waypoint_dims
    d = (waypoints - result.waypoints_world_m)[:, :dims]
    cov = result.world_sigmas.waypoint_covariance_m2[:, :dims, :dims]
    return np.einsum("ni,nij,nj->n", d, np.linalg.inv(cov), d) <= stats.chi2.ppf(0.95, dims)


def _coverage(entry: str, option: str) -> float:
    inside = []
    for seed in range(BATCH):
        problem, rot, trans = _problem(option, 100 + seed, BATCH_SIGMA_M)
        result = _solve(entry, problem, _params(option))
        if result.world_R_local is None:
            inside.append(np.zeros(problem.num_measurements, bool))  # no estimate: nothing covered
            continue
        truth = problem.local_position_m @ rot.T + trans
        inside.append(_inside(result, truth))
    return float(np.mean(np.concatenate(inside)))


RIGID = sorted(cell for cell, how in MATRIX.items() if how == "rigid")


@pytest.mark.parametrize("entry, option", RIGID, ids=[f"{e}-{o}" for e, o in RIGID])
def test_a_rigid_cell_recovers_has_the_information_covariance_and_covers(entry, option):
    params = _params(option)
    exact, rot, trans = _problem(option, 7, 0.0)
    result = _solve(entry, exact, params)
    assert result.world_R_local is not None, result.status_reason
    assert geodesic_angle_rad(result.world_R_local, rot) < RECOVERY_ROTATION_RAD
    assert np.linalg.norm(result.world_t_local - trans) < RECOVERY_TRANSLATION_REL * (1.0 + np.linalg.norm(trans)) * 1e3
    bias, scale = _truth_calibration(option)
    if params.estimate_bias:
        assert result.range_bias_m == pytest.approx(bias, abs=1e-5)
    if params.estimate_scale:
        assert result.range_scale == pytest.approx(scale, abs=1e-8)
    noisy, _, _ = _problem(option, 8, BATCH_SIGMA_M)
    _check_covariance(_solve(entry, noisy, params), noisy, params, BATCH_SIGMA_M)
    assert _coverage(entry, option) >= COVERAGE_FLOOR


PLANS = sorted(cell for cell, how in MATRIX.items() if how == "plan")


@pytest.mark.parametrize("entry, option", PLANS, ids=[f"{e}-{o}" for e, o in PLANS])
def test_a_plan_cell_predicts_the_information_bound(entry, option):
    params = _params(option)
    problem, rot, trans = _problem(option, 9, 0.0)
    yaw, pitch, roll = Rotation.from_matrix(rot).as_euler("ZYX", degrees=True)
    if params.model.name != "6dof":
        pitch = roll = 0.0
    plan = PlanParams(sigma_m=BATCH_SIGMA_M, model=params.model, yaw_deg=yaw, pitch_deg=pitch, roll_deg=roll, translation_m=tuple(trans),
                      estimate_bias=params.estimate_bias, estimate_scale=params.estimate_scale, robust=params.robust,
                      region_trials=3 if option in ("region", "robust") else 0)
    traj = Trajectories("agent", problem.ref_position_m, problem.local_position_m, None, None)
    result = plan_agent(traj, plan)
    assert result.world_R_local is not None, result.status_reason
    planned = dataclasses.replace(problem, range_m=range_geometry(plan.world_R_local, trans, problem.ref_position_m, problem.local_position_m)[1])
    _check_covariance(result, planned, params, BATCH_SIGMA_M)
    if option in ("region", "robust"):
        assert result.prediction.region_95["solved"] == 3
    if option == "robust":
        assert result.prediction.region_95["outlier_false_alarm_fraction"] is not None


SWEEPS = sorted(cell for cell, how in MATRIX.items() if how == "sweep")


@pytest.mark.parametrize("entry, option", SWEEPS, ids=[f"{e}-{o}" for e, o in SWEEPS])
def test_a_sweep_cell_recovers_and_reports_its_region_coverage(entry, option):
    from fglocal.simulation.sweep import MeasurementSpec, TrialSpec, run_trial

    params = _params(option)
    bias, scale = _truth_calibration(option)
    frame = "so3" if params.model.name == "6dof" else "yaw"
    m = MeasurementSpec(model=params.model.name, estimate_bias=params.estimate_bias, estimate_scale=params.estimate_scale, robust=params.robust,
                        true_bias_m=bias if params.estimate_bias else 0.0, true_scale=scale if params.estimate_scale else 0.0)
    exact = run_trial(TrialSpec("random_walk", 160.0, 14, 0, 3, ("fglocal",), frame, 0, m))["methods"]["fglocal"]
    assert exact["status"] in ("ok", "weak"), exact
    assert exact["rotation_error_deg"] < 1e-3 and exact["translation_error_m"] < 1e-2, exact
    noisy = run_trial(TrialSpec("random_walk", 40.0, 20, 1, 3, ("fglocal",), frame, 0, m))["methods"]["fglocal"]
    assert noisy["region_coverage"] is not None or noisy["gaussian_coverage"] is not None


@pytest.mark.parametrize("cell", sorted(REFUSALS), ids=[f"{e}-{o}" for e, o in sorted(REFUSALS)])
def test_a_refused_cell_says_why_in_one_line(cell, capsys, tmp_path):
    from pathlib import Path

    argv, phrase = REFUSALS[cell]
    flight = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
    code, err = run_cli([a.replace("{flight}", str(flight)) for a in argv], capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code != 0 and len(lines) == 1 and lines[0].startswith("fglocal: error:") and phrase in lines[0], err
    assert "not supported" not in lines[0]


def test_the_matrix_has_every_cell():
    entries, options = ("solve", "track", "plan", "sweep", "network"), tuple(OPTIONS) + ("drift",)
    assert set(MATRIX) == {(e, o) for e in entries for o in options}
    working = [cell for cell, how in MATRIX.items() if how != "refused"]
    assert len(working) == 33, len(working)
    assert {cell for cell, how in MATRIX.items() if how == "refused"} == set(REFUSALS)


@pytest.mark.parametrize("cell", sorted(c for c, how in MATRIX.items() if how.startswith("tests/")))
def test_a_cell_checked_elsewhere_names_a_test_file_that_exists(cell):
    from pathlib import Path

    assert (Path(__file__).resolve().parents[1] / MATRIX[cell]).is_file()
