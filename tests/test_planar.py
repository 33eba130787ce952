"""The planar model (yaw, t_x, t_y; heights known), what the 6-DOF and 4-DOF models say on planar
data, and partial observability: the unknowns the geometry determines, reported with their
uncertainty, when others are not determined. (Noise-free recovery, UTM invariance, covariance and
Jacobians run for every model in tests/test_models.py.)"""

import json
from pathlib import Path

import numpy as np
import pytest

from fglocal import RangeProblem, SolveParams, Status, read_measurements_csv, solve_agent
from fglocal.cli.main import main
from fglocal.core.findings import Code
from fglocal.core.so3 import rz

ROOT = Path(__file__).resolve().parents[1]


def ground_problem(rng, n=30, sigma_m=0.3, height_m=0.0, agent_height_m=0.0):
    """A robot on the ground plane ranging to 4 beacons (z = ``height_m``), its INS frame rotated by
    a random yaw; returns (problem, yaw, T)."""
    s = np.linspace(0, 1, n)
    world = np.c_[20 * np.cos(5 * s) + 3 * s, 15 * np.sin(4 * s), np.full(n, agent_height_m)]
    beacons = np.array([[-30.0, -25.0, height_m], [35.0, -20.0, height_m], [25.0, 30.0, height_m], [-20.0, 35.0, height_m]])
    ref = beacons[np.arange(n) % 4]
    yaw, trans = rng.uniform(-np.pi, np.pi), np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), 0.0])
    local = (world - trans) @ rz(yaw)  # rows: Rz^T (p - T)
    ranges = np.linalg.norm(world - ref, axis=1) + sigma_m * rng.normal(size=n)
    return RangeProblem(ref, local, ranges, sigma_m=sigma_m), yaw, trans


def test_the_planar_model_solves_ground_data(rng):
    problem, yaw, trans = ground_problem(rng)
    result = solve_agent(problem, SolveParams(model="planar"))
    assert result.status == Status.OK, result.status_reason
    yaw_error = np.angle(np.exp(1j * (np.arctan2(result.world_R_local[1, 0], result.world_R_local[0, 0]) - yaw)))
    assert abs(np.degrees(yaw_error)) < 2.0
    assert np.linalg.norm(result.world_t_local - trans) < 1.0 and result.world_t_local[2] == 0.0
    assert result.model_covariance.shape == (3, 3) and result.covariance[5, 5] == 0.0  # the height is given, not estimated
    assert not any(f.code in (Code.NEARLY_COPLANAR, Code.PLANAR_DATA) for f in result.findings)  # no mirror with heights known


@pytest.mark.parametrize("model", ["6dof", "4dof"])
def test_the_other_models_say_the_data_are_planar_and_point_to_the_planar_model(model, rng):
    problem, *_ = ground_problem(rng)
    result = solve_agent(problem, SolveParams(model=model))
    assert result.status in (Status.AMBIGUOUS, Status.UNOBSERVABLE)
    assert "--model planar" in result.status_reason and "exactly in a plane" in result.status_reason
    assert any(f.code == Code.PLANAR_DATA for f in result.findings)


def test_nearly_planar_data_are_not_called_planar():
    result = solve_agent(read_measurements_csv(ROOT / "scenarios" / "dstg_flight.csv").agents["uav2"])
    assert not any(f.code == Code.PLANAR_DATA for f in result.findings) and "--model planar" not in result.status_reason


def test_a_plaza_window_under_the_planar_model_with_scale_and_bias():
    run = read_measurements_csv(ROOT / "scenarios" / "plaza1.csv").agents["plaza1"]
    window = run.subset(run.time_s < run.time_s[0] + 120.0)
    truth = np.loadtxt(ROOT / "scenarios" / "plaza1_truth.csv", delimiter=",", skiprows=2)[: window.num_measurements]
    result = solve_agent(window, SolveParams(model="planar", estimate_bias=True, estimate_scale=True))
    assert result.status == Status.OK
    error = np.sqrt(np.mean(np.sum((result.waypoints_world_m[:, :2] - truth[:, 1:3]) ** 2, axis=1)))
    assert error < 0.6  # measured 0.54 m; the best rigid fit to the truth itself is 0.50 m
    assert 0.05 < result.range_scale < 0.08  # the sensor reads about 7 % long


# --- partial observability ------------------------------------------------------------------------


