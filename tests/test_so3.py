import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from fglocal.core.so3 import geodesic_angle_rad, project_to_so3, rotation_from_yaw_pitch_roll_deg, skew, yaw_pitch_roll_deg
from tests.sampling import random_rotation, rotation_near
from tests.tolerances import ORTHONORMAL_ABS

seeds = st.integers(0, 2**32 - 1)


def _is_rotation(r):
    return np.allclose(r @ r.T, np.eye(3), atol=ORTHONORMAL_ABS * 10) and abs(np.linalg.det(r) - 1) < ORTHONORMAL_ABS * 10


@given(seeds)
def test_projection_is_a_rotation_and_fixes_rotations(seed):
    rng = np.random.default_rng(seed)
    rot = random_rotation(rng)
    assert _is_rotation(project_to_so3(rng.normal(size=(3, 3))))
    np.testing.assert_allclose(project_to_so3(rot), rot, atol=1e-12)
    np.testing.assert_allclose(project_to_so3(3.7 * rot), rot, atol=1e-12)  # scale does not matter


@given(seeds, st.sampled_from([1e-6, 0.1, 1.0, np.pi - 1e-3]))
def test_projection_is_the_closest_rotation(seed, angle):
    rng = np.random.default_rng(seed)
    rot = rotation_near(rng, angle)
    noisy = rot + 0.05 * rng.normal(size=(3, 3))
    best = project_to_so3(noisy)
    best_distance = np.linalg.norm(best - noisy)
    for _ in range(50):  # no sampled rotation near the answer is closer
        other = best @ rotation_near(rng, rng.uniform(1e-4, 0.3))
        assert np.linalg.norm(other - noisy) >= best_distance - 1e-12
        assert np.linalg.norm(random_rotation(rng) - noisy) >= best_distance - 1e-12


@given(seeds)
def test_determinant_fix_turns_reflections_into_rotations(seed):
    rng = np.random.default_rng(seed)
    reflection = random_rotation(rng) @ np.diag([1.0, 1.0, -1.0])
    out = project_to_so3(reflection)
    assert _is_rotation(out)
    # The fix flips the weakest direction only: the result is within the best distance 2 (one axis).
    assert np.linalg.norm(out - reflection) <= 2.0 + 1e-9


@given(seeds)
def test_yaw_pitch_roll_round_trip(seed):
    rng = np.random.default_rng(seed)
    yaw, pitch, roll = rng.uniform(-179, 179), rng.uniform(-89, 89), rng.uniform(-179, 179)
    rot = rotation_from_yaw_pitch_roll_deg(yaw, pitch, roll)
    assert _is_rotation(rot)
    np.testing.assert_allclose(yaw_pitch_roll_deg(rot), (yaw, pitch, roll), atol=1e-9)


def test_geodesic_angle_and_skew(rng):
    axis = np.array([0.0, 0.0, 1.0])
    assert abs(geodesic_angle_rad(np.eye(3), rotation_near(rng, 0.3, axis)) - 0.3) < 1e-12
    assert abs(geodesic_angle_rad(np.eye(3), rotation_near(rng, np.pi, axis)) - np.pi) < 1e-7
    v, w = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w), atol=1e-14)
