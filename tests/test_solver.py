import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11
from hypothesis import given, settings
from hypothesis import strategies as st

from fglocal import InitialEstimate, ProblemError, RangeProblem, SolveParams, Status, solve_agent
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.pipeline.refine import FINISH_ROUND_OFF, residuals_m
from tests.sampling import random_problem, random_rotation
from tests.tolerances import (
    COVARIANCE_REL,
    NOISE_FREE_ROTATION_RAD,
    NOISE_FREE_TRANSLATION_REL,
    OFFSET_ROTATION_RAD,
    OFFSET_TRANSLATION_REL,
)

seeds = st.integers(0, 2**32 - 1)
UTM_OFFSET_M = (5e6, 4e6, 0.0)


def _scene_size(problem, trans):
    points = np.vstack([problem.ref_position_m, problem.local_position_m])
    return float(np.ptp(points, axis=0).max() + np.linalg.norm(trans - problem.ref_position_m.mean(axis=0)))


@settings(max_examples=15)
@given(seeds, st.integers(10, 40))
def test_noise_free_problems_are_recovered(seed, n):
    problem, rot, trans = random_problem(np.random.default_rng(seed), n)
    result = solve_agent(problem)
    assert result.status == Status.OK, result.status_reason
    assert geodesic_angle_rad(result.world_R_local, rot) < NOISE_FREE_ROTATION_RAD
    assert np.linalg.norm(result.world_t_local - trans) < NOISE_FREE_TRANSLATION_REL * _scene_size(problem, trans)


@settings(max_examples=6)
@given(seeds)
def test_answers_do_not_change_when_the_world_frame_moves_far(seed):
    near, rot, trans = random_problem(np.random.default_rng(seed), 12, sigma_m=2.0)
    far, _, trans_far = random_problem(np.random.default_rng(seed), 12, sigma_m=2.0, offset_m=UTM_OFFSET_M)
    a, b = solve_agent(near), solve_agent(far)
    assert geodesic_angle_rad(a.world_R_local, b.world_R_local) < OFFSET_ROTATION_RAD
    shift = np.asarray(UTM_OFFSET_M)
    assert np.linalg.norm(a.world_t_local + shift - b.world_t_local) < OFFSET_TRANSLATION_REL * _scene_size(near, trans)
    assert a.residual_rms_m == pytest.approx(b.residual_rms_m, rel=1e-6)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-5, atol=1e-12 * np.abs(a.covariance).max())


def _world_jacobian(problem, pose):
    """Numerical d residual / d xi at world_T_local (right perturbation), straight from the model."""
    return numericalDerivative11(lambda p: residuals_m(problem, p.rotation().matrix(), p.translation()), pose, delta=1e-6)


@settings(max_examples=6)
@given(seeds)
def test_covariance_equals_sigma_squared_inverse_information(seed):
    problem, *_ = random_problem(np.random.default_rng(seed), 15, sigma_m=1.5)
    result = solve_agent(problem)
    assert not result.sigma_estimated and result.sigma_m == pytest.approx(1.5)
    jac = _world_jacobian(problem, result.world_T_local)
    expected = 1.5**2 * np.linalg.inv(jac.T @ jac)
    assert np.linalg.norm(result.covariance - expected) < COVARIANCE_REL * np.linalg.norm(expected) * 100


def test_estimated_sigma_uses_n_minus_six_dof_and_scales_the_covariance(rng):
    problem, *_ = random_problem(rng, 20, sigma_m=3.0, give_sigma=False)
    result = solve_agent(problem)
    assert result.sigma_estimated
    assert result.sigma_m == pytest.approx(np.sqrt(np.sum(result.residuals_m**2) / (20 - 6)))
    jac = _world_jacobian(problem, result.world_T_local)
    expected = result.sigma_m**2 * np.linalg.inv(jac.T @ jac)
    assert np.linalg.norm(result.covariance - expected) < 1e-4 * np.linalg.norm(expected)


def test_world_sigmas_are_the_rotated_covariance_blocks(rng):
    problem, *_ = random_problem(rng, 15, sigma_m=1.0)
    result = solve_agent(problem)
    rot, cov = result.world_R_local, result.covariance
    np.testing.assert_allclose(result.world_sigmas.translation_sigma_m, np.sqrt(np.diag(rot @ cov[3:, 3:] @ rot.T)), rtol=1e-12)
    # Waypoint covariance from a numerical Jacobian of p = R l + T.
    local = problem.local_position_m[3]
    jac = numericalDerivative11(lambda p: p.transformFrom(local), result.world_T_local, delta=1e-6)
    np.testing.assert_allclose(result.world_sigmas.waypoint_covariance_m2[3], jac @ cov @ jac.T, rtol=1e-5)


def test_six_measurements_are_solved_but_flagged_ambiguous(rng):
    problem, *_ = random_problem(rng, 6)
    result = solve_agent(problem)
    assert result.status == Status.AMBIGUOUS and "6 measurements" in result.status_reason
    assert result.covariance is None  # sigma unknown, no redundancy: nothing honest to report


@pytest.mark.parametrize("n", [1, 3, 5])
def test_five_or_fewer_cannot_be_solved(rng, n):
    problem, *_ = random_problem(rng, n)
    with pytest.raises(ProblemError, match=f"{n} measurements"):
        solve_agent(problem)


@pytest.mark.parametrize("which", ["ref", "local"])
def test_stationary_trajectories_are_refused(rng, which):
    problem, *_ = random_problem(rng, 10)
    ref, local = problem.ref_position_m.copy(), problem.local_position_m.copy()
    if which == "ref":
        ref[:] = ref[0]
    else:
        local[:] = local[0]
    with pytest.raises(ProblemError, match="do not move"):
        solve_agent(RangeProblem(ref, local, problem.range_m))