def test_a_gravity_aligned_frame_in_the_beacons_plane_reports_yaw_and_horizontal_translation():
    """Every range in one horizontal plane: the 4-DOF height offset has no gradient, so t_z is not
    determined; yaw, t_x and t_y are, with the planar model's uncertainty."""
    rng = np.random.default_rng(7)
    problem, yaw, trans = ground_problem(rng, n=40, sigma_m=0.3, height_m=2.0, agent_height_m=2.0)
    result = solve_agent(problem, SolveParams(model="4dof"))
    assert result.status == Status.UNOBSERVABLE and result.world_R_local is None
    partial = result.partial
    assert partial.parameters == ("yaw", "t_x", "t_y") and partial.undetermined == ("t_z",)
    assert "t_z is not determined" in result.status_reason
    values = dict(zip(partial.parameters, partial.values))
    truth = {"yaw": yaw, "t_x": trans[0], "t_y": trans[1]}
    for name, sigma in zip(partial.parameters, partial.sigmas):
        error = np.angle(np.exp(1j * (values[name] - truth[name]))) if name == "yaw" else values[name] - truth[name]
        assert abs(error) < 4 * sigma, (name, error, sigma)
    planar = solve_agent(problem, SolveParams(model="planar"))  # the same three unknowns, heights known
    np.testing.assert_allclose(partial.covariance, planar.model_covariance, rtol=1e-3)


def test_partial_results_in_the_report_and_the_summary(tmp_path, capsys):
    rng = np.random.default_rng(8)
    problem, *_ = ground_problem(rng, n=30)
    rows = "".join(",".join(repr(float(v)) for v in [*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k]]) + "\n"
                   for k in range(problem.num_measurements))
    path, out = tmp_path / "ground.csv", tmp_path / "r.json"
    path.write_text("ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n" + rows)
    assert main(["solve", str(path), "--model", "4dof", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "determined: yaw" in text and "not determined: t_z" in text
    agent = json.loads(out.read_text())["agents"]["agent"]
    assert agent["status"] == "unobservable" and agent["rotation"] is None
    assert agent["partial"]["determined"] == ["yaw", "t_x", "t_y"] and agent["partial"]["undetermined"] == ["t_z"]
    assert set(agent["partial"]["sigmas"]) == {"yaw", "t_x", "t_y"}


def test_no_partial_result_when_every_unknown_takes_part_in_the_free_direction(rng):
    s = np.linspace(0.0, 1500.0, 12)[:, None]  # both on parallel straight lines: rotation about the line is free
    ref = s * [1.0, 0.0, 0.0] + [0.0, 0.0, 300.0]
    world = s * [1.0, 0.0, 0.0] + [100.0, 800.0, 250.0]
    problem = RangeProblem(ref, world - [50.0, 60.0, 70.0], np.linalg.norm(world - ref, axis=1), sigma_m=1.0)
    result = solve_agent(problem)
    assert result.status == Status.UNOBSERVABLE and result.fisher.rank <= 2  # rotation about the line and more are free
    assert result.partial is None and "parallel lines" in result.status_reason and "--model planar" not in result.status_reason


# --- the likelihood-ratio regions (issue 11) under the planar model -------------------------------


def test_the_planar_models_regions_are_flat_ellipses_that_cover_the_truth():
    """waypoint_dims = 2: each waypoint's region is an ellipse in the plane (the height is given);
    on a seeded set of 30 noisy 12-range problems the regions cover the true positions in the
    coverage band of tests/test_regions.py (measured: 98.5 % over 40 problems, the Gaussian 95.8 %)."""
    from fglocal.models import MODELS
    from fglocal.simulation.sweep import waypoint_coverage
    from tests.test_models import model_problem
    from tests.test_regions import COVERAGE_BAND

    hits, gaussian_hits, count = 0.0, 0.0, 0
    for i in range(30):
        rng = np.random.default_rng([7, i])
        problem, rot, trans = model_problem(MODELS["planar"], rng, 12)
        noisy = RangeProblem(problem.ref_position_m, problem.local_position_m, problem.range_m + 20.0 * rng.normal(size=12), sigma_m=20.0)
        result = solve_agent(noisy, SolveParams(model="planar"))
        assert result.region is not None and result.region.waypoint_dims == 2
        region, gaussian = waypoint_coverage(result, problem.local_position_m @ rot.T + trans, problem.local_position_m)
        hits, gaussian_hits, count = hits + region, gaussian_hits + gaussian, count + 1
    assert COVERAGE_BAND[0] <= hits / count <= COVERAGE_BAND[1] and hits >= gaussian_hits


def test_a_well_determined_planar_region_is_the_gaussian_ellipse(rng):
    problem, yaw, trans = ground_problem(rng, n=40, sigma_m=0.01)
    result = solve_agent(problem, SolveParams(model="planar"))
    ratios = result.region.volume_ratios()
    assert result.region.gaussian_consistent and np.all(ratios > 0.9) and np.all(ratios < 1.1)
    assert np.all([np.linalg.matrix_rank(e["shape_m2"], tol=1e-9 * np.trace(e["shape_m2"])) == 2 for part in result.region.waypoint_regions for e in part])


# --- issue 23, item 7: short and still windows ---------------------------------------------------------


def still_robot_problem(rng, n=16, sigma_m=0.05, jitter_m=0.002):
    """A robot standing still (INS jitter ``jitter_m``) ranging in turn to 4 beacons: its world
    position is fixed by the ranges, its yaw by nothing."""
    beacons = np.array([[-30.0, -25.0, 0.0], [35.0, -20.0, 0.0], [25.0, 30.0, 0.0], [-20.0, 35.0, 0.0]])
    ref = beacons[np.arange(n) % 4]
    yaw, trans = rng.uniform(-np.pi, np.pi), np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), 0.0])
    local = np.c_[jitter_m * rng.normal(size=(n, 2)), np.zeros(n)]
    world = local @ rz(yaw).T + trans
    ranges = np.linalg.norm(world - ref, axis=1) + sigma_m * rng.normal(size=n)
    return RangeProblem(ref, local, ranges, sigma_m=sigma_m)


