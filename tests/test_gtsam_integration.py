"""The pose-to-pose and point-variable range factors, and the drop-in functions with a caller's keys."""

from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import (
    numericalDerivative21,
    numericalDerivative22,
    numericalDerivative31,
    numericalDerivative32,
    numericalDerivative33,
)
from hypothesis import given
from hypothesis import strategies as st

import fglocal
from fglocal.factors.links import pose_pose_range_errors_and_jacobians
from tests.sampling import random_problem, random_rotation, rotation_near
from tests.tolerances import FACTOR_ERROR_M, JACOBIAN_REL

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"

seeds = st.integers(0, 2**32 - 1)
A, B = gtsam.symbol("a", 1), gtsam.symbol("b", 2)  # a caller's own keys
P, L = gtsam.symbol("g", 0), gtsam.symbol("i", 0)


def _pose(rng, angle=None):
    rot = random_rotation(rng) if angle is None else rotation_near(rng, angle)
    return gtsam.Pose3(gtsam.Rot3(rot), rng.normal(scale=800.0, size=3))


def _values(**items):
    values = gtsam.Values()
    for key, value in items.values():
        values.insert(key, value)
    return values


def _close(analytic, numeric):
    np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_REL * np.abs(numeric).max() * 10, rtol=JACOBIAN_REL)


@given(seeds, st.sampled_from([None, 1e-7, np.pi - 1e-4]))
def test_pose_pose_jacobians_match_numerical_derivatives(seed, angle):
    rng = np.random.default_rng(seed)
    pose_a, pose_b = _pose(rng, angle), _pose(rng, angle)
    local_a, local_b = rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
    factor = fglocal.pose_pose_range_factor(A, B, local_a, local_b, 900.0, gtsam.noiseModel.Isotropic.Sigma(1, 2.0))
    jac = factor.linearize(_values(a=(A, pose_a), b=(B, pose_b))).jacobian()[0] * 2.0  # undo the whitening

    def error(pa, pb):
        return factor.unwhitenedError(_values(a=(A, pa), b=(B, pb)))

    _close(jac[:, :6], numericalDerivative21(error, pose_a, pose_b, delta=1e-5))
    _close(jac[:, 6:], numericalDerivative22(error, pose_a, pose_b, delta=1e-5))


def test_batch_pose_pose_factor_equals_the_sum_of_single_factors(rng):
    pose_a, pose_b = _pose(rng), _pose(rng)
    n = 9
    la, lb = rng.normal(scale=500.0, size=(n, 3)), rng.normal(scale=500.0, size=(n, 3))
    ranges, sigmas = rng.uniform(500, 1500, size=n), rng.uniform(0.5, 3.0, size=n)
    single, batch = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    for k in range(n):
        single.add(fglocal.pose_pose_range_factor(A, B, la[k], lb[k], ranges[k], gtsam.noiseModel.Isotropic.Sigma(1, sigmas[k])))
    batch.add(fglocal.batch_pose_pose_range_factor(A, B, la, lb, ranges, sigmas))
    values = _values(a=(A, pose_a), b=(B, pose_b))
    assert batch.error(values) == pytest.approx(single.error(values), rel=1e-12)
    np.testing.assert_allclose(batch.linearize(values).hessian()[0], single.linearize(values).hessian()[0], rtol=1e-9, atol=1e-9)
    err, _, _ = pose_pose_range_errors_and_jacobians(pose_a, pose_b, la, lb, ranges, want_jacobian=False)
    expected = [np.linalg.norm(pose_a.transformFrom(la[k]) - pose_b.transformFrom(lb[k])) - ranges[k] for k in range(n)]
    np.testing.assert_allclose(err, expected, atol=FACTOR_ERROR_M)


@given(seeds)
def test_point_variable_factor_jacobians_match_numerical_derivatives(seed):
    rng = np.random.default_rng(seed)
    pose, local, ref = _pose(rng), rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
    factor = fglocal.range_factor_with_point_variables(gtsam.noiseModel.Isotropic.Sigma(1, 1.0), 700.0, a_pose_key=A, a_point_key=L, b_point_key=P)
    jac = factor.linearize(_values(a=(A, pose), l=(L, local), p=(P, ref))).jacobian()[0]

    def error(x, l_, p_):
        return factor.unwhitenedError(_values(a=(A, x), l=(L, l_), p=(P, p_)))

    _close(jac[:, :6], numericalDerivative31(error, pose, local, ref, delta=1e-5))
    _close(jac[:, 6:9], numericalDerivative32(error, pose, local, ref, delta=1e-5))
    _close(jac[:, 9:], numericalDerivative33(error, pose, local, ref, delta=1e-5))


