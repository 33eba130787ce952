import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11
from hypothesis import given
from hypothesis import strategies as st

import fglocal
from fglocal.factors.range import range_errors_and_jacobian
from tests.sampling import random_rotation, rotation_near
from tests.tolerances import FACTOR_ERROR_M, JACOBIAN_REL

seeds = st.integers(0, 2**32 - 1)
KEY = gtsam.symbol("x", 7)  # a caller's own key, not fglocal's
POINT_KEY = gtsam.symbol("p", 0)


def _pose(rng, angle=None):
    rot = random_rotation(rng) if angle is None else rotation_near(rng, angle)
    return gtsam.Pose3(gtsam.Rot3(rot), rng.normal(scale=800.0, size=3))


def _factor_error(factor, pose):
    values = gtsam.Values()
    values.insert(KEY, pose)
    return factor.unwhitenedError(values)


@given(seeds, st.sampled_from([None, 1e-7, np.pi - 1e-4]))
def test_jacobian_matches_numerical_derivative(seed, angle):
    rng = np.random.default_rng(seed)
    pose = _pose(rng, angle)
    ref, local = rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
    factor = fglocal.range_factor(KEY, ref, local, 1000.0, gtsam.noiseModel.Isotropic.Sigma(1, 2.0))
    values = gtsam.Values()
    values.insert(KEY, pose)
    analytic = factor.linearize(values).jacobian()[0] * 2.0  # undo the whitening by 1 / sigma
    numeric = numericalDerivative11(lambda p: _factor_error(factor, p), pose, delta=1e-5)
    scale = np.abs(numeric).max()
    np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_REL * scale * 10, rtol=JACOBIAN_REL)


@given(seeds)
def test_error_matches_gtsam_range_factor_with_transform(seed):
    rng = np.random.default_rng(seed)
    pose = _pose(rng)
    ref, local = rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 1.5)
    ours = fglocal.range_factor(KEY, ref, local, 900.0, noise)
    builtin = gtsam.RangeFactorWithTransform3D(KEY, POINT_KEY, 900.0, noise, gtsam.Pose3(gtsam.Rot3(), local))
    values = gtsam.Values()
    values.insert(KEY, pose)
    values.insert(POINT_KEY, ref)
    assert abs(ours.unwhitenedError(values)[0] - builtin.unwhitenedError(values)[0]) < FACTOR_ERROR_M
    assert abs(ours.error(values) - builtin.error(values)) < FACTOR_ERROR_M
    # Same Jacobian with respect to the pose.
    np.testing.assert_allclose(ours.linearize(values).jacobian()[0], builtin.linearize(values).jacobian()[0][:, :6], atol=1e-9)


def test_batch_factor_equals_sum_of_range_factors(rng):
    pose = _pose(rng)
    n = 12
    ref, local = rng.normal(scale=500.0, size=(n, 3)), rng.normal(scale=500.0, size=(n, 3))
    ranges, sigmas = rng.uniform(500, 1500, size=n), rng.uniform(0.5, 3.0, size=n)
    single = gtsam.NonlinearFactorGraph()
    for k in range(n):
        single.add(fglocal.range_factor(KEY, ref[k], local[k], ranges[k], gtsam.noiseModel.Isotropic.Sigma(1, sigmas[k])))
    batch = gtsam.NonlinearFactorGraph()
    batch.add(fglocal.batch_range_factor(KEY, ref, local, ranges, sigmas))
    values = gtsam.Values()
    values.insert(KEY, pose)
    assert abs(single.error(values) - batch.error(values)) < 1e-9 * max(1.0, single.error(values))
    h_single = single.linearize(values).hessian()[0]
    h_batch = batch.linearize(values).hessian()[0]
    np.testing.assert_allclose(h_single, h_batch, rtol=1e-10, atol=1e-10)


def test_range_factor_works_in_a_users_graph_with_isam2(rng):
    """The factor sits beside the user's own factors and keys, in iSAM2."""
    truth = _pose(rng)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(KEY, truth.compose(gtsam.Pose3.Expmap(rng.normal(scale=0.05, size=6))), gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
    for _ in range(20):
        ref, local = rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
        graph.add(fglocal.range_factor(KEY, ref, local, float(np.linalg.norm(truth.transformFrom(local) - ref)), gtsam.noiseModel.Isotropic.Sigma(1, 0.01)))
    initial = gtsam.Values()
    initial.insert(KEY, truth.compose(gtsam.Pose3.Expmap(rng.normal(scale=0.02, size=6))))
    params = gtsam.ISAM2Params()
    params.relinearizeSkip = 1
    params.setRelinearizeThreshold(1e-9)
    isam = gtsam.ISAM2(params)
    isam.update(graph, initial)
    for _ in range(10):
        isam.update()
    estimate = isam.calculateEstimatePose3(KEY)
    assert truth.localCoordinates(estimate) == pytest.approx(np.zeros(6), abs=1e-4)


def test_range_errors_are_vectorised_consistently(rng):
    pose = _pose(rng)
    ref, local = rng.normal(size=(5, 3)) * 100, rng.normal(size=(5, 3)) * 100
    err, jac = range_errors_and_jacobian(pose, ref, local, np.full(5, 10.0))
    for k in range(5):
        e1, j1 = range_errors_and_jacobian(pose, ref[k:k + 1], local[k:k + 1], np.array([10.0]))
        assert e1[0] == pytest.approx(err[k])
        np.testing.assert_allclose(j1[0], jac[k])


@pytest.mark.parametrize("kwargs, field", [
    ({"ref_position": [1.0, 2.0]}, "ref_position"),
    ({"local_position": [np.nan, 0, 0]}, "local_position"),
    ({"range_m": -1.0}, "range_m"),
    ({"range_m": float("nan")}, "range_m"),
])
def test_range_factor_rejects_bad_input(kwargs, field):
    args = {"ref_position": [0.0, 0, 0], "local_position": [1.0, 0, 0], "range_m": 5.0}
    args.update(kwargs)
    with pytest.raises(fglocal.InputError, match=field):
        fglocal.range_factor(KEY, noise_model=gtsam.noiseModel.Isotropic.Sigma(1, 1.0), **args)
