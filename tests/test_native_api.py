"""The gtsam-native API: factors in gtsam's order against their gtsam twins and numerical Jacobians,
the 0.2 orders, noise and lever-arm conversions, wrong types, serialization, Pose3 in and out."""

import pickle
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11
from hypothesis import given, settings
from hypothesis import strategies as st

import fglocal
from tests.sampling import random_rotation
from tests.tolerances import FACTOR_ERROR_M, JACOBIAN_REL, OFFSET_ROTATION_SIGMA

seeds = st.integers(0, 2**32 - 1)
FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
A, B, P = gtsam.symbol("a", 1), gtsam.symbol("b", 2), gtsam.symbol("p", 3)


def _pose(rng):
    return gtsam.Pose3(gtsam.Rot3(random_rotation(rng)), rng.normal(scale=800.0, size=3))


def _values(**items):
    values = gtsam.Values()
    for key, value in items.values():
        values.insert(key, value)
    return values


def _error(factor, values):
    return np.asarray(factor.unwhitenedError(values))


@settings(max_examples=20)
@given(seeds)
def test_range_factor_equals_its_cpp_twin_and_the_numerical_jacobian(seed):
    rng = np.random.default_rng(seed)
    pose, ref, local = _pose(rng), rng.normal(scale=500.0, size=3), rng.normal(scale=300.0, size=3)
    ours = fglocal.range_factor(A, 900.0, 1.5, local, ref)
    twin = fglocal.range_factor_to_point(A, P, 900.0, 1.5, local)
    assert isinstance(twin, gtsam.RangeFactorWithTransform3D)
    values = _values(a=(A, pose), p=(P, ref))
    assert abs(_error(ours, values)[0] - _error(twin, values)[0]) < FACTOR_ERROR_M
    np.testing.assert_allclose(ours.linearize(values).jacobian()[0], twin.linearize(values).jacobian()[0][:, :6], atol=1e-9)
    numeric = numericalDerivative11(lambda x: _error(ours, _values(a=(A, x))), pose, delta=1e-5)
    analytic = ours.linearize(_values(a=(A, pose))).jacobian()[0] * 1.5
    np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_REL * np.abs(numeric).max() * 10, rtol=JACOBIAN_REL)


@settings(max_examples=10)
@given(seeds)
def test_range_factor_to_pose_is_the_range_to_the_other_poses_origin(seed):
    rng = np.random.default_rng(seed)
    pose, other, local = _pose(rng), _pose(rng), rng.normal(scale=300.0, size=3)
    cpp = fglocal.range_factor_to_pose(A, B, 700.0, None, local)
    assert isinstance(cpp, gtsam.RangeFactorWithTransformPose3)
    python = fglocal.pose_pose_range_factor(A, B, 700.0, None, local, np.zeros(3))
    values = _values(a=(A, pose), b=(B, other))
    assert abs(_error(cpp, values)[0] - _error(python, values)[0]) < FACTOR_ERROR_M
    np.testing.assert_allclose(cpp.linearize(values).jacobian()[0], python.linearize(values).jacobian()[0], atol=1e-9)


def test_pose_pose_factor_jacobians_match_numerical_derivatives(rng):
    pose_a, pose_b = _pose(rng), _pose(rng)
    la, lb = rng.normal(scale=200.0, size=3), rng.normal(scale=200.0, size=3)
    factor = fglocal.pose_pose_range_factor(A, B, 1000.0, 1.0, la, lb)
    linear = factor.linearize(_values(a=(A, pose_a), b=(B, pose_b)))
    num_a = numericalDerivative11(lambda x: _error(factor, _values(a=(A, x), b=(B, pose_b))), pose_a, delta=1e-5)
    num_b = numericalDerivative11(lambda x: _error(factor, _values(a=(A, pose_a), b=(B, x))), pose_b, delta=1e-5)
    for analytic, numeric in ((linear.jacobian()[0][:, :6], num_a), (linear.jacobian()[0][:, 6:], num_b)):
        np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_REL * np.abs(numeric).max() * 10, rtol=JACOBIAN_REL)