def test_the_planar_model_solves_the_first_rows_of_plaza_without_a_traceback(tmp_path, capsys):
    """Three rows with two beacons and a robot that moved 1 mm: every lifted start lay far away,
    and the search had nothing to screen (ValueError: need at least one array to stack)."""
    lines = (ROOT / "scenarios" / "plaza1.csv").read_text().splitlines()
    path = tmp_path / "p.csv"
    path.write_text("\n".join(lines[:5]) + "\n")
    report = tmp_path / "p.json"
    assert main(["solve", str(path), "--model", "planar", "--json", str(report)]) == 0
    agent = json.loads(report.read_text())["agents"]["plaza1"]
    assert agent["status"] == "unobservable" and agent["rotation"] is None


def test_a_still_plaza_window_says_the_yaw_is_not_determined():
    """The first 14 rows of Plaza 1 (the robot still, 2 mm of spread): `ok` with a yaw 1-sigma of
    17,310 deg before; now unobservable, naming the yaw."""
    run = read_measurements_csv(ROOT / "scenarios" / "plaza1.csv").agents["plaza1"]
    result = solve_agent(run.subset(np.arange(run.num_measurements) < 14), SolveParams(model="planar"))
    assert result.status == Status.UNOBSERVABLE, result.status_reason
    assert "yaw is not determined" in result.status_reason and result.world_R_local is None
    assert any(f.code == Code.ROTATION_UNDETERMINED for f in result.findings)


@pytest.mark.parametrize("seed", range(8))
def test_a_still_robot_ranging_to_four_beacons_is_never_ok(seed):
    result = solve_agent(still_robot_problem(np.random.default_rng(seed)), SolveParams(model="planar"))
    assert result.status == Status.UNOBSERVABLE, (result.status, result.status_reason)
    assert result.covariance is None


def test_a_moving_robot_keeps_its_yaw(rng):
    """The check does not touch a determined yaw: the ground robot's yaw 1-sigma is a fraction of a degree."""
    problem, *_ = ground_problem(rng)
    result = solve_agent(problem, SolveParams(model="planar"))
    assert result.status == Status.OK and not any(f.code == Code.ROTATION_UNDETERMINED for f in result.findings)


def test_tracking_plaza_under_the_planar_model_survives_its_first_full_solve(tmp_path):
    """`fglocal track plaza1.csv --model planar` died at its first full solve (3 rows)."""
    lines = (ROOT / "scenarios" / "plaza1.csv").read_text().splitlines()
    path = tmp_path / "p.csv"
    path.write_text("\n".join(lines[:42]) + "\n")
    out = tmp_path / "steps.jsonl"
    assert main(["track", str(path), "--model", "planar", "--no-region", "--jsonl", str(out)]) == 0
    steps = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(steps) >= 40 and all(s.get("status") != "ok" for s in steps[:12])
