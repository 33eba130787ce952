"""The same property tests over every pose model, through the one pipeline (jaxlie-style: one
parametrisation runs each test for every model in fglocal.models.MODELS).

For each model: the factor's Jacobian (with the range bias and scale keys) against numerical
derivatives on the model's own variable,
noise-free recovery, invariance to a UTM-sized offset of the world frame, and the reported
covariance equal to sigma^2 (J^T J)^-1 with J the numerical Jacobian of the ranges in the model's
parameters.
"""

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11
from hypothesis import given, settings
from hypothesis import strategies as st

from fglocal import RangeProblem, SolveParams, Status, solve_agent
from fglocal.core.measurement import range_geometry
from fglocal.core.so3 import geodesic_angle_rad, random_rotation
from fglocal.factors.model import model_range_factor
from fglocal.models import MODELS
from tests.sampling import smooth_trajectory
from tests.tolerances import JACOBIAN_REL, NOISE_FREE_ROTATION_RAD, NOISE_FREE_TRANSLATION_REL, OFFSET_ROTATION_RAD, OFFSET_TRANSLATION_REL

EVERY_MODEL = pytest.mark.parametrize("model", list(MODELS.values()), ids=list(MODELS))
seeds = st.integers(0, 2**32 - 1)
UTM_OFFSET_M = np.array([4.5e5, 6.1e6, 120.0])


def model_problem(model, rng: np.random.Generator, n: int, sigma_m: float = 0.0, offset_m=np.zeros(3)):
    """A random problem whose true transform is one of ``model``'s poses: (problem, R, T)."""
    rot, trans = model.project(random_rotation(rng), rng.normal(scale=300.0, size=3))
    extent = rng.uniform(300.0, 1500.0)
    ref, local = smooth_trajectory(rng, n, extent), smooth_trajectory(rng, n, extent)
    gap = rng.normal(size=3) * [1.0, 1.0, 0.3]
    ref = ref + gap / np.linalg.norm(gap) * rng.uniform(500.0, 1200.0) + trans + rot @ local.mean(axis=0)
    ranges = np.linalg.norm(local @ rot.T + trans - ref, axis=1) + sigma_m * rng.normal(size=n)
    return RangeProblem(ref + offset_m, local, ranges, sigma_m=sigma_m if sigma_m > 0 else None), rot, trans + offset_m


def scene_m(problem) -> float:
    return float(np.ptp(np.vstack([problem.ref_position_m, problem.local_position_m]), axis=0).max())


@EVERY_MODEL
@settings(max_examples=8)
@given(seeds)
def test_factor_jacobian_matches_numerical_derivative(model, seed):
    rng = np.random.default_rng(seed)
    key, bias_key, scale_key = gtsam.symbol("q", 1), gtsam.symbol("c", 1), gtsam.symbol("s", 1)
    ref, local = rng.normal(scale=500.0, size=(6, 3)), rng.normal(scale=500.0, size=(6, 3))
    factor = model_range_factor(model, key, ref, local, rng.uniform(500, 1500, 6), 1.0, bias_key, scale_key)
    rot, trans = model.project(random_rotation(rng), rng.normal(scale=800.0, size=3))
    value, bias, scale = model.to_value(rot, trans), np.array([rng.normal(scale=10.0)]), np.array([rng.normal(scale=0.05)])

    def error_at(v, b=bias, k=scale):
        values = gtsam.Values()
        values.insert(key, v)
        values.insert(bias_key, b)
        values.insert(scale_key, k)
        return factor.unwhitenedError(values)

    values = gtsam.Values()
    values.insert(key, value)
    values.insert(bias_key, bias)
    values.insert(scale_key, scale)
    analytic = factor.linearize(values).jacobian()[0]
    numeric = np.hstack([numericalDerivative11(error_at, value, delta=1e-6), numericalDerivative11(lambda b: error_at(value, b), bias, delta=1e-6),
                         numericalDerivative11(lambda k: error_at(value, bias, k), scale, delta=1e-6)])
    np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_REL * np.abs(numeric).max() * 10, rtol=JACOBIAN_REL)


@EVERY_MODEL
@settings(max_examples=6)
@given(seeds, st.integers(10, 30))
def test_noise_free_recovery(model, seed, n):
    problem, rot, trans = model_problem(model, np.random.default_rng(seed), n)
    result = solve_agent(problem, SolveParams(model=model))
    assert result.status in (Status.OK, Status.AMBIGUOUS), result.status_reason
    assert result.model == model.name and result.dof == model.dof
    assert geodesic_angle_rad(result.world_R_local, rot) < NOISE_FREE_ROTATION_RAD
    assert np.linalg.norm(result.world_t_local - trans) < NOISE_FREE_TRANSLATION_REL * scene_m(problem)
    assert all(a.residual_rms_m > 1e-3 for a in result.alternatives)  # no other exact solution


