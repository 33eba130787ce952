"""The INS drift chain's 95 % region (fglocal.drift.regions): the Gaussian limit, coverage as a
statistic on seeded drifting runs, the report's JSON, and what it refuses."""

import json

import numpy as np
import pytest
from scipy import special, stats

from fglocal import SolveParams, StarProblem, solve_agent, write_measurements_csv
from fglocal.cli.main import main
from fglocal.drift import DriftSpec
from fglocal.drift.regions import directions, enclosing_factors, profiled_waypoints
from fglocal.errors import InputError
from fglocal.pipeline.regions import RegionSettings
from tests.drift_sampling import drifting_run
from tests.scripts_loader import load_script

#: Coverage runs per family; one trial per run (its middle range: runs are independent, the ranges
#: of one run are not), so the count is binomial(RUNS, 0.95) for an exact region.
RUNS = 20
#: Its two-sided 99 % band: 16..20 of 20. The region may over-cover (the drift spec's defaults are
#: looser than the simulated INS), so only the lower end is a failure.
LOWER = int(stats.binom.ppf(0.005, RUNS, 0.95))
#: The Gaussian limit: the region's ellipsoids against the marginal's 95 % ellipsoids (chi2_q), within
#: this factor in every axis's squared half-width (the F threshold and the enclosing factor together).
GAUSSIAN_FACTOR = 1.06


def marginal_inside(result, world):
    q = result.region.waypoint_dims
    error = (world - result.waypoints_world_m)[:, :q]
    cov = result.world_sigmas.waypoint_covariance_m2[:, :q, :q]
    return np.einsum("ni,nij,nj->n", error, np.linalg.inv(cov), error) <= special.chdtri(q, 0.05)


# --- the pieces -------------------------------------------------------------------------------------


def test_the_directions_profiled_waypoints_and_the_rule_in_between():
    assert directions(2).shape == (8, 2) and directions(3).shape == (14, 3)
    np.testing.assert_allclose(np.linalg.norm(directions(3), axis=1), 1.0)
    assert list(profiled_waypoints(10)) == list(range(10))  # a short chain: every waypoint
    long = profiled_waypoints(979)
    assert len(long) == 12 and long[0] == 0 and long[-1] == 978
    assert len(profiled_waypoints(50)) == 5  # the whole chain nonlinear: the budget 252 // 50
    g = enclosing_factors(np.array([0, 4, 9]), np.array([1.0, 1.3, 1.1]), 10)
    np.testing.assert_allclose(g, [1.0, 1.3, 1.3, 1.3, 1.3, 1.3, 1.3, 1.3, 1.3, 1.1])


# --- (1) the Gaussian limit ----------------------------------------------------------------------------


@pytest.mark.parametrize("model, dims, tilt", [("planar", 2, 0.0), ("4dof", 3, 0.0), ("6dof", 3, 3.0)])
def test_at_high_snr_the_region_is_the_marginal_ellipsoid(model, dims, tilt):
    problem, world, _ = drifting_run(np.random.default_rng(11), dims=dims, duration_s=150.0, sigma_m=0.05, tilt_deg=tilt)
    result = solve_agent(problem, SolveParams(model=model, ins_drift=DriftSpec()))
    region = result.region
    q = region.waypoint_dims
    assert region.method == "drift_profile" and q == dims and region.gaussian_consistent and not region.capped
    # the walks met the threshold where the Gaussian puts it: the boundary's marginal Mahalanobis square is thr
    assert np.all(np.abs(region.boundary_stat / region.threshold_waypoint - 1.0) < 0.05)
    assert np.all(region.factors < 1.03)
    marginal = result.world_sigmas.waypoint_covariance_m2[:, :q, :q] * special.chdtri(q, 0.05)
    ratio = np.einsum("nii->ni", region.waypoint_shapes[0][:, :q, :q]) / np.einsum("nii->ni", marginal)
    assert np.all(ratio >= 1.0 - 1e-9) and np.all(ratio <= GAUSSIAN_FACTOR), (ratio.min(), ratio.max())
    np.testing.assert_allclose(region.waypoint_centres[0], result.waypoints_world_m)


# --- (2) coverage as a statistic ---------------------------------------------------------------------------


@pytest.mark.parametrize("model, dims", [("planar", 2), ("4dof", 3)])
def test_coverage_of_the_true_waypoints_on_seeded_drifting_runs(model, dims):
    middle_region = middle_marginal = 0
    pooled_region, pooled_marginal, rows = 0, 0, 0
    for seed in range(RUNS):
        problem, world, _ = drifting_run(np.random.default_rng(100 + seed), dims=dims, duration_s=40.0, sigma_m=1.0)
        result = solve_agent(problem, SolveParams(model=model, ins_drift=DriftSpec()))
        inside, marginal = result.region.contains_waypoints(world), marginal_inside(result, world)
        k = len(inside) // 2
        middle_region += bool(inside[k])
        middle_marginal += bool(marginal[k])
        pooled_region, pooled_marginal, rows = pooled_region + int(inside.sum()), pooled_marginal + int(marginal.sum()), rows + len(inside)
        assert np.all(inside | ~marginal)  # the region holds the marginal's ellipse (it is never smaller)
    report = (f"{model}: middle waypoints inside the region {middle_region}/{RUNS} (marginal {middle_marginal}/{RUNS}), band >= {LOWER}; "
              f"pooled {pooled_region / rows:.3f} (marginal {pooled_marginal / rows:.3f}) of {rows}")
    print(report)  # pytest -s shows the figures
    assert middle_region >= LOWER, report
    assert pooled_region >= pooled_marginal, report