@given(seeds)
def test_point_variable_factor_equals_range_factor_with_transform(seed):
    rng = np.random.default_rng(seed)
    pose, local, ref = _pose(rng), rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 1.5)
    ours = fglocal.range_factor_with_point_variables(noise, 800.0, a_pose_key=A, a_point=local, b_point_key=P)
    builtin = gtsam.RangeFactorWithTransform3D(A, P, 800.0, noise, gtsam.Pose3(gtsam.Rot3(), local))
    values = _values(a=(A, pose), p=(P, ref))
    assert abs(ours.error(values) - builtin.error(values)) < FACTOR_ERROR_M
    np.testing.assert_allclose(ours.linearize(values).jacobian()[0], builtin.linearize(values).jacobian()[0], atol=1e-9)


@pytest.mark.parametrize("kwargs, message", [
    ({"a_pose_key": A, "b_pose_key": A, "a_point": [0, 0, 0], "b_point": [1, 0, 0]}, "share a key"),
    ({"a_pose_key": A, "b_point": [1, 0, 0]}, "exactly one of a_point_key"),
    ({"a_pose_key": A, "a_point_key": L, "a_point": [0, 0, 0], "b_point": [1, 0, 0]}, "exactly one of a_point_key"),
])
def test_point_variable_factor_rejects_bad_ends(kwargs, message):
    with pytest.raises(fglocal.InputError, match=message):
        fglocal.range_factor_with_point_variables(gtsam.noiseModel.Unit.Create(1), 5.0, **kwargs)


def test_pose_pose_factor_rejects_one_key_for_both_ends():
    with pytest.raises(fglocal.InputError, match="same key"):
        fglocal.batch_pose_pose_range_factor(A, A, np.zeros((1, 3)), np.ones((1, 3)), [1.0])


def test_add_reference_ranges_uses_the_callers_keys_and_initializes_by_sdp(rng):
    problem, rot, trans = random_problem(rng, 12)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPoint3(P, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))  # the caller's own factor
    values.insert(P, np.zeros(3))
    pose = fglocal.add_reference_ranges(graph, values, A, problem)
    assert graph.size() == 2 and values.exists(A) and values.exists(P)
    assert np.allclose(pose.rotation().matrix(), rot, atol=1e-6) and np.allclose(pose.translation(), trans, atol=1e-3)
    assert fglocal.add_reference_ranges(graph, values, A, problem) is None  # present values are left alone


def test_gps_variables_share_a_key_and_get_one_prior(rng):
    problem, *_ = random_problem(rng, 8, sigma_m=1.0)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    keys = [gtsam.symbol("g", k // 2) for k in range(8)]  # pairs of ranges share a GPS fix
    fglocal.add_reference_ranges(graph, values, A, problem.subset(np.repeat(np.arange(0, 8, 2), 2)), gps_sigma_m=[1.0, 1.0, 2.0], reference_point_keys=keys)
    priors = [graph.at(i) for i in range(graph.size()) if isinstance(graph.at(i), gtsam.PriorFactorPoint3)]
    ranges = [graph.at(i) for i in range(graph.size()) if isinstance(graph.at(i), gtsam.RangeFactorWithTransform3D)]
    assert len(priors) == 4 and len(ranges) == 8 and values.size() == 5
    with pytest.raises(fglocal.InputError, match="reference_point_keys"):
        fglocal.add_reference_ranges(gtsam.NonlinearFactorGraph(), gtsam.Values(), A, problem, gps_sigma_m=1.0)


def test_add_link_ranges_localizes_a_neighbour_in_a_callers_graph(rng):
    from tests.sampling import random_network

    network, truth = random_network(rng, {"A": 10}, {("A", "B"): 10})
    star = network.star()["A"]
    links = ~network.is_reference_row
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    fglocal.add_reference_ranges(graph, values, A, star)
    fglocal.add_link_ranges(graph, values, A, B, network.a_point_m[links], network.b_point_m[links], network.range_m[links])
    rot_b, trans_b = truth["B"]
    values.insert(B, gtsam.Pose3(gtsam.Rot3(rot_b), trans_b).compose(gtsam.Pose3.Expmap(np.r_[0.05, -0.03, 0.02, 5.0, -3.0, 2.0])))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    assert np.allclose(result.atPose3(B).translation(), trans_b, atol=1e-4)


@pytest.mark.parametrize("build, per_range", [
    (lambda noise, problem: fglocal.batch_range_factor(A, problem.range_m, noise, problem.local_position_m, problem.ref_position_m), "range_factor"),
    (lambda noise, problem: fglocal.model_range_factor("6dof", A, problem.range_m, noise, problem.local_position_m, problem.ref_position_m),
     "model_range_factors"),
    (lambda noise, problem: fglocal.batch_pose_pose_range_factor(A, B, problem.range_m, noise, problem.local_position_m, problem.ref_position_m),
     "pose_pose_range_factor"),
])
def test_a_robust_noise_on_a_batch_factor_is_refused_with_the_per_range_factor(rng, build, per_range):
    problem, *_ = random_problem(rng, 8, sigma_m=1.0)
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), gtsam.noiseModel.Isotropic.Sigma(8, 1.0))
    with pytest.raises(fglocal.InputError, match=f"joint norm.*use {per_range} with a 1-dimensional Robust") as caught:
        build(robust, problem)
    assert "\n" not in str(caught.value)
    build(gtsam.noiseModel.Isotropic.Sigma(8, 1.0), problem)  # a Gaussian one is still taken
    one = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), gtsam.noiseModel.Isotropic.Sigma(1, 1.0))
    fglocal.range_factor(A, problem.range_m[0], one, problem.local_position_m[0], problem.ref_position_m[0])  # per range: fine


