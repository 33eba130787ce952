"""The likelihood-ratio 95 % regions (fglocal.pipeline.regions): coverage as a statistic on seeded
sets, the union contract, the exploration's Jacobians, the report's fields and the off switch."""

import json
from pathlib import Path

import numpy as np
import pytest

from fglocal import RangeProblem, read_measurements_csv, solve_agent
from fglocal.core.calibration import RangeCalibration
from fglocal.core.findings import Code
from fglocal.io.report import agent_report, clean
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.regions import Chart, RegionSettings, _Data, _Minimum, compute_region
from fglocal.simulation.sweep import waypoint_coverage
from tests.scripts_loader import load_script
from tests.tolerances import JACOBIAN_REL, KERNEL_REL, WALKS_REL

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
#: Coverage band for 60 seeded problems per set. The benchmark's 300-problem cells give 93-98 %
#: (scripts/bench_coverage.py); the waypoints of one problem miss or hit together, so small sets
#: spread widely: three 40-problem sets at 30 dB with sigma estimated gave 87, 89 and 99 %, the
#: 200-problem set of the first 93 %. The band catches a region that is no better than the
#: Gaussian (which covers 33-70 % here) or one padded to cover everything at every seed.
#: The seeded 20-30 dB sets' coverage: at least 86 %; at most 100 %, since the region holds the
#: linearised ellipsoid at the threshold, more than the exact set where the valley is thinner (the
#: padding is checked at 60 dB, where the region must be the Gaussian's size).
COVERAGE_BAND = (0.86, 1.0)
#: Round-off of the floor's containment test.
FLOOR_REL = 1e-6
#: Median over a seeded 60 dB set of the median waypoint volume ratio region / Gaussian: at most (issue 21).
PADDING_AT_60_DB = 1.5
#: The Gaussian ellipsoid covers far less at these SNRs (33-70 % in the benchmark).
GAUSSIAN_BELOW = 0.85
PROBLEMS = 60

bench = load_script("bench_coverage")


def _coverage(model: str, snr: float, known: bool, n: int = 12, seed: int = 7):
    region_hits = gaussian_hits = count = free_yaw = 0
    for i in range(PROBLEMS):
        rng = np.random.default_rng([seed, i])
        problem, truth = bench.make_problem(rng, n, snr, model, known)
        result = solve_agent(problem, SolveParams(model=model))
        if any(f.code == Code.ROTATION_UNDETERMINED for f in result.findings):
            free_yaw += 1  # every yaw on the circle fits (4 DOF, 20 dB, N = 12: 10 of 60): unobservable, no pose claimed
            continue
        if result.region is None:
            continue
        region, gaussian = waypoint_coverage(result, truth, problem.local_position_m)
        region_hits += region * n
        gaussian_hits += (gaussian or 0.0) * n
        count += n
    assert free_yaw <= 0.2 * PROBLEMS and count >= 0.9 * (PROBLEMS - free_yaw) * n, "too many problems without a region"
    return region_hits / count, gaussian_hits / count


@pytest.mark.parametrize("model, snr, known", [("6dof", 20.0, True), ("6dof", 30.0, False), ("4dof", 20.0, True)])
def test_region_coverage_on_a_seeded_set(model, snr, known):
    region, gaussian = _coverage(model, snr, known)
    assert COVERAGE_BAND[0] <= region <= COVERAGE_BAND[1], f"{model} {snr} dB sigma {'known' if known else 'estimated'}: region covers {region:.1%}"
    assert gaussian < GAUSSIAN_BELOW and gaussian < region


def test_the_region_is_not_padded_at_60_db():
    ratios = []
    for i in range(PROBLEMS):
        problem, _ = bench.make_problem(np.random.default_rng([60, i]), 12, 60.0, "6dof", True)
        result = solve_agent(problem)
        if result.region is not None:
            ratios.append(np.median(result.region.volume_ratios()))
    assert len(ratios) >= 0.9 * PROBLEMS and np.median(ratios) <= PADDING_AT_60_DB


