import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fglocal.core.normalization import Normalization
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.errors import ProblemError
from fglocal.initialization.lifting import DIM, ConstraintSet, constraint_matrices, lifted_system, theta_from_pose
from fglocal.initialization.sdp import SdpSettings, linear_initialize, sdp_initialize
from tests.sampling import random_problem

seeds = st.integers(0, 2**32 - 1)


def _normalized_truth(problem, rot, trans):
    norm = Normalization.for_problem(problem)
    a, b = lifted_system(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m)
    return norm, a, b, theta_from_pose(rot, norm.translation_to_normalized(rot, trans))


@given(seeds)
def test_lifted_system_is_exact_on_noise_free_data(seed):
    problem, rot, trans = random_problem(np.random.default_rng(seed), 12)
    _, a, b, theta = _normalized_truth(problem, rot, trans)
    np.testing.assert_allclose(a @ theta, b, atol=1e-10)  # paper eq. (short z2)


@given(seeds, st.sampled_from(list(ConstraintSet)))
def test_true_lifted_point_satisfies_every_constraint(seed, constraints):
    problem, rot, trans = random_problem(np.random.default_rng(seed), 8)
    *_, theta = _normalized_truth(problem, rot, trans)
    x = np.append(theta, 1.0)
    qs = constraint_matrices(constraints)
    assert len(qs) == (14 if constraints == ConstraintSet.PAPER else 14 + 3 + 3 + 9)
    for q in qs:
        assert q.shape == (DIM, DIM) and np.allclose(q, q.T)
        assert abs(x @ q @ x) < 1e-10


def test_a_reflection_violates_the_determinant_constraints(rng):
    problem, rot, trans = random_problem(rng, 8)
    reflected = rot @ np.diag([1.0, 1.0, -1.0])
    x = np.append(theta_from_pose(reflected, trans / 1e3), 1.0)
    residuals = [abs(x @ q @ x) for q in constraint_matrices(ConstraintSet.EXTENDED)[14 + 6:]]
    assert max(residuals) > 0.5  # the paper's 14 alone cannot tell det -1 from +1


@settings(max_examples=8)
@given(seeds, st.sampled_from([SdpSettings(), SdpSettings(rlt=True)]))
def test_sdp_recovers_noise_free_truth_closely(seed, sdp_settings):
    problem, rot, trans = random_problem(np.random.default_rng(seed), 12)
    estimate = sdp_initialize(problem, sdp_settings)
    assert estimate.sdp.status == "optimal"
    assert estimate.sdp.eigenvalue_ratio > 10
    # The relaxation is solved to interior-point accuracy only; LM polishes (see test_solver).
    assert geodesic_angle_rad(estimate.world_R_local, rot) < 0.05
    scene = np.ptp(problem.ref_position_m, axis=0).max() + np.linalg.norm(trans)
    assert np.linalg.norm(estimate.world_t_local - trans) < 0.05 * scene
    assert len(estimate.sdp.eigenvalues) == 3 and estimate.sdp.eigenvalues[0] >= estimate.sdp.eigenvalues[1]


@given(seeds)
def test_linear_initializer_is_exact_without_noise(seed):
    problem, rot, trans = random_problem(np.random.default_rng(seed), 20)
    estimate = linear_initialize(problem)
    assert geodesic_angle_rad(estimate.world_R_local, rot) < 1e-7
    np.testing.assert_allclose(estimate.world_t_local, trans, atol=1e-6 * np.linalg.norm(trans) + 1e-6)


def test_linear_initializer_needs_sixteen_measurements(rng):
    problem, *_ = random_problem(rng, 15)
    with pytest.raises(ProblemError, match="16"):
        linear_initialize(problem)
