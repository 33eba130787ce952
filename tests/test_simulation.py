"""Scenario generators: the paper's SNR definition, seeded reproducibility, trajectory shapes."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fglocal.errors import InputError
from fglocal.io.csv_files import read_measurements_csv
from fglocal.simulation.scenario import (
    FRAME_KINDS,
    TRAJECTORY_KINDS,
    random_frame,
    read_truth,
    sigma_from_snr,
    simulate,
    snr_db_of,
    trajectory,
    write_scenario,
)

ORTHONORMAL_TOL = 1e-12
POSITION_TOL_M = 1e-9


@given(snr=st.floats(-10, 80), seed=st.integers(0, 2**31))
def test_sigma_is_the_papers_snr_exactly(snr, seed):
    scenario = simulate(10, snr_db=snr, seed=seed)
    truth = scenario.truth_of()
    sigma = scenario.sigma_m["uav2"]
    # SNR_dB = 20 log10(A_signal / A_noise), A_signal the mean true distance, A_noise the RMS noise.
    assert 20 * math.log10(np.mean(truth.true_range_m) / sigma) == pytest.approx(snr, abs=1e-9)
    assert sigma == sigma_from_snr(truth.true_range_m, snr)
    assert np.allclose(scenario.problem().sigma_m, sigma)


def test_realised_snr_matches_on_average(rng):
    d = rng.uniform(500, 1500, 200_000)
    sigma = sigma_from_snr(d, 20.0)
    assert snr_db_of(d, sigma * rng.standard_normal(d.size)) == pytest.approx(20.0, abs=0.02)


def test_noise_is_the_difference_of_measured_and_true_ranges():
    scenario = simulate(12, snr_db=25, seed=3)
    truth, problem = scenario.truth_of(), scenario.problem()
    assert np.allclose(problem.range_m - truth.true_range_m, truth.noise_m)
    world = problem.local_position_m @ truth.world_R_local.T + truth.world_t_local
    assert np.allclose(world, truth.world_position_m, atol=POSITION_TOL_M)
    assert np.allclose(np.linalg.norm(world - problem.ref_position_m, axis=1), truth.true_range_m)


@pytest.mark.parametrize("kind", TRAJECTORY_KINDS)
@pytest.mark.parametrize("frame", FRAME_KINDS)
def test_same_seed_same_scenario_other_seed_other(kind, frame):
    a = simulate(9, snr_db=20, seed=[1, 2, 3], kind=kind, frame=frame, agents=2)
    b = simulate(9, snr_db=20, seed=[1, 2, 3], kind=kind, frame=frame, agents=2)
    c = simulate(9, snr_db=20, seed=[1, 2, 4], kind=kind, frame=frame, agents=2)
    for name in a.star.agents:
        assert np.array_equal(a.star.agents[name].range_m, b.star.agents[name].range_m)
        assert np.array_equal(a.star.agents[name].local_position_m, b.star.agents[name].local_position_m)
        assert np.array_equal(a.truth[name].world_R_local, b.truth[name].world_R_local)
        assert not np.array_equal(a.star.agents[name].range_m, c.star.agents[name].range_m)


def test_snr_changes_only_the_noise_scale():
    low, high = simulate(10, snr_db=10, seed=5), simulate(10, snr_db=30, seed=5)
    assert np.array_equal(low.problem().ref_position_m, high.problem().ref_position_m)
    ratio = low.truth_of().noise_m / high.truth_of().noise_m
    assert np.allclose(ratio, 10.0)


def _direction(points):
    centred = points - points.mean(axis=0)
    _, s, vt = np.linalg.svd(centred)
    return vt[0], s


@pytest.mark.parametrize("seed", range(5))
def test_parallel_lines_are_straight_and_parallel(seed):
    scenario = simulate(15, snr_db=30, seed=seed, kind="parallel_lines", agents=2)
    ref_dir, ref_s = _direction(scenario.problem().ref_position_m)
    assert ref_s[1] < 1e-9 * ref_s[0]  # a straight line
    for name, truth in scenario.truth.items():
        world_dir, world_s = _direction(truth.world_position_m)
        local_dir, local_s = _direction(scenario.star.agents[name].local_position_m)
        assert world_s[1] < 1e-9 * world_s[0] and local_s[1] < 1e-9 * local_s[0]
        assert np.linalg.norm(np.cross(ref_dir, world_dir)) < 1e-9  # parallel in the world
        assert np.allclose(abs(local_dir @ truth.world_R_local.T @ ref_dir), 1.0)  # and seen from the INS frame


def test_parallel_lines_leave_the_pose_unobservable():
    from fglocal.simulation.crlb import problem_crlb

    scenario = simulate(15, snr_db=30, seed=2, kind="parallel_lines")
    truth = scenario.truth_of()
    assert problem_crlb(scenario.problem(), truth.world_R_local, truth.world_t_local).singular


def test_coplanar_is_nearly_flat_and_smooth_is_not():
    flat = simulate(30, snr_db=30, seed=1, kind="coplanar")
    _, s = _direction(flat.truth_of().world_position_m)
    assert s[2] < 0.01 * s[0]
    _, s = _direction(simulate(30, snr_db=30, seed=1, kind="smooth").truth_of().world_position_m)
    assert s[2] > 0.05 * s[0]


@pytest.mark.parametrize("kind", ["circle", "figure_eight"])
def test_loops_are_planar_curves_of_the_requested_size(kind, rng):
    points = trajectory(kind, 50, 800.0, rng)
    _, s = _direction(points)
    assert s[2] < 1e-9 * s[0]  # a plane curve
    if kind == "circle":
        centre = points.mean(axis=0)
        assert np.ptp(np.linalg.norm(points - centre, axis=1)) < 0.4 * 400  # round about its centroid (partial turns shift it)


@pytest.mark.parametrize("kind", TRAJECTORY_KINDS)
def test_extent_and_separation_are_realistic(kind):
    for seed in range(10):
        scenario = simulate(20, snr_db=30, seed=seed, kind=kind)
        ref = scenario.problem().ref_position_m
        world = scenario.truth_of().world_position_m
        for points in (ref, world):
            assert 100.0 - 1e-6 <= np.max(np.ptp(points, axis=0)) <= 2000.0 + 1e-6
        assert 450.0 <= np.linalg.norm(world.mean(axis=0) - ref.mean(axis=0)) <= 1550.0


def test_yaw_frames_are_gravity_aligned_and_so3_frames_uniform(rng):
    for seed in range(5):
        rot = simulate(8, snr_db=30, seed=seed, frame="yaw").truth_of().world_R_local
        assert np.allclose(rot[2], [0, 0, 1]) and np.allclose(rot[:, 2], [0, 0, 1])
    rotations = np.stack([random_frame("so3", rng) for _ in range(4000)])
    assert np.allclose(np.einsum("nij,nkj->nik", rotations, rotations), np.eye(3), atol=ORTHONORMAL_TOL)
    assert np.allclose(np.linalg.det(rotations), 1.0)
    # Haar measure: E[R] = 0 and the trace is distributed with mean 0.
    assert np.abs(rotations.mean(axis=0)).max() < 0.05
    assert abs(np.trace(rotations, axis1=1, axis2=2).mean()) < 0.06


def test_scenario_files_round_trip(tmp_path):
    scenario = simulate(10, snr_db=30, seed=7, agents=3, kind="figure_eight")
    csv_path, truth_path = write_scenario(tmp_path / "scenario.csv", scenario)
    assert truth_path.name == "scenario.truth.json"
    star = read_measurements_csv(csv_path)
    truth = read_truth(truth_path)
    assert list(star.agents) == list(scenario.star.agents) == list(truth)
    for name, problem in star.agents.items():
        assert np.array_equal(problem.range_m, scenario.star.agents[name].range_m)
        assert np.array_equal(truth[name][0], scenario.truth[name].world_R_local)


def test_noiseless_scenario_has_no_sigma_and_exact_ranges():
    scenario = simulate(8, snr_db=math.inf, seed=1)
    assert scenario.problem().sigma_m is None
    assert np.array_equal(scenario.problem().range_m, scenario.truth_of().true_range_m)


@pytest.mark.parametrize("kwargs, words", [
    (dict(n=3, snr_db=30), "at least 7"),
    (dict(n=10, snr_db=float("nan")), "snr_db"),
    (dict(n=10, snr_db=30, kind="zigzag"), "kind"),
    (dict(n=10, snr_db=30, frame="ned"), "frame"),
    (dict(n=10), "exactly one"),
    (dict(n=10, sigma_m=-1.0), "sigma_m"),
])
def test_bad_arguments_name_the_option(kwargs, words):
    with pytest.raises(InputError, match=words):
        simulate(**kwargs)