def test_parallel_straight_lines_are_unobservable(rng):
    direction = np.array([1.0, 0.0, 0.0])
    s = np.linspace(0, 1000, 12)[:, None]
    ref = s * direction + [0.0, 0.0, 300.0]
    rot = random_rotation(rng)
    world = s * direction + [200.0, 900.0, 350.0]
    trans = rng.normal(scale=100, size=3)
    local = (world - trans) @ rot
    problem = RangeProblem(ref, local, np.linalg.norm(world - ref, axis=1), sigma_m=1.0)
    result = solve_agent(problem)
    assert result.status == Status.UNOBSERVABLE
    assert result.covariance is None and result.fisher.rank < 6


def test_gradient_flow_reaches_the_same_minimum_as_lm(rng):
    problem, *_ = random_problem(rng, 12, sigma_m=2.0)
    lm = solve_agent(problem)
    flow = solve_agent(problem, SolveParams(refiner="gradient_flow"), initial=lm.initial)
    assert flow.refinement.method == "gradient_flow"
    assert flow.cost == pytest.approx(lm.cost, rel=1e-4)
    assert geodesic_angle_rad(flow.world_R_local, lm.world_R_local) < 1e-3


def test_callers_initial_guess_and_linear_init(rng):
    problem, rot, trans = random_problem(rng, 20)
    result = solve_agent(problem, initial=InitialEstimate(rot, trans + 5.0, "given"))
    assert result.initial.method == "given" and geodesic_angle_rad(result.world_R_local, rot) < 1e-8
    linear = solve_agent(problem, SolveParams(init="linear"))
    assert linear.initial.method == "linear" and geodesic_angle_rad(linear.world_R_local, rot) < 1e-8


def test_timings_and_diagnostics_are_recorded(rng):
    problem, *_ = random_problem(rng, 10, sigma_m=1.0)
    result = solve_agent(problem)
    assert {"sdp_compile", "sdp_solve", "procrustes", "refine", "marginals", "total"} <= set(result.timings_s)
    assert all(v >= 0 for v in result.timings_s.values())
    # LM never raises the cost; its Gauss-Newton finish may, by round-off (FINISH_ROUND_OFF)
    initial = result.refinement.initial_cost
    assert result.refinement.converged and result.refinement.final_cost <= initial + FINISH_ROUND_OFF * max(1.0, initial)
    assert result.fisher.rank == 6


def test_a_failed_sdp_falls_back_to_the_multi_start_search(rng, monkeypatch):
    from fglocal import SearchSettings, SolverError
    from fglocal.initialization import sdp

    def broken(*args, **kwargs):
        raise SolverError("agent 'agent': SDP relaxation failed (Clarabel status solver_error)")

    monkeypatch.setattr(sdp, "sdp_initialize", broken)
    problem, rot, trans = random_problem(rng, 10)
    result = solve_agent(problem)
    assert result.initial.method == "search_only" and "multi-start search alone" in result.warnings[0]
    assert geodesic_angle_rad(result.world_R_local, rot) < NOISE_FREE_ROTATION_RAD
    paper = solve_agent(problem, SolveParams(init="sdp", search=SearchSettings(enabled=False)))
    assert paper.status == Status.FAILED and paper.world_R_local is None and "SDP relaxation failed" in paper.status_reason


# --- issue 23, item 6: `ok` never far outside its own region ----------------------------------------


@pytest.mark.parametrize("seed", range(12))
def test_near_straight_flights_are_never_ok(seed):
    """1 m of jitter on straight 1000 m and 800 m legs, sigma 1 m, N = 25: before, `ok` in 7 of
    these 12 seeds at 1-31 deg and 32-183 m off, the region holding none of the true waypoints in
    5 of the 7."""
    from tests.sampling import near_straight_problem

    problem, *_ = near_straight_problem(np.random.default_rng(seed))
    result = solve_agent(problem)
    assert result.status != Status.OK
    if result.status == Status.AMBIGUOUS and not result.alternatives:
        assert "nearly straight" in result.status_reason


def test_a_near_straight_flight_whose_rotation_is_determined_stays_ok():
    """The same legs at sigma 1 cm: the 1 m of jitter fixes the rotation (1-sigma well under a degree)."""
    from tests.sampling import near_straight_problem

    problem, rot, _ = near_straight_problem(np.random.default_rng(3), sigma_m=0.01)
    result = solve_agent(problem)
    assert result.status == Status.OK, result.status_reason
    assert np.degrees(geodesic_angle_rad(result.world_R_local, rot)) < 1.0


@pytest.mark.parametrize("seed", range(4))
def test_no_search_and_a_given_start_check_the_mirror_on_coplanar_flights(seed):
    """Exactly coplanar flights: `--no-search` and `solve_agent(initial=...)` (here the truth itself)
    said `ok` (the search_off warning did not change the status); the mirror is now refined as well
    and the likelihood-ratio test names it, as the search does."""
    import gtsam

    from fglocal import SearchSettings
    from tests.sampling import coplanar_problem

    problem, rot, trans = coplanar_problem(np.random.default_rng(seed))
    for result in (solve_agent(problem, SolveParams(search=SearchSettings(enabled=False))),
                   solve_agent(problem, initial=gtsam.Pose3(gtsam.Rot3(rot), trans))):
        assert result.status != Status.OK, result.status_reason
        if result.status == Status.AMBIGUOUS:
            assert result.alternatives and "mirror" in " ".join(f.message for f in result.findings)