@EVERY_MODEL
@settings(max_examples=4)
@given(seeds)
def test_answers_do_not_change_when_the_world_frame_moves_far(model, seed):
    offset = model.project(np.eye(3), UTM_OFFSET_M)[1]  # an offset the model's frames can take (horizontal for the planar model)
    near, _, _ = model_problem(model, np.random.default_rng(seed), 15, sigma_m=2.0)
    far, _, _ = model_problem(model, np.random.default_rng(seed), 15, sigma_m=2.0, offset_m=offset)
    a, b = solve_agent(near, SolveParams(model=model)), solve_agent(far, SolveParams(model=model))
    assert a.status == b.status
    assert geodesic_angle_rad(a.world_R_local, b.world_R_local) < OFFSET_ROTATION_RAD
    assert np.linalg.norm(a.world_t_local + offset - b.world_t_local) < OFFSET_TRANSLATION_REL * scene_m(near)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-5, atol=1e-9 * np.abs(a.covariance).max())


def _numerical_jacobian(model, problem, rot, trans, step=1e-6):
    """d ranges / d (model parameters at world_T_local), by central differences through the model's retraction."""
    columns = []
    for k in range(model.dof):
        delta = np.zeros((1, model.dof))
        delta[0, k] = step
        ranges = []
        for sign in (1.0, -1.0):
            r, t = model.retract(rot[None], trans[None], sign * delta)
            ranges.append(range_geometry(r[0], t[0], problem.ref_position_m, problem.local_position_m)[1])
        columns.append((ranges[0] - ranges[1]) / (2 * step))
    return np.stack(columns, axis=1)


@EVERY_MODEL
@pytest.mark.parametrize("seed", [3, 4])
def test_covariance_is_sigma_squared_inverse_information(model, seed):
    problem, _, _ = model_problem(model, np.random.default_rng(seed), 20, sigma_m=3.0)
    result = solve_agent(problem, SolveParams(model=model))
    jac = _numerical_jacobian(model, problem, result.world_R_local, result.world_t_local)
    expected = 9.0 * np.linalg.inv(jac.T @ jac)  # sigma = 3 m; central differences limit the agreement to ~1e-6
    assert np.linalg.norm(result.model_covariance - expected) < 1e-4 * np.linalg.norm(expected)
    pose_expected = model.pose_covariance(result.world_R_local, expected)
    assert np.linalg.norm(result.covariance - pose_expected) < 1e-4 * np.linalg.norm(pose_expected)


@EVERY_MODEL
def test_the_models_jacobian_is_the_full_jacobian_times_its_basis(model, rng):
    from fglocal.core.measurement import full_jacobian
    from fglocal.models.base import Model

    rot, trans = model.project(random_rotation(rng), rng.normal(scale=300.0, size=3))
    ref, local = rng.normal(scale=500.0, size=(9, 3)), rng.normal(scale=500.0, size=(9, 3))
    diff, dist = range_geometry(rot, trans, ref, local)
    np.testing.assert_allclose(model.jacobian(rot, local, diff, dist), full_jacobian(rot, local, diff, dist) @ model.basis(rot), atol=1e-9)
    np.testing.assert_allclose(model.jacobian(rot, local, diff, dist), Model.jacobian(model, rot, local, diff, dist), atol=1e-9)
    batch = np.stack([rot, rot])  # batched, as the screening calls it
    bdiff, bdist = range_geometry(batch, np.stack([trans, trans]), ref, local)
    np.testing.assert_allclose(model.jacobian(batch, local, bdiff, bdist)[1], model.jacobian(rot, local, diff, dist), atol=1e-9)


@EVERY_MODEL
def test_the_compiled_factor_terms_give_the_models_jacobian(model, rng):
    """The batch factor's numba kernel: its distances and its columns ``factor_columns`` are the
    model's own (numpy) distances and Jacobian, also with a range on top of its reference."""
    from fglocal.factors.range_kernel import range_terms

    rot, trans = model.project(random_rotation(rng), rng.normal(scale=300.0, size=3))
    ref, local = rng.normal(scale=500.0, size=(9, 3)), rng.normal(scale=500.0, size=(9, 3))
    ref[4] = rot @ local[4] + trans  # a zero range: its direction is undefined, its row 0
    diff, dist = range_geometry(rot, trans, ref, local)
    columns = np.array(model.factor_columns)
    kernel_dist, jacobian = range_terms(rot, trans, ref, local, columns, 0.0, True)
    np.testing.assert_allclose(kernel_dist, dist, rtol=1e-14, atol=1e-9)
    np.testing.assert_allclose(jacobian, model.jacobian(rot, local, diff, dist), atol=1e-9)
    np.testing.assert_allclose(range_terms(rot, trans, ref, local, columns, 0.5, True)[1], 1.5 * jacobian, atol=1e-9)
    assert range_terms(rot, trans, ref, local, columns, 0.0, False)[1].shape == (0, len(columns))
