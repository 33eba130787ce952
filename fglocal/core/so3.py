"""Rotation toolkit, single and batched, on ``scipy.spatial.transform.Rotation``.

Procrustes projection (paper eqs. svd of R and solution of specific procrustes), exponential map,
uniform random rotations, rotations about the vertical (the gravity-aligned and planar models),
geodesic angles, skew matrices and yaw/pitch/roll. Every rotation helper of the package lives here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

E_Z = np.array([0.0, 0.0, 1.0])


def project_to_so3(matrix: np.ndarray) -> np.ndarray:
    """The rotation(s) closest to ``matrix`` in the Frobenius norm (paper eq. Orthogonal Procrustes).

    ``matrix`` is (3, 3) or a stack (..., 3, 3). With ``matrix = U S V^T`` the answer is
    ``U diag(1, 1, d) V^T`` with d = sign(det(U V^T)) (and d = 1 when the determinant is 0): the
    determinant fix flips the weakest singular direction when ``U V^T`` is a reflection.
    """
    from fglocal.core.checks import as_array


    u, _, vt = np.linalg.svd(as_array(matrix, "matrix", (..., 3, 3), "3x3 matrices"))
    det = np.linalg.det(u @ vt)
    fix = np.where(det < 0.0, -1.0, 1.0)
    u = u.copy()
    u[..., :, 2] *= fix[..., None]
    return u @ vt


def rotate_rows(rotation: np.ndarray, points: np.ndarray) -> np.ndarray:
    """R p for every row p of ``points`` (N, 3), i.e. ``points @ R.T``, with R.T made contiguous:
    a transposed 3x3 operand sends numpy's matmul to a multithreaded OpenBLAS path that was
    measured 15x slower at N = 1e5 on a loaded 2-core machine (120 ms against 7 ms)."""
    return np.asarray(points) @ np.ascontiguousarray(np.asarray(rotation).T)


def exp_map(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices Exp(omega) of rotation vectors ``omega`` (3,) or (K, 3) [rad]."""
    omega = np.asarray(omega, dtype=float)
    return Rotation.from_rotvec(omega.reshape(-1, 3)).as_matrix().reshape(omega.shape[:-1] + (3, 3))


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """(K, 3) rotation vectors -> (K, 3, 3) left Jacobians: Exp(phi + dphi) = Exp(J_l(phi) dphi) Exp(phi)
    to first order; J_l = I + (1 - cos t) / t^2 [phi]x + (t - sin t) / t^3 [phi]x^2."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-5
    th = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    k = skew(phi)
    return np.eye(3) + b[..., None, None] * k + c[..., None, None] * (k @ k)


def log_map(rotation: np.ndarray) -> np.ndarray:
    """Rotation vectors Log(R) [rad] of rotations (3, 3) or (K, 3, 3)."""
    rotation = np.asarray(rotation, dtype=float)
    return Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_rotvec().reshape(rotation.shape[:-2] + (3,))


def random_rotations(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 3, 3) rotations uniform on SO(3): normalised Gaussian quaternions (w, x, y, z drawn
    in that order, so a given seed gives the same rotations as fglocal always drew)."""
    quaternion_wxyz = rng.normal(size=(count, 4))
    return Rotation.from_quat(quaternion_wxyz[:, [1, 2, 3, 0]]).as_matrix()


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """One rotation uniform on SO(3) (the draw of :func:`random_rotations` with count 1)."""
    return random_rotations(rng, 1)[0]


def random_rotation_qr(rng: np.random.Generator, negate: bool = False) -> np.ndarray:
    """Uniform on SO(3) by QR of a Gaussian matrix with the sign fix, the determinant fixed by
    flipping the first column (or, with ``negate``, the whole matrix). Kept because the seeded
    benchmarks and tests draw their geometries this way; new code uses :func:`random_rotations`."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        if negate:
            return -q
        q[:, 0] = -q[:, 0]
    return q


def rz(psi: float) -> np.ndarray:
    """Rotation by ``psi`` [rad] about the vertical (world z)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rz_batch(psi: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations about z for a (K,) array of yaws [rad]."""
    psi = np.asarray(psi, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    out = np.zeros((len(psi), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1], out[:, 2, 2] = c, -s, s, c, 1.0
    return out


def drz(psi: float) -> np.ndarray:
    """d Rz / d psi."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def yaw_of(rotation: np.ndarray) -> float | np.ndarray:
    """The yaw [rad] of the rotation about z closest to ``rotation`` (Frobenius); batched over (..., 3, 3)."""
    r = np.asarray(rotation)
    yaw = np.arctan2(r[..., 1, 0] - r[..., 0, 1], r[..., 0, 0] + r[..., 1, 1])
    return float(yaw) if np.ndim(yaw) == 0 else yaw


def wrap_angle(psi):
    """``psi`` [rad] wrapped to (-pi, pi] (scalar or array)."""
    wrapped = np.arctan2(np.sin(psi), np.cos(psi))
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def is_gravity_aligned(rotation: np.ndarray, tol: float = 1e-9) -> bool:
    """True when ``rotation`` maps the vertical to itself (a rotation about z)."""
    return bool(abs(np.asarray(rotation)[2, 2] - 1.0) <= tol)


def skew(vector: np.ndarray) -> np.ndarray:
    """The matrix [v]_x with [v]_x w = v x w; (3,) -> (3, 3) or (K, 3) -> (K, 3, 3)."""
    v = np.asarray(vector, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b along the last axis with broadcasting (cheaper than ``np.cross`` on small batches)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def geodesic_angle_rad(a_R_b: np.ndarray, c_R_b: np.ndarray) -> float:
    """Angle of the rotation between two rotations [rad], in [0, pi].

    Uses |A - C|_F = 2 sqrt(2) sin(angle / 2), which keeps full precision for tiny angles
    (the trace formula's arccos loses half the digits near 0).
    """
    chord = np.linalg.norm(np.asarray(a_R_b) - np.asarray(c_R_b)) / (2.0 * np.sqrt(2.0))
    return float(2.0 * np.arcsin(np.clip(chord, 0.0, 1.0)))


def yaw_pitch_roll_deg(world_R_local: np.ndarray) -> tuple[float, float, float]:
    """Z-Y-X Euler angles [deg] of ``world_R_local = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r = np.asarray(world_R_local)
    yaw = np.degrees(np.arctan2(r[1, 0], r[0, 0]))
    pitch = np.degrees(-np.arcsin(np.clip(r[2, 0], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(r[2, 1], r[2, 2]))
    return float(yaw), float(pitch), float(roll)


def rotation_from_yaw_pitch_roll_deg(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Inverse of :func:`yaw_pitch_roll_deg`: Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()


def axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about ``axis`` (any length)."""
    axis = np.asarray(axis, dtype=float)
    return exp_map(axis / np.linalg.norm(axis) * angle_rad)
