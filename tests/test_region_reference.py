"""scripts/region_reference.py, the nested-sampling reference of the likelihood-ratio set, and the quick
mode of scripts/bench_regions.py (seeded problems; a minute or so in all)."""

import numpy as np
import pytest

from tests.scripts_loader import load_script
from tests.tolerances import REFERENCE_GAUSSIAN_BAND, REFERENCE_MIRROR_SHARE_MIN, REFERENCE_SEEDS_COVERED_MIN, REFERENCE_SEEDS_MEDIAN_REL

rr = load_script("region_reference")
NLIVE, WALKS = 150, 10


def _gaussian_problem(seed=7, n=12, snr_db=60.0):
    """random_pair at 60 dB: the likelihood is Gaussian to within the sampler's resolution."""
    from fglocal import RangeProblem
    from fglocal.network.simulation import random_pair

    rng = np.random.default_rng(seed)
    ref, local, rot, trans = random_pair(rng, n)
    true_range = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    sigma = float(true_range.mean()) / 10 ** (snr_db / 20)
    return RangeProblem(ref, local, np.abs(true_range + sigma * rng.normal(size=n)), sigma_m=sigma)


@pytest.fixture(scope="module")
def gaussian_case():
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams

    problem = _gaussian_problem()
    result = solve_agent(problem, SolveParams(model="6dof"))
    runs = [rr.reference_set(problem, "6dof", seed=s, nlive=NLIVE, walks=WALKS, best_cost=result.cost) for s in (0, 1)]
    return problem, result, runs


def test_the_compiled_likelihood_is_the_numpy_cost():
    problem = _gaussian_problem()
    space = rr._Space(problem, "6dof", True, True)
    args = (0, space.ref, space.local, space.ranges, space.weights, space.centroid_ref, space.centroid_local, space.half_width,
            space.bias_bound, space.scale_bound, True, True)
    for u in np.random.default_rng(1).uniform(size=(5, space.ndim)):
        assert rr._unit_cost(u, *args) == pytest.approx(space.cost(*space.pose(u)), rel=1e-12)


def test_high_snr_set_extents_match_the_gaussian_ellipsoid(gaussian_case):
    _, result, (run, _) = gaussian_case
    assert result.region.gaussian_consistent and run.in_set.sum() > 200
    assert abs(run.c_min - result.cost) <= 1e-6 * result.cost  # the sampler's polish reaches the pipeline's minimum
    box = rr.set_boxes(run)
    half = 0.5 * (box[..., 1] - box[..., 0])
    gaussian = np.sqrt(np.diagonal(result.region.gaussian_shapes, axis1=1, axis2=2))
    ratio = half / gaussian
    assert REFERENCE_GAUSSIAN_BAND[0] <= ratio.min() and ratio.max() <= REFERENCE_GAUSSIAN_BAND[1], ratio


def test_two_seeds_agree(gaussian_case):
    first, second = gaussian_case[2]
    agreement = rr.compare(first, second)
    assert min(agreement["covered_ab"], agreement["covered_ba"]) >= REFERENCE_SEEDS_COVERED_MIN, agreement
    assert agreement["median_rel"] <= REFERENCE_SEEDS_MEDIAN_REL, agreement


def test_a_planar_trajectory_has_both_mirror_parts():
    """Both agents fly level (the reference at 100 m, the agent at 400 m, altitude spread 1 m), the
    agent's local path planar: the reflection about the reference's plane (the agent at -200 m) fits
    as well, and the set holds both."""
    from fglocal import RangeProblem
    from fglocal.core.so3 import rotation_from_yaw_pitch_roll_deg

    rng = np.random.default_rng(3)
    n = 16
    t = np.linspace(0.0, 1.0, n)
    ref = np.column_stack([400 * np.cos(3 * t), 300 * np.sin(4 * t + 1), 100 + rng.uniform(-0.5, 0.5, n)])
    world = np.column_stack([600 + 350 * np.sin(2.5 * t), -200 + 300 * np.cos(3.5 * t), 400 + rng.uniform(-0.5, 0.5, n)])
    rot, trans = rotation_from_yaw_pitch_roll_deg(40.0, 0.0, 0.0), np.array([100.0, -50.0, 20.0])
    local = (world - trans) @ rot
    problem = RangeProblem(ref, local, np.linalg.norm(world - ref, axis=1) + rng.normal(size=n), sigma_m=1.0)
    # 300 live points: with 150 the two parts' shares drift apart (a random walk copies its start's part),
    # measured 18 of 1190 in-set samples near the truth; with 300, 890 and 1485 of 2375
    run = rr.reference_set(problem, "4dof", seed=0, nlive=2 * NLIVE, walks=WALKS)
    height = run.waypoints[run.in_set][..., 2].mean(axis=1)
    parts = [int((np.abs(height - 400.0) < 50.0).sum()), int((np.abs(height + 200.0) < 50.0).sum())]
    assert min(parts) >= REFERENCE_MIRROR_SHARE_MIN * len(height), parts
    true_stat, threshold = rr.pose_statistic(problem, "4dof", rot, trans, run.c_min)
    assert true_stat <= threshold


def test_bench_regions_quick(capsys):
    bench = load_script("bench_regions")
    figures = bench.run(quick=True, workers=1)
    out = capsys.readouterr().out
    assert "worst completeness" in out and "lowest truth coverage" in out
    assert [row["cell"] for row in figures["rows"]] == list(bench.CELLS)
    for row in figures["rows"]:
        assert row["problems"] == 1 and sum(row["status"].values()) == 1 and row["ref_s"] > 0
        assert np.isnan(row["miss"]) or 0.0 <= row["miss"] <= 1.0


@pytest.mark.parametrize("model", ["6dof", "4dof", "planar"])
def test_the_waypoint_profile_statistic_is_a_constrained_minimum(model):
    """The exact region's verdict on one point: at the estimate's own waypoints the profile is 0
    (the estimate meets the constraint); at the true waypoints it is at most the true pose's
    statistic (the truth meets it) and at least 0; a point far off every plausible waypoint is
    outside."""
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams

    bench_regions = load_script("bench_regions")
    family = {"6dof": "paper", "4dof": "paper", "planar": "ground"}[model]
    problem, truth, (rot, trans) = bench_regions.make_problem(np.random.default_rng(7), family, model, 12, 40.0 if family == "paper" else 1.0, True)
    result = solve_agent(problem, SolveParams(model=model))
    c_min = float(result.cost)
    at_estimate, threshold = rr.waypoint_profile_statistics(problem, model, result.waypoints_world_m, c_min, [result.world_R_local])
    np.testing.assert_allclose(at_estimate, 0.0, atol=1e-6)
    at_truth, _ = rr.waypoint_profile_statistics(problem, model, truth, c_min, [rot, result.world_R_local])
    pose_stat, _ = rr.pose_statistic(problem, model, rot, trans, c_min)
    assert np.all(at_truth >= -1e-6) and np.all(at_truth <= pose_stat + 1e-6)
    far = truth + np.array([5e3, 0.0, 0.0])
    assert np.all(rr.waypoint_profile_statistics(problem, model, far, c_min, [rot])[0] > threshold)