def test_high_snr_region_is_the_gaussian_ellipsoid():
    rng = np.random.default_rng(3)
    problem, _ = bench.make_problem(rng, 30, 90.0, "6dof", True)
    result = solve_agent(problem)
    ratios = result.region.volume_ratios()
    assert np.median(ratios) == pytest.approx(1.0, abs=0.1)
    assert not any(f.code == Code.NON_GAUSSIAN for f in result.findings)


@pytest.fixture(scope="module")
def flight():
    return solve_agent(read_measurements_csv(FLIGHT).agents["uav2"])


def test_a_mirror_inside_the_region_is_a_second_part(flight):
    region = flight.region
    assert len(flight.alternatives) == 1 and len(region.minima) == 2
    mirror = flight.alternatives[0]
    np.testing.assert_allclose(region.minima[1]["t"], mirror.world_t_local, atol=1.0)
    problem = read_measurements_csv(FLIGHT).agents["uav2"]
    mirror_waypoints = problem.local_position_m @ np.asarray(mirror.world_R_local).T + mirror.world_t_local
    # one part per minimum, first, then the branches' parts along the valleys (RegionSettings.branches)
    assert all(len(parts) == len(region.waypoint_centres) >= 2 for parts in region.waypoint_regions)
    np.testing.assert_allclose(region.waypoint_centres[1], mirror_waypoints, atol=1.0)
    assert region.contains_waypoints(mirror_waypoints).all() and region.contains_waypoints(flight.waypoints_world_m).all()
    # the weak height: the region reaches far along z, less across
    extent = np.median(region.waypoint_extents_m(), axis=0)
    assert extent[2] > 3 * max(extent[0], extent[1])
    assert any(f.code == Code.NON_GAUSSIAN for f in flight.findings)


def test_every_sample_is_inside_the_threshold(flight):
    region = flight.region
    assert (region.samples_stat <= region.threshold_waypoint * (1 + 1e-9)).all()
    assert region.samples_stat.min() == pytest.approx(0.0, abs=1e-9)


def test_exploration_jacobian_matches_central_differences(rng):
    """The chart's residual Jacobian (pivoted coordinates, with a bias column) against numbers."""
    from fglocal.models import get_model

    ref = rng.uniform(-500, 500, (10, 3))
    local = rng.uniform(-300, 300, (10, 3))
    problem = RangeProblem(ref, local, rng.uniform(800, 1200, 10), sigma_m=2.0)
    for name in ("6dof", "4dof"):
        model = get_model(name)
        data = _Data(problem, model, model.normalization(problem), with_bias=True)
        chart = Chart(data, _Minimum(np.eye(3), np.array([900.0, -100.0, 50.0]), 3.0))
        delta = rng.normal(scale=0.05, size=(1, data.dof)) * np.r_[np.ones(model.dof - 3), 100 * np.ones(3), 10][-data.dof:]
        _, r0, jac = chart.evaluate(delta, np.ones(10), jacobian=True)
        numeric = np.zeros_like(jac[0])
        for i in range(data.dof):
            step = np.zeros_like(delta)
            step[0, i] = 1e-6 * max(1.0, abs(delta[0, i]))
            _, rp, _ = chart.evaluate(delta + step, np.ones(10), jacobian=True)
            _, rm, _ = chart.evaluate(delta - step, np.ones(10), jacobian=True)
            numeric[:, i] = (rp[0] - rm[0]) / (2 * step[0, i])
        np.testing.assert_allclose(jac[0], numeric, rtol=JACOBIAN_REL * 100, atol=1e-6)


@pytest.mark.parametrize("name,calibration", [("6dof", RangeCalibration()), ("4dof", RangeCalibration(bias=True)),
                                              ("planar", RangeCalibration(bias=True, scale=True))])