def test_the_old_argument_orders_build_the_same_factors(rng):
    pose, other = _pose(rng), _pose(rng)
    n = 5
    ref, local, lb = rng.normal(scale=500.0, size=(n, 3)), rng.normal(scale=300.0, size=(n, 3)), rng.normal(scale=300.0, size=(n, 3))
    ranges, sigmas = rng.uniform(500, 1500, n), rng.uniform(1, 3, n)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 2.0)
    values = _values(a=(A, pose), b=(B, other), p=(P, ref[0]))
    pairs = [
        (fglocal.range_factor(A, ranges[0], noise, local[0], ref[0]), fglocal.range_factor(A, ref[0], local[0], ranges[0], noise)),
        (fglocal.batch_range_factor(A, ranges, sigmas, local, ref), fglocal.batch_range_factor(A, ref, local, ranges, sigmas)),
        (fglocal.pose_pose_range_factor(A, B, ranges[0], noise, local[0], lb[0]), fglocal.pose_pose_range_factor(A, B, local[0], lb[0], ranges[0], noise)),
        (fglocal.batch_pose_pose_range_factor(A, B, ranges, sigmas, local, lb), fglocal.batch_pose_pose_range_factor(A, B, local, lb, ranges, sigmas)),
        (fglocal.range_factor_with_point_variables(ranges[0], noise, a_pose_key=A, a_point=local[0], b_point_key=P),
         fglocal.range_factor_with_point_variables(noise, ranges[0], a_pose_key=A, a_point=local[0], b_point_key=P)),
        (fglocal.model_range_factor("6dof", A, ranges, sigmas, local, ref), fglocal.model_range_factor("6dof", A, ref, local, ranges, sigmas)),
    ]
    for new, old in pairs:
        np.testing.assert_allclose(_error(new, values), _error(old, values), atol=FACTOR_ERROR_M)
        assert new.error(values) == pytest.approx(old.error(values), rel=1e-12)


def test_a_sigma_is_a_noise_model_and_a_pose3_lever_arm_is_its_translation(rng):
    pose, ref, local = _pose(rng), rng.normal(scale=500.0, size=3), rng.normal(scale=300.0, size=3)
    values = _values(a=(A, pose))
    reference = fglocal.range_factor(A, 800.0, gtsam.noiseModel.Isotropic.Sigma(1, 2.0), local, ref)
    body_T_sensor = gtsam.Pose3(gtsam.Rot3(random_rotation(rng)), local)
    for factor in (fglocal.range_factor(A, 800.0, 2.0, local, ref), fglocal.range_factor(A, 800.0, 2.0, body_T_sensor, gtsam.Point3(ref))):
        assert factor.error(values) == pytest.approx(reference.error(values), rel=1e-12)
    unit = fglocal.range_factor(A, 800.0, None, local, ref)
    assert unit.error(values) == pytest.approx(4.0 * reference.error(values), rel=1e-12)


@pytest.mark.parametrize("build, field", [
    (lambda: fglocal.range_factor("a1", 800.0, 1.0, [0, 0, 0], [1, 1, 1]), "pose_key"),
    (lambda: fglocal.range_factor(A, "far", 1.0, [0, 0, 0], [1, 1, 1]), "range_m"),
    (lambda: fglocal.range_factor(A, 800.0, "loud", [0, 0, 0], [1, 1, 1]), "noise_model"),
    (lambda: fglocal.range_factor(A, 800.0, gtsam.noiseModel.Unit.Create(3), [0, 0, 0], [1, 1, 1]), "dimension"),
    (lambda: fglocal.range_factor(A, 800.0, 1.0, [0, 0], [1, 1, 1]), "local_position"),
    (lambda: fglocal.range_factor(A, 800.0, 1.0, [0, 0, 0], None), "ref_position"),
    (lambda: fglocal.range_factor_to_point(A, A, 800.0, 1.0, [0, 0, 0]), "same key"),
    (lambda: fglocal.range_factor_to_point(A, P, -1.0, 1.0, [0, 0, 0]), "range_m"),
    (lambda: fglocal.range_factor_to_pose(A, 2.5, 800.0, 1.0, [0, 0, 0]), "other_pose_key"),
    (lambda: fglocal.batch_range_factor(A, [800.0, 900.0], -1.0, np.zeros((2, 3)), np.ones((2, 3))), "sigma"),
    (lambda: fglocal.batch_range_factor(A, [800.0, 900.0], 1.0, np.zeros((3, 3)), np.ones((2, 3))), "local_position_m"),
    (lambda: fglocal.batch_pose_pose_range_factor(A, A, [1.0], None, np.zeros((1, 3)), np.ones((1, 3))), "same key"),
    (lambda: fglocal.model_range_factors("6dof", A, [1.0, 2.0], [1.0], np.zeros((2, 3)), np.ones((2, 3))), "noise models"),
])
def test_wrong_types_are_one_line_fglocal_errors(build, field):
    with pytest.raises(fglocal.InputError, match=field) as info:
        build()
    assert "\n" not in str(info.value)