# --- (3) the report ----------------------------------------------------------------------------------------


def test_the_json_report_carries_the_region_and_round_trips(tmp_path):
    problem, world, _ = drifting_run(np.random.default_rng(9), duration_s=40.0)
    path, out, bare = tmp_path / "rover.csv", tmp_path / "r.json", tmp_path / "bare.json"
    write_measurements_csv(path, StarProblem({"rover": problem}))
    assert main(["solve", str(path), "--model", "planar", "--ins-drift", "--json", str(out)]) == 0
    agent = json.loads(out.read_text())["agents"]["rover"]
    region = agent["region_95"]
    assert region["method"] == "drift_profile" and region["thresholds"]["pose"] is None and region["thresholds"]["waypoint"] > 5.99
    profiles = region["profiles"]
    assert profiles["waypoints"] == [int(k) for k in profiled_waypoints(40)]
    assert len(profiles["boundary_m"]) == len(profiles["waypoints"]) and len(profiles["boundary_m"][0]) == 8
    assert all(g >= 1.0 for g in profiles["enclosing_factor"]) and profiles["evaluations"] >= 8 * len(profiles["waypoints"])
    assert len(region["parts"]) == 1 and region["num_samples"] >= 1
    result = solve_agent(problem, SolveParams(model="planar", ins_drift=DriftSpec()))
    for k in (0, 17, problem.num_measurements - 1):
        (part,) = agent["waypoints"][k]["region_95"]
        np.testing.assert_allclose(part["center_m"], result.region.waypoint_centres[0, k], atol=1e-9)
        np.testing.assert_allclose(part["shape_m2"], result.region.waypoint_shapes[0, k], rtol=1e-9, atol=1e-15)
    # the JSON's ellipses alone decide the same inside / outside as the result's
    centres = np.array([w["region_95"][0]["center_m"] for w in agent["waypoints"]])
    shapes = np.array([w["region_95"][0]["shape_m2"] for w in agent["waypoints"]])
    d = (world - centres)[:, :2]
    inside = np.einsum("ni,nij,nj->n", d, np.linalg.inv(shapes[:, :2, :2]), d) <= 1.0
    np.testing.assert_array_equal(inside, result.region.contains_waypoints(world))
    assert main(["solve", str(path), "--model", "planar", "--ins-drift", "--no-region", "--json", str(bare)]) == 0
    skipped = json.loads(bare.read_text())["agents"]["rover"]
    assert skipped["region_95"] is None and skipped["waypoints"][0]["region_95"] is None and skipped["timings_s"]["region"] < 1e-3


def test_no_region_skips_it_in_the_library_too():
    problem, *_ = drifting_run(np.random.default_rng(12), duration_s=30.0)
    result = solve_agent(problem, SolveParams(model="planar", ins_drift=DriftSpec(), region=None))
    assert result.region is None and result.world_sigmas is not None


# --- (4) bad inputs ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("level", [1.5, 0.0, 1.0, -0.2, "0.95", True, float("nan")])
def test_a_bad_region_level_is_a_one_line_error(level):
    with pytest.raises(InputError, match="region.level must be a coverage strictly between 0 and 1") as caught:
        SolveParams(model="planar", ins_drift=DriftSpec(), region=RegionSettings(level=level))
    assert "\n" not in str(caught.value)


def test_the_bench_refuses_a_bad_run_count(capsys):
    with pytest.raises(SystemExit):
        load_script("bench_drift_regions").main(["--runs", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("--runs must be a whole number >= 1, got 0")


def test_a_region_that_fails_numerically_is_a_warning_not_a_crash(monkeypatch):
    import fglocal.drift.chain as chain

    def indeterminant(*args, **kwargs):
        raise RuntimeError("Indeterminant linear system detected while working near variable 7\nmore")

    monkeypatch.setattr(chain, "drift_region", indeterminant)
    problem, *_ = drifting_run(np.random.default_rng(12), duration_s=30.0)
    result = solve_agent(problem, SolveParams(model="planar", ins_drift=DriftSpec()))
    assert result.status.value == "ok" and result.region is None and result.world_sigmas is not None
    (warning,) = result.warnings
    assert "region could not be computed (Indeterminant linear system detected while working near variable 7)" in warning and "\n" not in warning