def test_compiled_walk_evaluation_matches_numpy(rng, name, calibration):
    """The numba kernel of the walks (cost, residuals, Jacobian) against the numpy reference, on
    several charts at once, with and without the calibration columns."""
    from fglocal.models import get_model
    from fglocal.pipeline.regions import MultiChart

    ref = rng.uniform(-500, 500, (9, 3))
    local = rng.uniform(-300, 300, (9, 3))
    problem = RangeProblem(ref, local, rng.uniform(800, 1200, 9), sigma_m=2.0)
    model = get_model(name)
    data = _Data(problem, model, model.normalization(problem), with_bias=calibration)
    charts = [Chart(data, _Minimum(rot, np.array([900.0, -100.0, 50.0]), 3.0, 0.01 if calibration.scale else 0.0)) for rot in (np.eye(3), model.project(np.eye(3)[None], np.zeros((1, 3)))[0][0])]
    mc = MultiChart(charts)
    delta = rng.normal(scale=0.1, size=(7, data.dof))
    rows = np.array([0, 1, 0, 1, 1, 0, 0])
    weights = rng.uniform(0.5, 2.0, 9)
    f, r, jac = mc.evaluate(delta, rows, weights, jacobian=True)
    f0, r0, jac0 = mc.evaluate_numpy(delta, rows, weights, jacobian=True)
    np.testing.assert_allclose(f, f0, rtol=KERNEL_REL)
    np.testing.assert_allclose(r, r0, rtol=KERNEL_REL, atol=KERNEL_REL * 1e3)
    np.testing.assert_allclose(jac, jac0, rtol=KERNEL_REL, atol=KERNEL_REL * 1e3)
    np.testing.assert_allclose(mc.evaluate(delta, rows, weights), f0, rtol=KERNEL_REL)


@pytest.mark.parametrize("name,samples,floor,floor_moment", [("6dof", 40, True, False), ("6dof", 5, False, False), ("4dof", 30, False, False),
                                                            ("planar", 25, True, False), ("6dof", 40, True, True), ("planar", 25, True, True)])
