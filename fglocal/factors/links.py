"""Ranges between two GPS-denied agents, and ranges whose end points are variables.

Each end of a range is a world point  p = T p_local  where T is an agent's ``world_T_local``
(a Pose3 variable) or the identity (the reference, whose coordinates are world coordinates),
and p_local is either a known point or a Point3 variable (the GPS-noise and INS-noise options).
With u = (p_a - p_b) / |p_a - p_b| and e = |p_a - p_b| - range:

    de/dxi_a = [(l_a x (R_a^T u))^T, (R_a^T u)^T],   de/dl_a = (R_a^T u)^T,
    de/dxi_b = -[(l_b x (R_b^T u))^T, (R_b^T u)^T],  de/dl_b = -(R_b^T u)^T,

(right perturbation T * Exp([omega, v]) of each pose; for a world point without pose, R = I).
"""

from __future__ import annotations

import gtsam
import numpy as np

from fglocal.core.so3 import rotate_rows
from fglocal.errors import InputError
from fglocal.factors.range import MIN_DISTANCE_M, as_point, range_noise


def pose_pose_range_errors_and_jacobians(a_T: gtsam.Pose3, b_T: gtsam.Pose3, a_local: np.ndarray, b_local: np.ndarray, range_m: np.ndarray, want_jacobian: bool = True):
    """Vectorised errors (M,) of ranges between two agents and their (M, 6) Jacobians for each pose.

    ``a_local``/``b_local`` are (M, 3) INS points of agents a and b in their own frames [m].
    """
    rot_a, rot_b = a_T.rotation().matrix(), b_T.rotation().matrix()
    diff = (rotate_rows(rot_a, a_local) + a_T.translation()) - (rotate_rows(rot_b, b_local) + b_T.translation())
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    error = dist - range_m
    if not want_jacobian:
        return error, None, None
    unit = diff / np.maximum(dist, MIN_DISTANCE_M)[:, None]
    unit[dist < MIN_DISTANCE_M] = 0.0
    unit_a, unit_b = unit @ rot_a, unit @ rot_b  # rows (R_a^T u)^T, (R_b^T u)^T
    jac_a = np.hstack([np.cross(a_local, unit_a), unit_a])
    jac_b = -np.hstack([np.cross(b_local, unit_b), unit_b])
    return error, jac_a, jac_b