def test_a_graph_of_the_cpp_factors_serializes_and_pickles(rng):
    pose, other, ref, local = _pose(rng), _pose(rng), rng.normal(scale=500.0, size=3), rng.normal(scale=300.0, size=3)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(fglocal.range_factor_to_point(A, P, 900.0, 2.0, local))
    graph.add(fglocal.range_factor_to_pose(A, B, 800.0, 2.0, local))
    graph.add(gtsam.PriorFactorPoint3(P, ref, gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
    values = _values(a=(A, pose), b=(B, other), p=(P, ref))
    restored = gtsam.NonlinearFactorGraph()
    restored.deserialize(graph.serialize())
    assert restored.size() == 3 and restored.error(values) == pytest.approx(graph.error(values), rel=1e-12)
    unpickled = pickle.loads(pickle.dumps(graph))
    assert unpickled.error(values) == pytest.approx(graph.error(values), rel=1e-12)


def test_pose3_in_and_out():
    flight = fglocal.read_measurements_csv(FLIGHT).agents["uav2"]
    result = fglocal.solve_agent(flight, fglocal.SolveParams(region=None))
    assert isinstance(result.world_T_local, gtsam.Pose3) and isinstance(result.initial.world_T_local, gtsam.Pose3)
    again = fglocal.solve_agent(flight, fglocal.SolveParams(region=None), initial=result.world_T_local)
    # the same minimum, to what LM's cost tolerance fixes: a fraction of each direction's own 1-sigma (the flight's height is 1.7 km)
    xi = result.world_T_local.localCoordinates(again.world_T_local)
    assert np.all(np.abs(xi) <= OFFSET_ROTATION_SIGMA * np.sqrt(np.diagonal(result.covariance)))
    # uniqueness not checked by a search, but the mirror is: uav2's mirror fits (p = 1.00), as the search finds too
    assert again.status == result.status == fglocal.Status.AMBIGUOUS and any(f.code == fglocal.Code.SEARCH_OFF for f in again.findings)
    assert result.best_fit_world_T_local.equals(result.world_T_local, 1e-12)
    with pytest.raises(fglocal.InputError, match="initial"):
        fglocal.solve_agent(flight, initial="identity")


def test_an_unobservable_result_keeps_its_best_fit_under_its_name(rng):
    t = np.linspace(0.0, 1.0, 12)[:, None]
    line = np.hstack([t * 900.0, t * 300.0, t * 0.0])  # the agent flies a straight line: the roll about it is free
    ref = np.column_stack([600 * np.cos(4 * t[:, 0]), 600 * np.sin(4 * t[:, 0]), 200 + 50 * t[:, 0]])
    world = line @ random_rotation(rng).T + [200.0, -100.0, 300.0]
    problem = fglocal.RangeProblem(ref, line, np.linalg.norm(world - ref, axis=1) + rng.normal(scale=0.5, size=12), sigma_m=0.5)
    result = fglocal.solve_agent(problem, fglocal.SolveParams(region=None))
    assert result.status == fglocal.Status.UNOBSERVABLE and result.world_T_local is None
    assert isinstance(result.best_fit_world_T_local, gtsam.Pose3)


def test_the_constants_and_covariance_helpers_are_exported():
    assert fglocal.MIN_UNIQUE_MEASUREMENTS == 7 and fglocal.MIN_SOLVABLE_MEASUREMENTS == 6
    assert callable(fglocal.world_sigmas) and callable(fglocal.point_covariances_world)
    assert gtsam.Symbol(fglocal.pose_key(0)).chr() != ord("x")  # not gtsam's usual robot-pose symbol
