"""GTSAM range factors that a user can add to any ``gtsam.NonlinearFactorGraph`` (paper Sec. III-C).

Each factor links the reference position ``ref`` (world coordinates, known) to the INS point
``local`` of a GPS-denied agent, transformed by that agent's pose ``world_T_local``:

    e = || world_T_local.transformFrom(local) - ref || - range          (paper eq. MLE)

Jacobian with respect to gtsam's right perturbation ``world_T_local * Exp([omega, v])``:
with p = R local + T and u = (p - ref) / |p - ref|,

    de/domega = -u^T R [local]_x = (local x (R^T u))^T,    de/dv = u^T R.

Two shapes are offered: :func:`range_factor`, one factor per range (what a pipeline that receives
ranges one at a time wants), and :func:`batch_range_factor`, one factor over all of an agent's
ranges that evaluates them in one vectorised call (what fglocal's own solver uses: the Python
callback is paid once per linearisation instead of once per range; ``scripts/bench_pipeline.py``
measures both against gtsam's C++ ``RangeFactorWithTransform3D``). Ranges between two agents and
ranges whose end points are variables are in :mod:`fglocal.factors.links`; the factors of any
pose model (with a range bias, or one per range for a robust loss) in :mod:`fglocal.factors.model`.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fglocal.core.so3 import rotate_rows
from fglocal.errors import InputError

#: Below this distance [m] the direction u is undefined; the Jacobian is set to zero there.
MIN_DISTANCE_M = 1e-12


def as_point(value, name: str) -> np.ndarray:
    point = np.asarray(value, dtype=float).reshape(-1)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise InputError(f"{name} must be 3 finite numbers [m], got {value!r}")
    return point


def range_noise(n: int, sigma_m) -> gtsam.noiseModel.Base:
    """The noise model of ``n`` ranges with standard deviations ``sigma_m`` (scalar or (n,)) [m];
    unit weights when ``sigma_m`` is None."""
    if sigma_m is None:
        return gtsam.noiseModel.Unit.Create(n)
    sigma = np.broadcast_to(np.asarray(sigma_m, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
        raise InputError("sigma_m must be positive standard deviations of the ranges [m]; omit it for unit weights")
    return gtsam.noiseModel.Diagonal.Sigmas(sigma)


def range_errors_and_jacobian(world_T_local: gtsam.Pose3, ref: np.ndarray, local: np.ndarray, range_m: np.ndarray, want_jacobian: bool = True):
    """Vectorised range errors (N,) and their (N, 6) Jacobian at ``world_T_local``.

    ``ref`` and ``local`` are (N, 3) [m]; ``range_m`` is (N,) [m].
    """
    rot = world_T_local.rotation().matrix()
    diff = rotate_rows(rot, local) + (world_T_local.translation() - ref)
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    error = dist - range_m
    if not want_jacobian:
        return error, None
    unit = diff / np.maximum(dist, MIN_DISTANCE_M)[:, None]
    unit[dist < MIN_DISTANCE_M] = 0.0
    unit_local = unit @ rot  # rows: (R^T u_k)^T
    jacobian = np.hstack([np.cross(local, unit_local), unit_local])
    return error, jacobian


def range_factor(pose_key: int, ref_position, local_position, range_m: float, noise_model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """One range between a known reference position and an agent's INS point.

    Args:
        pose_key: the caller's key of the agent's ``world_T_local`` (a ``gtsam.Pose3``).
        ref_position: reference position in world coordinates [m], 3 numbers.
        local_position: the agent's INS position in its local frame [m], 3 numbers.
        range_m: measured distance [m], > 0.
        noise_model: 1-dimensional gtsam noise model (e.g. ``noiseModel.Isotropic.Sigma(1, sigma_m)``,
            or a robust model).

    Returns:
        A ``gtsam.CustomFactor`` with error ``|world_T_local.transformFrom(local) - ref| - range``.
    """
    ref = as_point(ref_position, "ref_position")
    local = as_point(local_position, "local_position")
    measured = float(range_m)
    if not np.isfinite(measured) or measured <= 0:
        raise InputError(f"range_m must be a positive distance [m], got {range_m!r}")
    if noise_model.dim() != 1:
        raise InputError(f"noise_model must be 1-dimensional, got dimension {noise_model.dim()}")
    ref_row, local_row, range_row = ref[None, :], local[None, :], np.array([measured])

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        pose = values.atPose3(this.keys()[0])
        err, jac = range_errors_and_jacobian(pose, ref_row, local_row, range_row, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jac
        return err

    return gtsam.CustomFactor(noise_model, [pose_key], error)


def batch_range_factor(pose_key: int, ref_position_m, local_position_m, range_m, sigma_m=None) -> gtsam.CustomFactor:
    """All of one agent's ranges as one factor (N-dimensional error, one vectorised evaluation).

    Args:
        pose_key: the caller's key of the agent's ``world_T_local``.
        ref_position_m: (N, 3) reference positions in world coordinates [m].
        local_position_m: (N, 3) INS positions in the agent's local frame [m].
        range_m: (N,) measured distances [m].
        sigma_m: (N,) or scalar range standard deviation [m]; None for unit weights.

    The summed cost equals that of N :func:`range_factor` s with the same sigmas.
    """
    ref = np.ascontiguousarray(ref_position_m, dtype=float)
    local = np.ascontiguousarray(local_position_m, dtype=float)
    ranges = np.ascontiguousarray(range_m, dtype=float)
    n = len(ranges)
    if ref.shape != (n, 3) or local.shape != (n, 3):
        raise InputError(f"batch_range_factor: ref_position_m {ref.shape} and local_position_m {local.shape} must both be ({n}, 3)")
    noise = range_noise(n, sigma_m)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        pose = values.atPose3(this.keys()[0])
        err, jac = range_errors_and_jacobian(pose, ref, local, ranges, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jac
        return err

    return gtsam.CustomFactor(noise, [pose_key], error)