def test_add_reference_ranges_with_six_ranges_adds_the_factors_and_no_initial_value(rng):
    problem, *_ = random_problem(rng, 6)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    with pytest.warns(UserWarning, match="6 ranges .* no initial value"):
        assert fglocal.add_reference_ranges(graph, values, A, problem) is None
    assert graph.size() == 1 and not values.exists(A)
    pose = gtsam.Pose3(gtsam.Rot3(), np.ones(3))  # the caller's own value is inserted as before
    assert fglocal.add_reference_ranges(gtsam.NonlinearFactorGraph(), values, A, problem, initial=pose) is pose and values.exists(A)


def test_seed_pose_returns_the_pose_its_status_covariance_and_a_ready_prior():
    problem = fglocal.simulate(30, snr_db=40.0, seed=3).problem()
    seed = fglocal.seed_pose(problem, A)
    assert seed.status == fglocal.Status.OK and seed.status_reason == "" and seed.pose_key == A
    np.testing.assert_allclose(seed.covariance, seed.result.covariance)
    assert isinstance(seed.prior, gtsam.PriorFactorPose3) and seed.prior.keys() == [A]
    values = gtsam.Values()
    values.insert(A, seed.world_T_local)
    assert seed.prior.error(values) <= FACTOR_ERROR_M  # at its own estimate
    shifted = gtsam.Values()
    step = np.zeros(6)
    step[3] = np.sqrt(seed.covariance[3, 3])  # one sigma along the first translation axis
    shifted.insert(A, seed.world_T_local.retract(step))
    np.testing.assert_allclose(2.0 * seed.prior.error(shifted), step @ np.linalg.solve(seed.covariance, step), rtol=1e-6)


def test_seed_pose_of_an_ambiguous_or_unobservable_agent_gives_no_prior(rng):
    flight = fglocal.read_measurements_csv(FLIGHT).agents["uav2"]
    seed = fglocal.seed_pose(flight, A)
    assert seed.status == fglocal.Status.AMBIGUOUS and seed.prior is None and seed.world_T_local is not None
    assert isinstance(seed.prior_factor(), gtsam.PriorFactorPose3)  # asked for explicitly: built anyway
    line = fglocal.RangeProblem(np.column_stack([np.linspace(0, 900, 12), np.zeros(12), np.zeros(12)]),
                                np.column_stack([np.linspace(0, 500, 12), np.zeros(12), np.zeros(12)]),
                                np.linspace(1000, 1200, 12), None, None, "line")
    flat = fglocal.seed_pose(line, A)
    assert flat.status == fglocal.Status.UNOBSERVABLE and flat.prior is None and flat.covariance is None
    with pytest.raises(fglocal.ProblemError, match="no covariance"):
        flat.prior_factor()
    with pytest.raises(fglocal.InputError, match="6dof"):
        fglocal.seed_pose(flight, A, fglocal.SolveParams(model="4dof"))
