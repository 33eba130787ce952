"""The measurement model, written once: the range, its residual and its Jacobian rows (numpy).

Every solver of fglocal (one agent, the drift chain, networks, the tracker, planning) evaluates
one model of a range between an agent's INS point and a point x in world axes (the reference's
GPS position, or another agent's transformed INS point):

    p = R l + T,   d = (1 + k) |p - x| + b + noise                    (paper eq. (1), with the
                                                                        range calibration b, k)

with b [m] the range bias and k [-] the scale error (:class:`fglocal.core.calibration.RangeCalibration`
says which are estimated; both 0 otherwise). Its derivatives, in any chart of the pose: a step
delta rotates the lever q (the point relative to the chart's pivot) by A delta (A: the rotation's
tangent in world axes) and translates it by B_t delta, so dp = (A delta) x q + B_t delta and

    dr/d delta = (1 + k) [(q x u)^T A + u^T B_t],   dr/db = 1,   dr/dk = |p - x|,

u = (p - x) / |p - x| (0 where p = x). The model's own chart (``Model.basis``: R' = R Exp(B_omega
delta), T' = T + B_t delta) is q = R l, A = R B_omega, which gives the full row
[(l x R^T u)^T, u^T] in (omega local, dt world) (paper Sec. III-C).

Three evaluators share this arithmetic and nothing else writes it out (docs/design.md,
"One measurement model"): this module (the numpy reference, batched), its compiled twin
:mod:`fglocal.core.measurement_kernel` (one range at a time, called by every compiled loop: the
search's screen and polish, the region walks, the gtsam factors' callbacks), and the gtsam
factor family (:mod:`fglocal.factors.model`, whose callback calls the compiled row).
``tests/test_measurement.py`` checks the three against each other and against numerical derivatives.
"""

from __future__ import annotations

import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.so3 import cross, rotate_rows

#: Below this distance [same units as the inputs] a range direction is undefined; its Jacobian row is 0.
MIN_DISTANCE = 1e-12


def range_geometry(rotation: np.ndarray, translation: np.ndarray, ref: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(diff, dist) of p - x = R l + T - x for one pose or a batch.

    ``rotation`` (3, 3) or (K, 3, 3), ``translation`` (3,) or (K, 3); ``ref`` and ``local`` (N, 3),
    or (K, N, 3) when each batch element has its own data. Returns diff (.., N, 3), dist (.., N).
    """
    if np.ndim(rotation) == 2:
        diff = rotate_rows(rotation, local) + (translation - ref)
    else:
        lever = local if np.ndim(local) == 3 else local[None]
        diff = np.matmul(lever, np.ascontiguousarray(rotation.transpose(0, 2, 1))) + (translation[:, None, :] - ref)
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    return diff, dist


def unit_vectors(diff: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """u = diff / dist per range (0 where the two points coincide)."""
    unit = diff / np.maximum(dist, MIN_DISTANCE)[..., None]
    if np.any(dist < MIN_DISTANCE):
        unit = np.where((dist < MIN_DISTANCE)[..., None], 0.0, unit)
    return unit


def unit_directions(rotation: np.ndarray, diff: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, R^T u) per range: the unit direction from x to p in world and local axes."""
    unit = unit_vectors(diff, dist)
    unit_local = unit @ rotation if np.ndim(rotation) == 2 else np.einsum("kni,kij->knj", unit, rotation, optimize=True)  # rows (R^T u)^T
    return unit, unit_local


def full_jacobian(rotation: np.ndarray, local: np.ndarray, diff: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(.., N, 6) d|p - x| / d(omega local, dt world): rows [(l x R^T u)^T, u^T] (the model's chart)."""
    unit, unit_local = unit_directions(rotation, diff, dist)
    return np.concatenate([cross(local, unit_local), unit], axis=-1)


def pose3_rows(rotation: np.ndarray, local: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """(.., N, 6) d|p - x| / d xi in gtsam's Pose3 right tangent (omega, v body): [(l x R^T u)^T, (R^T u)^T]
    (the model's chart with B = diag(I, R)). ``rotation`` (3, 3) or (K, 3, 3); a range between two
    unknown frames is this row for each end, the second negated."""
    unit_local = unit @ rotation if np.ndim(rotation) == 2 else np.einsum("kni,kij->knj", unit, rotation, optimize=True)
    return np.concatenate([cross(local, unit_local), unit_local], axis=-1)


def pose_rows(lever: np.ndarray, unit: np.ndarray, a: np.ndarray, b_t: np.ndarray) -> np.ndarray:
    """(.., N, d) d|p - x| / d delta = (q x u)^T A + u^T B_t in a chart with lever ``lever`` (.., N, 3),
    world rotation tangent ``a`` (.., 3, d) and translation columns ``b_t`` (3, d)."""
    return np.matmul(cross(lever, unit), a) + unit @ b_t


def _against(value, dist: np.ndarray) -> np.ndarray:
    """A calibration value (scalar, (K,) or (K, 1)) shaped to broadcast against ``dist`` (.., N)."""
    value = np.asarray(value, dtype=float)
    if 0 < value.ndim < np.ndim(dist) and value.shape == np.shape(dist)[:value.ndim]:
        return value.reshape(value.shape + (1,) * (np.ndim(dist) - value.ndim))
    return value


def predicted(dist: np.ndarray, bias, scale) -> np.ndarray:
    """(1 + k) |p - x| + b, broadcast over batches (``bias``/``scale`` scalars, (K,) or (K, 1) against ``dist`` (K, N))."""
    if isinstance(bias, float) and isinstance(scale, float):  # one pose (the gtsam factors' callbacks): no broadcasting to arrange
        return (1.0 + scale) * dist + bias
    return (1.0 + _against(scale, dist)) * dist + _against(bias, dist)


def residuals(dist: np.ndarray, bias, scale, ranges) -> np.ndarray:
    """r = (1 + k) |p - x| + b - d: predicted minus measured [m]."""
    return predicted(dist, bias, scale) - ranges


def calibration_columns(calibration: RangeCalibration, dist: np.ndarray) -> np.ndarray:
    """(.., N, count) dr/d(free calibration unknowns): dr/db = 1, dr/dk = |p - x|."""
    cols = []
    if calibration.bias:
        cols.append(np.ones(np.shape(dist)))
    if calibration.scale:
        cols.append(np.asarray(dist, dtype=float))
    return np.stack(cols, axis=-1) if cols else np.zeros(np.shape(dist) + (0,))


def jacobian(rows: np.ndarray, dist: np.ndarray, scale, calibration: RangeCalibration) -> np.ndarray:
    """The full (.., N, dof + count) Jacobian of r: [(1 + k) pose rows, calibration columns]."""
    factor = 1.0 + _against(scale, dist)[..., None] if np.ndim(scale) else 1.0 + float(scale)
    return np.concatenate([rows * factor, calibration_columns(calibration, dist)], axis=-1)


def whitened_cost(residual: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """sum_k w_k r_k^2 along the last axis (w = 1 / sigma^2, or robust weights)."""
    return np.sum(residual * residual * weights, axis=-1)