def _pose_pose_error(a_local: np.ndarray, b_local: np.ndarray, ranges: np.ndarray):
    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        keys = this.keys()
        err, jac_a, jac_b = pose_pose_range_errors_and_jacobians(values.atPose3(keys[0]), values.atPose3(keys[1]), a_local, b_local, ranges, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jac_a
            jacobians[1] = jac_b
        return err

    return error


def batch_pose_pose_range_factor(a_key: int, b_key: int, a_local_m, b_local_m, range_m, sigma_m=None) -> gtsam.CustomFactor:
    """All ranges between two GPS-denied agents a and b as one factor (M-dimensional error).

    Args:
        a_key, b_key: the caller's keys of the two agents' ``world_T_local`` (Pose3), distinct.
        a_local_m, b_local_m: (M, 3) each agent's INS point at each range, in its own frame [m].
        range_m: (M,) measured distances [m], > 0.
        sigma_m: (M,) or scalar range standard deviation [m]; None for unit weights.

    error_k = |a_T.transformFrom(a_local_k) - b_T.transformFrom(b_local_k)| - range_k.
    """
    a_local = np.ascontiguousarray(a_local_m, dtype=float)
    b_local = np.ascontiguousarray(b_local_m, dtype=float)
    ranges = np.ascontiguousarray(range_m, dtype=float).reshape(-1)
    n = len(ranges)
    if a_local.shape != (n, 3) or b_local.shape != (n, 3):
        raise InputError(f"batch_pose_pose_range_factor: a_local_m {a_local.shape} and b_local_m {b_local.shape} must both be ({n}, 3)")
    if a_key == b_key:
        raise InputError("batch_pose_pose_range_factor: a_key and b_key are the same key; a range links two different agents")
    if not np.all(np.isfinite(ranges)) or np.any(ranges <= 0):
        raise InputError("batch_pose_pose_range_factor: range_m must be positive distances [m]")
    return gtsam.CustomFactor(range_noise(n, sigma_m), [a_key, b_key], _pose_pose_error(a_local, b_local, ranges))


def pose_pose_range_factor(a_key: int, b_key: int, a_local_position, b_local_position, range_m: float, noise_model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """One range between two GPS-denied agents (each end an INS point of its own agent).

    ``noise_model`` is 1-dimensional (Gaussian or robust); see :func:`batch_pose_pose_range_factor`.
    """
    a_local = as_point(a_local_position, "a_local_position")[None, :]
    b_local = as_point(b_local_position, "b_local_position")[None, :]
    measured = float(range_m)
    if not np.isfinite(measured) or measured <= 0:
        raise InputError(f"range_m must be a positive distance [m], got {range_m!r}")
    if noise_model.dim() != 1:
        raise InputError(f"noise_model must be 1-dimensional, got dimension {noise_model.dim()}")
    if a_key == b_key:
        raise InputError("pose_pose_range_factor: a_key and b_key are the same key; a range links two different agents")
    return gtsam.CustomFactor(noise_model, [a_key, b_key], _pose_pose_error(a_local, b_local, np.array([measured])))


def range_factor_with_point_variables(noise_model: gtsam.noiseModel.Base, range_m: float, *,
                                      a_pose_key: int | None = None, a_point_key: int | None = None, a_point=None,
                                      b_pose_key: int | None = None, b_point_key: int | None = None, b_point=None) -> gtsam.CustomFactor:
    """One range whose end points may be variables (GPS-noise and INS-noise options).

    Each end is ``T p``: T is the Pose3 at ``*_pose_key`` (omit for the reference: world
    coordinates) and p is the Point3 variable at ``*_point_key`` or, when that is omitted, the
    known point ``*_point`` [m]. A reference position with GPS noise is an end with only a point
    key (pair it with ``gtsam.PriorFactorPoint3``); an INS point with noise is an end with a pose
    key and a point key (pair it with a prior at the INS value, in the agent's frame).

    error = |T_a p_a - T_b p_b| - range_m; Jacobians in the header of this section.
    """
    measured = float(range_m)
    if not np.isfinite(measured) or measured <= 0:
        raise InputError(f"range_m must be a positive distance [m], got {range_m!r}")
    if noise_model.dim() != 1:
        raise InputError(f"noise_model must be 1-dimensional, got dimension {noise_model.dim()}")
    sides = []
    keys: list[int] = []
    for name, pose_key, point_key, point in (("a", a_pose_key, a_point_key, a_point), ("b", b_pose_key, b_point_key, b_point)):
        if (point_key is None) == (point is None):
            raise InputError(f"end {name}: give exactly one of {name}_point_key (a Point3 variable) and {name}_point (a known point)")
        pose_slot = None if pose_key is None else len(keys)
        if pose_key is not None:
            keys.append(pose_key)
        point_slot = None if point_key is None else len(keys)
        if point_key is not None:
            keys.append(point_key)
        fixed = None if point is None else as_point(point, f"{name}_point")
        sides.append((pose_slot, point_slot, fixed))
    if len(set(keys)) != len(keys):
        raise InputError("range_factor_with_point_variables: the two ends share a key; a range links two different points")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        these = this.keys()
        ends: list = []
        for pose_slot, point_slot, fixed in sides:
            local = np.asarray(fixed if point_slot is None else values.atPoint3(these[point_slot]))
            if pose_slot is None:
                ends.append((None, local, local))
            else:
                pose = values.atPose3(these[pose_slot])
                ends.append((pose.rotation().matrix(), local, pose.transformFrom(local)))
        diff = ends[0][2] - ends[1][2]
        dist = float(np.linalg.norm(diff))
        if jacobians is not None:
            unit = diff / dist if dist > MIN_DISTANCE_M else np.zeros(3)
            for sign, (rot, local, _), (pose_slot, point_slot, _) in zip((1.0, -1.0), ends, sides):
                unit_local = unit if rot is None else rot.T @ unit
                if pose_slot is not None:
                    jacobians[pose_slot] = sign * np.concatenate([np.cross(local, unit_local), unit_local])[None, :]
                if point_slot is not None:
                    jacobians[point_slot] = sign * unit_local[None, :]
        return np.array([dist - measured])

    return gtsam.CustomFactor(noise_model, keys, error)
