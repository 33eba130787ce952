"""SO(3) tools: Procrustes projection (paper eqs. svd of R and solution of specific procrustes),
geodesic angles, skew matrices and yaw/pitch/roll."""

from __future__ import annotations

import numpy as np


def project_to_so3(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest to ``matrix`` in the Frobenius norm (paper eq. Orthogonal Procrustes).

    With ``matrix = U S V^T``, the answer is ``U diag(1, 1, det(U V^T)) V^T``: the determinant fix
    flips the weakest singular direction when ``U V^T`` is a reflection.
    """
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    return u @ fix @ vt


def skew(vector: np.ndarray) -> np.ndarray:
    """The matrix [v]_x with [v]_x w = v x w."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def geodesic_angle_rad(a_R_b: np.ndarray, c_R_b: np.ndarray) -> np.ndarray:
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
    """Inverse of :func:`yaw_pitch_roll_deg`."""
    y, p, r = np.radians([yaw, pitch, roll])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return rz @ ry @ rx
