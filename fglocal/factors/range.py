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

from fglocal.core.measurement import residuals
from fglocal.errors import InputError
from fglocal.factors.arguments import as_key, as_noise, as_point, as_points, as_range, as_ranges, is_position
from fglocal.factors.range_kernel import range_terms

#: Below this distance [m] the direction u is undefined; the Jacobian is set to zero there.
MIN_DISTANCE_M = 1e-12
#: gtsam's Pose3 tangent [omega, v]: the first six of range_kernel's terms.
_POSE3_COLUMNS = np.arange(6)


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
    # compiled (fglocal.factors.range_kernel): dist and [l x R^T u, R^T u] (Pose3's tangent)
    matrix = world_T_local.matrix()
    dist, jacobian = range_terms(matrix[:3, :3], matrix[:3, 3], ref, local, _POSE3_COLUMNS, 0.0, want_jacobian)
    return residuals(dist, 0.0, 0.0, range_m), (jacobian if want_jacobian else None)


def range_factor(pose_key: int, range_m, noise_model, local_position, ref_position) -> gtsam.CustomFactor:
    """One range between an agent's INS point and a known reference position (gtsam's order).

    Args:
        pose_key: the caller's key of the agent's ``world_T_local`` (a ``gtsam.Pose3``).
        range_m: measured distance [m], > 0.
        noise_model: 1-dimensional gtsam noise model (Gaussian or robust), a sigma [m], or None (unit).
        local_position: the agent's INS position in its local frame [m] (the lever arm: 3 numbers,
            ``gtsam.Point3``, or a ``gtsam.Pose3`` body_T_sensor, whose translation is taken).
        ref_position: reference position in world coordinates [m].

    Returns:
        A ``gtsam.CustomFactor`` with error ``|world_T_local.transformFrom(local) - ref| - range``.
        A Python factor: it cannot be serialized by gtsam; :func:`range_factor_to_point` is the same
        mathematics on gtsam's C++ ``RangeFactorWithTransform3D`` with the reference as a Point3 variable.

    The 0.2 order ``(pose_key, ref_position, local_position, range_m, noise_model)`` is still accepted.
    """
    where = "range_factor"
    if is_position(range_m) and not is_position(ref_position):  # the 0.2 order: (key, ref, local, range, noise)
        range_m, noise_model, local_position, ref_position = local_position, ref_position, noise_model, range_m
    key = as_key(pose_key, "pose_key", where)
    measured = as_range(range_m, where)
    noise = as_noise(noise_model, 1, where)
    ref_row = as_point(ref_position, "ref_position", where)[None, :]
    local_row = as_point(local_position, "local_position", where)[None, :]
    range_row = np.array([measured])

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        pose = values.atPose3(this.keys()[0])
        err, jac = range_errors_and_jacobian(pose, ref_row, local_row, range_row, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jac
        return err

    return gtsam.CustomFactor(noise, [key], error)


def range_factor_to_point(pose_key: int, point_key: int, range_m, noise_model, local_position) -> gtsam.RangeFactorWithTransform3D:
    """One range between an agent's INS point and a reference position held as a ``Point3`` variable.

    gtsam's C++ ``RangeFactorWithTransform3D(pose_key, point_key, range_m, noise, body_T_sensor)``
    with body_T_sensor = Pose3(I, local_position): error |world_T_local.transformFrom(local) - p| - range,
    the same as :func:`range_factor` with the reference a variable. Linearises in about 1 us against
    about 9 us for the Python :func:`range_factor` (``scripts/bench_tracker.py``), and serializes and pickles with
    the graph. Pin a known reference with ``gtsam.PriorFactorPoint3`` (its GPS sigma) or
    ``gtsam.NonlinearEqualityPoint3``.
    """
    return _transform_range_factor(gtsam.RangeFactorWithTransform3D, "range_factor_to_point", pose_key, point_key, "point_key", range_m, noise_model,
                                   local_position, "the pose and the reference point are two variables")


def range_factor_to_pose(pose_key: int, other_pose_key: int, range_m, noise_model, local_position) -> gtsam.RangeFactorWithTransformPose3:
    """One range between an agent's INS point and the origin of another ``Pose3`` variable (e.g. the
    reference vehicle's GPS pose): gtsam's C++ ``RangeFactorWithTransformPose3`` with body_T_sensor =
    Pose3(I, local_position) on ``pose_key``; error |world_T_local.transformFrom(local) - other.translation()| - range."""
    return _transform_range_factor(gtsam.RangeFactorWithTransformPose3, "range_factor_to_pose", pose_key, other_pose_key, "other_pose_key", range_m,
                                   noise_model, local_position, "a range links two different poses")


def _transform_range_factor(factor_class, where: str, pose_key, other_key, other_name: str, range_m, noise_model, local_position, why: str):
    """gtsam's C++ range factor with body_T_sensor = Pose3(I, local_position), its arguments checked."""
    key, other = as_key(pose_key, "pose_key", where), as_key(other_key, other_name, where)
    if key == other:
        raise InputError(f"{where}: pose_key and {other_name} are the same key; {why}")
    lever = as_point(local_position, "local_position", where)
    return factor_class(key, other, as_range(range_m, where), as_noise(noise_model, 1, where), gtsam.Pose3(gtsam.Rot3(), lever))


def batch_range_factor(pose_key: int, range_m, noise_model=None, local_position_m=None, ref_position_m=None) -> gtsam.CustomFactor:
    """All of one agent's ranges as one factor (N-dimensional error, one vectorised evaluation).

    Args:
        pose_key: the caller's key of the agent's ``world_T_local``.
        range_m: (N,) measured distances [m].
        noise_model: an N-dimensional gtsam noise model, a sigma [m] (scalar or (N,)), or None (unit weights).
        local_position_m: (N, 3) INS positions in the agent's local frame [m].
        ref_position_m: (N, 3) reference positions in world coordinates [m].

    The summed cost equals that of N :func:`range_factor` s with the same sigmas. The 0.2 order
    ``(pose_key, ref_position_m, local_position_m, range_m, sigma_m)`` is still accepted.
    """
    where = "batch_range_factor"
    if np.ndim(range_m) == 2:  # the 0.2 order: (key, refs, locals, ranges, sigma)
        range_m, noise_model, local_position_m, ref_position_m = local_position_m, ref_position_m, noise_model, range_m
    key = as_key(pose_key, "pose_key", where)
    ranges = as_ranges(range_m, where)
    n = len(ranges)
    if local_position_m is None or ref_position_m is None:
        raise InputError(f"{where}: give local_position_m and ref_position_m, ({n}, 3) each [m]")
    local = as_points(local_position_m, n, "local_position_m", where)
    ref = as_points(ref_position_m, n, "ref_position_m", where)
    noise = as_noise(noise_model, n, where)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        pose = values.atPose3(this.keys()[0])
        err, jac = range_errors_and_jacobian(pose, ref, local, ranges, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jac
        return err

    return gtsam.CustomFactor(noise, [key], error)