def test_compiled_ellipsoid_fit_matches_numpy(rng, name, samples, floor, floor_moment):
    """The compiled waypoint-ellipsoid fit against the numpy form on the chart's reported points:
    both candidate shapes (linearised and second moment, which needs 12 samples), the floor at the
    threshold (of the linearised candidate, and with ``floor_moment`` of the moment's too: then every
    shape holds the linearised ellipsoid at the threshold), flat ellipses for the planar model."""
    from fglocal.models import get_model
    from fglocal.pipeline.region_kernel import fit_waypoint_ellipsoids
    from fglocal.pipeline.regions import _fit_ellipsoids, _floor_factors, waypoint_jacobians

    problem = RangeProblem(rng.uniform(-500, 500, (11, 3)), rng.uniform(-300, 300, (11, 3)), rng.uniform(800, 1200, 11), sigma_m=2.0)
    model = get_model(name)
    data = _Data(problem, model, model.normalization(problem), with_bias=RangeCalibration(bias=True))
    chart = Chart(data, _Minimum(model.project(np.eye(3)[None], np.zeros((1, 3)))[0][0], np.array([900.0, -100.0, 50.0]), 3.0))
    deltas = rng.normal(scale=0.02, size=(samples, data.dof)) * np.r_[np.ones(model.dof - 3), 50 * np.ones(3), 5][-data.dof:]
    deltas[0] = 0.0
    jk = waypoint_jacobians(chart)
    shape0 = np.matmul(jk @ np.linalg.inv(np.eye(data.dof) * 4.0 + 0.1), jk.transpose(0, 2, 1))
    centre = data.reported_waypoints(chart.rot, chart.t)
    thr, q = 7.8, data.waypoint_dims
    shapes0, k00, used0 = _fit_ellipsoids(chart.reported_points(deltas), centre, shape0, thr, floor, q, floor_moment)
    shapes, k0, used = fit_waypoint_ellipsoids(deltas, chart.reported_centred, np.ascontiguousarray(chart.a_omega), chart.pivot,
                                               np.ascontiguousarray(chart.b_t), centre, shape0, thr, floor, q, floor_moment)
    assert np.array_equal(used, used0)
    if not floor_moment:
        assert not used.any() if samples < 12 else used.any()  # the moment from 12 samples on (it wins somewhere here)
    else:  # whichever wins holds the floor: the least scale of the shape that holds shape0 x thr is at most 1
        reg = 1e-12 * np.trace(shape0, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 1e-18 * np.eye(3)
        assert np.all(_floor_factors(shapes, (shape0 + reg) * thr, q) <= 1.0 + FLOOR_REL)
    np.testing.assert_allclose(k0, k00, rtol=KERNEL_REL * 1e3)
    np.testing.assert_allclose(shapes, shapes0, rtol=KERNEL_REL * 1e3, atol=KERNEL_REL * 1e3 * np.abs(shapes0).max())


@pytest.mark.parametrize("name", ["6dof", "4dof", "planar"])
def test_compiled_pose_samples_match_numpy(rng, name):
    """The compiled samples' poses (rotation vector of R', t') against Chart.poses and scipy's
    logarithm, for steps from tiny to rotations near pi."""
    from fglocal.core.so3 import exp_map, log_map
    from fglocal.models import get_model
    from fglocal.pipeline.region_kernel import chart_pose_samples

    problem = RangeProblem(rng.uniform(-500, 500, (11, 3)), rng.uniform(-300, 300, (11, 3)), rng.uniform(800, 1200, 11), sigma_m=2.0)
    model = get_model(name)
    data = _Data(problem, model, model.normalization(problem), with_bias=RangeCalibration(bias=True))
    chart = Chart(data, _Minimum(model.project(np.eye(3)[None], np.zeros((1, 3)))[0][0], np.array([900.0, -100.0, 50.0]), 3.0))
    deltas = rng.normal(size=(60, data.dof)) * 10.0 ** rng.uniform(-9, 0.5, (60, 1))
    deltas[0] = 0.0
    rot, t = chart.poses(deltas)
    rotvec, t_c = chart_pose_samples(deltas, np.ascontiguousarray(chart.a_omega), np.ascontiguousarray(chart.b_t), chart.rot, chart.t, chart.pivot)
    np.testing.assert_allclose(t_c, t, rtol=KERNEL_REL, atol=KERNEL_REL * 1e3)
    reference = log_map(rot)
    near_pi = np.linalg.norm(reference, axis=1) > np.pi - 1e-6  # Log is two-valued at pi: compare as rotations
    np.testing.assert_allclose(rotvec[~near_pi], reference[~near_pi], rtol=KERNEL_REL, atol=KERNEL_REL)
    np.testing.assert_allclose(log_map(np.matmul(np.swapaxes(rot, 1, 2), exp_map(rotvec))), 0.0, atol=KERNEL_REL)


@pytest.mark.parametrize("case", ["flight", "4dof-bias", "rays"])
def test_compiled_walks_give_the_numpy_walks_region(case):
    """The compiled profile walks against the numpy walks (each also with its own evaluation):
    the same samples in another order, so the same parts, flags and ellipsoids to round-off; on
    the real flight (two minima, one explored from the other's region) and with a bias column."""
    import dataclasses

    if case == "flight":
        problem, model, calibration = read_measurements_csv(FLIGHT).agents["uav2"], "6dof", RangeCalibration()
    else:
        problem, _ = bench.make_problem(np.random.default_rng(5), 12, 20.0, "4dof", True)
        model, calibration = ("4dof", RangeCalibration(bias=True)) if case == "4dof-bias" else ("6dof", RangeCalibration())
    from fglocal.models import get_model

    fit = solve_agent(problem, SolveParams(model=model, estimate_bias=calibration.bias))
    settings = RegionSettings(method="rays") if case == "rays" else RegionSettings()
    minima = [(m["rot"], m["t"], m["bias_m"]) for m in fit.region.minima]
    regions = [compute_region(problem, get_model(model), minima, dataclasses.replace(settings, compiled=compiled), with_bias=calibration)
               for compiled in (True, False)]
    compiled, reference = regions
    assert len(compiled.samples_stat) == len(reference.samples_stat)
    # each walk starts from its own implementation's Hessian (round-off apart), which the
    # corrector's endpoints amplify to ~1e-8 of a statistic
    np.testing.assert_allclose(np.sort(compiled.samples_stat), np.sort(reference.samples_stat), rtol=WALKS_REL, atol=WALKS_REL)
    assert (compiled.capped, compiled.gaussian_consistent) == (reference.capped, reference.gaussian_consistent)
    for parts_c, parts_r in zip(compiled.waypoint_regions, reference.waypoint_regions):
        assert len(parts_c) == len(parts_r)
        for ec, er in zip(parts_c, parts_r):
            np.testing.assert_allclose(ec["shape_m2"], er["shape_m2"], rtol=WALKS_REL, atol=WALKS_REL * np.abs(er["shape_m2"]).max())


def test_region_with_a_range_bias_profiles_it_out():
    rng = np.random.default_rng(11)
    problem, truth = bench.make_problem(rng, 20, 40.0, "6dof", True)
    biased = RangeProblem(problem.ref_position_m, problem.local_position_m, problem.range_m + 25.0, sigma_m=problem.sigma_m)
    with_bias = solve_agent(biased, SolveParams(estimate_bias=True))
    plain = solve_agent(problem)
    assert with_bias.region is not None and with_bias.region.contains_waypoints(truth).mean() >= 0.9
    assert with_bias.region.minima[0]["bias_m"] == pytest.approx(with_bias.range_bias_m, abs=1e-3)
    # one more unknown to profile out: the waypoints' regions can only grow
    assert np.median(with_bias.region.waypoint_volumes()) >= 0.9 * np.median(plain.region.waypoint_volumes())


def test_report_fields_and_the_off_switch(flight):
    report = clean(agent_report(flight))
    json.dumps(report, allow_nan=False)
    region = report["region_95"]
    assert region["method"] == "profile_rays" and region["representation"] == "samples" and region["level"] == 0.95
    assert region["gaussian_consistent"] is False and len(region["parts"]) == 2
    assert len(region["samples"]["translation_m"]) == min(256, region["num_samples"])
    assert np.shape(region["translation_box_m"]) == (3, 2)
    part = report["waypoints"][0]["region_95"][0]
    assert set(part) == {"center_m", "shape_m2"} and np.shape(part["shape_m2"]) == (3, 3)
    off = solve_agent(read_measurements_csv(FLIGHT).agents["uav2"], SolveParams(region=None))
    off_report = clean(agent_report(off))
    assert off.region is None and off_report["region_95"] is None and off_report["waypoints"][0]["region_95"] is None
    np.testing.assert_allclose(off.covariance, flight.covariance)  # the gtsam marginal is unchanged


def test_many_ranges_fall_back_to_the_linearised_region(monkeypatch):
    import fglocal.pipeline.solve as solve_module

    monkeypatch.setattr(solve_module, "REGION_MAX_ROWS", 10)
    rng = np.random.default_rng(5)
    problem, _ = bench.make_problem(rng, 12, 40.0, "6dof", True)
    result = solve_agent(problem)
    assert result.region.method == "gaussian"
    np.testing.assert_allclose(result.region.volume_ratios(), 1.0, rtol=1e-6)


def test_compute_region_needs_a_minimum():
    rng = np.random.default_rng(5)
    problem, _ = bench.make_problem(rng, 12, 40.0, "6dof", True)
    from fglocal.models import Pose6

    with pytest.raises(ValueError, match="at least one minimum"):
        compute_region(problem, Pose6(), [], RegionSettings())


def test_robust_fit_reports_a_region_for_every_waypoint_also_the_outliers_rows():
    rng = np.random.default_rng(21)
    problem, truth = bench.make_problem(rng, 30, 40.0, "6dof", True)
    ranges = problem.range_m.copy()
    ranges[[2, 9, 17]] += [150.0, 80.0, 220.0]  # NLOS
    result = solve_agent(RangeProblem(problem.ref_position_m, problem.local_position_m, ranges, sigma_m=problem.sigma_m), SolveParams(robust="tukey"))
    assert sum(result.outliers) >= 3 and len(result.region.waypoint_regions) == 30
    assert result.region.contains_waypoints(truth).mean() >= 0.9
