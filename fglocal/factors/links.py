"""Ranges between two GPS-denied agents, and ranges whose end points are variables.

Each end of a range is a world point  p = T p_local  where T is an agent's ``world_T_local``
(a Pose3 variable, or the variable of any pose model of :mod:`fglocal.models`) or the identity (the reference, whose coordinates are world coordinates),
and p_local is either a known point or a Point3 variable (the GPS-noise and INS-noise options).
With u = (p_a - p_b) / |p_a - p_b| and e = |p_a - p_b| - range:

    de/dxi_a = [(l_a x (R_a^T u))^T, (R_a^T u)^T],   de/dl_a = (R_a^T u)^T,
    de/dxi_b = -[(l_b x (R_b^T u))^T, (R_b^T u)^T],  de/dl_b = -(R_b^T u)^T,

(right perturbation T * Exp([omega, v]) of each pose; for a world point without pose, R = I).
For any other pose model the pose's row is the same row in the model's chart: the model's columns
(``Model.factor_columns``) of the compiled terms [l x R^T u, R^T u, u], which is the full row times
the model's basis B(R) (:mod:`fglocal.models.base`); the Pose3 link is the case B = Pose3's tangent.

Range calibration of a link (docs/networks.md, "Range calibration"): each agent's radio carries a
bias b and a scale error k (1-vectors, as in :mod:`fglocal.factors.model`), and a link between a
and b measures  d = (1 + k_a + k_b) |p_a - p_b| + b_a + b_b  (the reference's radio the
calibration standard), so de/db_a = de/db_b = 1, de/dk_a = de/dk_b = |p_a - p_b|, and the pose
rows are the model's times 1 + k_a + k_b.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement import calibration_columns, residuals
from fglocal.core.so3 import rotate_rows
from fglocal.errors import InputError
from fglocal.factors.arguments import as_key, as_noise, as_point, as_points, as_range, as_ranges, is_position
from fglocal.factors.range_kernel import range_terms
from fglocal.models import Model, Pose6, get_model

#: The Pose3 tangent's columns of the compiled row (fglocal.factors.range_kernel).
POSE3_COLUMNS = np.arange(6)


def link_range_errors_and_jacobians(model: str | Model, a_pose: tuple[np.ndarray, np.ndarray], b_pose: tuple[np.ndarray, np.ndarray],
                                    a_local: np.ndarray, b_local: np.ndarray, range_m: np.ndarray, want_jacobian: bool = True,
                                    bias_m: float = 0.0, scale: float = 0.0):
    """Errors (M,) (1 + k) |R_a l_a + T_a - R_b l_b - T_b| + b - range of ranges between two agents
    of ``model`` and their (M, model.dof) Jacobians in each agent's parameters (``a_pose``,
    ``b_pose``: (R, T)); ``bias_m`` b and ``scale`` k are the link's (b_a + b_b, k_a + k_b).

    ``a_local``/``b_local`` are (M, 3) INS points of agents a and b in their own frames [m].
    """
    dist, jac_a, jac_b = _link_terms(get_model(model), a_pose, b_pose, a_local, b_local, want_jacobian, scale)
    return residuals(dist, bias_m, scale, range_m), jac_a, jac_b


def _link_terms(model: Model, a_pose, b_pose, a_local, b_local, want_jacobian: bool, scale: float):
    """(|p_a - p_b| (M,), the rows in a's and in b's parameters times 1 + k, or None without Jacobians)."""
    columns = np.array(model.factor_columns, dtype=np.int64)
    (a_rot, a_t), (b_rot, b_t) = a_pose, b_pose
    a_world = rotate_rows(a_rot, a_local) + a_t
    b_world = rotate_rows(b_rot, b_local) + b_t
    # the measurement model's row at each end, the other end's world point as its x (compiled):
    # d|p_a - p_b| / d delta_a, and the same distance's d / d delta_b, in the model's chart
    dist, jac_a = range_terms(a_rot, a_t, b_world, a_local, columns, scale, want_jacobian)
    if not want_jacobian:
        return dist, None, None
    _, jac_b = range_terms(b_rot, b_t, a_world, b_local, columns, scale, True)
    return dist, jac_a, jac_b


def pose_pose_range_errors_and_jacobians(a_T: gtsam.Pose3, b_T: gtsam.Pose3, a_local: np.ndarray, b_local: np.ndarray, range_m: np.ndarray, want_jacobian: bool = True):
    """Vectorised errors (M,) of ranges between two agents and their (M, 6) Jacobians for each pose
    (:func:`link_range_errors_and_jacobians` of the 6-DOF model).

    ``a_local``/``b_local`` are (M, 3) INS points of agents a and b in their own frames [m].
    """
    a_matrix, b_matrix = a_T.matrix(), b_T.matrix()
    return link_range_errors_and_jacobians(Pose6(), (a_matrix[:3, :3], a_matrix[:3, 3]), (b_matrix[:3, :3], b_matrix[:3, 3]),
                                           a_local, b_local, range_m, want_jacobian)


def _link_error(model: Model, a_local: np.ndarray, b_local: np.ndarray, ranges: np.ndarray, calibration: RangeCalibration = RangeCalibration()):
    """The factor's error: keys [a, b] then, per free calibration unknown (bias, scale), its a and b keys."""
    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        keys = this.keys()
        sums = [values.atVector(keys[2 + 2 * j])[0] + values.atVector(keys[3 + 2 * j])[0] for j in range(calibration.count)]
        bias, scale = calibration.split(sums)  # b_a + b_b, k_a + k_b
        dist, jac_a, jac_b = _link_terms(model, model.from_values(values, keys[0]), model.from_values(values, keys[1]), a_local, b_local,
                                         jacobians is not None, scale)
        if jacobians is not None:
            jacobians[0] = jac_a
            jacobians[1] = jac_b
            columns = calibration_columns(calibration, dist)  # de/db = 1, de/dk = |p_a - p_b|, for each radio
            for j in range(calibration.count):
                jacobians[2 + 2 * j] = columns[:, j:j + 1].copy()
                jacobians[3 + 2 * j] = columns[:, j:j + 1].copy()
        return residuals(dist, bias, scale, ranges)

    return error


def _link_arguments(where: str, a_key, b_key, range_m, a_local_m, b_local_m):
    """The two agents' distinct keys, the ranges and each end's INS points, checked (one line naming the argument)."""
    a, b = as_key(a_key, "a_key", where), as_key(b_key, "b_key", where)
    if a == b:
        raise InputError(f"{where}: a_key and b_key are the same key; a range links two different agents")
    ranges = as_ranges(range_m, where)
    n = len(ranges)
    return a, b, ranges, as_points(a_local_m, n, "a_local_m", where), as_points(b_local_m, n, "b_local_m", where)


def model_link_range_factor(model: str | Model, a_key: int, b_key: int, range_m, noise_model=None, a_local_m=None, b_local_m=None, *,
                            bias_keys: tuple[int, int] | None = None, scale_keys: tuple[int, int] | None = None) -> gtsam.CustomFactor:
    """All ranges between two GPS-denied agents as one factor on their variables of ``model`` (the
    model's gtsam variable at each key; M-dimensional error; gtsam's order after the model).

    Args:
        model: the pose model (or its name) of both agents.
        a_key, b_key: the caller's keys of the two agents' variables, distinct.
        range_m: (M,) measured distances [m], > 0.
        noise_model: an M-dimensional gtsam noise model, a sigma [m] (scalar or (M,)), or None (unit weights).
        a_local_m, b_local_m: (M, 3) each agent's INS point at each range, in its own frame [m].
        bias_keys: keys (a's, b's) of the two radios' range biases (1-vectors) [m], or None.
        scale_keys: keys (a's, b's) of the two radios' range scale errors (1-vectors) [-], or None.

    error_k = (1 + k_a + k_b) |R_a l_a,k + T_a - R_b l_b,k - T_b| + b_a + b_b - range_k (Jacobians
    in the module docstring; without calibration keys b = k = 0).
    """
    where = "model_link_range_factor"
    model = get_model(model)
    a, b, ranges, a_local, b_local = _link_arguments(where, a_key, b_key, range_m, a_local_m, b_local_m)
    n = len(ranges)
    calibration = RangeCalibration(bias=bias_keys is not None, scale=scale_keys is not None)
    keys = [a, b]
    for name, pair in (("bias_keys", bias_keys), ("scale_keys", scale_keys)):
        if pair is not None:
            if len(pair) != 2:
                raise InputError(f"{where}: {name} must be two keys (agent a's, agent b's), got {len(pair)}")
            keys += [as_key(pair[0], name, where), as_key(pair[1], name, where)]
    if len(set(keys)) != len(keys):
        raise InputError(f"{where}: the keys {keys} repeat one; every pose and calibration variable needs its own key")
    return gtsam.CustomFactor(as_noise(noise_model, n, where), keys, _link_error(model, a_local, b_local, ranges, calibration))


def batch_pose_pose_range_factor(a_key: int, b_key: int, range_m, noise_model=None, a_local_m=None, b_local_m=None) -> gtsam.CustomFactor:
    """All ranges between two GPS-denied agents a and b as one factor (M-dimensional error; gtsam's order).

    Args:
        a_key, b_key: the caller's keys of the two agents' ``world_T_local`` (Pose3), distinct.
        range_m: (M,) measured distances [m], > 0.
        noise_model: an M-dimensional gtsam noise model, a sigma [m] (scalar or (M,)), or None (unit weights).
        a_local_m, b_local_m: (M, 3) each agent's INS point at each range, in its own frame [m].

    error_k = |a_T.transformFrom(a_local_k) - b_T.transformFrom(b_local_k)| - range_k. The 0.2 order
    ``(a_key, b_key, a_local_m, b_local_m, range_m, sigma_m)`` is still accepted.
    """
    where = "batch_pose_pose_range_factor"
    if np.ndim(range_m) == 2:  # the 0.2 order: (a, b, a_local, b_local, ranges, sigma)
        range_m, noise_model, a_local_m, b_local_m = a_local_m, b_local_m, range_m, noise_model
    a, b, ranges, a_local, b_local = _link_arguments(where, a_key, b_key, range_m, a_local_m, b_local_m)
    return gtsam.CustomFactor(as_noise(noise_model, len(ranges), where), [a, b], _link_error(Pose6(), a_local, b_local, ranges))


def pose_pose_range_factor(a_key: int, b_key: int, range_m, noise_model, a_local_position, b_local_position) -> gtsam.CustomFactor:
    """One range between two GPS-denied agents, each end an INS point of its own agent (gtsam's order:
    keys, range [m], noise model (1-dimensional, Gaussian or robust; or a sigma [m]), lever arms).

    With ``b_local_position`` zero this is gtsam's C++ ``RangeFactorWithTransformPose3``
    (:func:`fglocal.factors.range.range_factor_to_pose`); gtsam has no factor with a lever arm on
    both ends, so this one is a Python factor. The 0.2 order ``(a_key, b_key, a_local, b_local,
    range_m, noise_model)`` is still accepted.
    """
    where = "pose_pose_range_factor"
    if is_position(range_m):  # the 0.2 order
        range_m, noise_model, a_local_position, b_local_position = a_local_position, b_local_position, range_m, noise_model
    a, b = as_key(a_key, "a_key", where), as_key(b_key, "b_key", where)
    if a == b:
        raise InputError(f"{where}: a_key and b_key are the same key; a range links two different agents")
    measured = as_range(range_m, where)
    noise = as_noise(noise_model, 1, where)
    a_local = as_point(a_local_position, "a_local_position", where)[None, :]
    b_local = as_point(b_local_position, "b_local_position", where)[None, :]
    return gtsam.CustomFactor(noise, [a, b], _link_error(Pose6(), a_local, b_local, np.array([measured])))


def range_factor_with_point_variables(range_m, noise_model=None, *,
                                      a_pose_key: int | None = None, a_point_key: int | None = None, a_point=None,
                                      b_pose_key: int | None = None, b_point_key: int | None = None, b_point=None) -> gtsam.CustomFactor:
    """One range whose end points may be variables (GPS-noise and INS-noise options).

    Each end is ``T p``: T is the Pose3 at ``*_pose_key`` (omit for the reference: world
    coordinates) and p is the Point3 variable at ``*_point_key`` or, when that is omitted, the
    known point ``*_point`` [m]. A reference position with GPS noise is an end with only a point
    key (pair it with ``gtsam.PriorFactorPoint3``); an INS point with noise is an end with a pose
    key and a point key (pair it with a prior at the INS value, in the agent's frame).

    error = |T_a p_a - T_b p_b| - range_m; Jacobians in the header of this section. gtsam's order
    (range [m], then the noise model: 1-dimensional, a sigma [m] or None); the keys are keywords
    because either end may have none. The 0.2 order ``(noise_model, range_m, ...)`` is still accepted.
    """
    where = "range_factor_with_point_variables"
    if isinstance(range_m, gtsam.noiseModel.Base):  # the 0.2 order: (noise, range)
        range_m, noise_model = noise_model, range_m
    measured = as_range(range_m, where)
    noise_model = as_noise(noise_model, 1, where)
    sides = []
    keys: list[int] = []
    for name, pose_key, point_key, point in (("a", a_pose_key, a_point_key, a_point), ("b", b_pose_key, b_point_key, b_point)):
        if (point_key is None) == (point is None):
            raise InputError(f"end {name}: give exactly one of {name}_point_key (a Point3 variable) and {name}_point (a known point)")
        pose_key = None if pose_key is None else as_key(pose_key, f"{name}_pose_key", where)
        point_key = None if point_key is None else as_key(point_key, f"{name}_point_key", where)
        pose_slot = None if pose_key is None else len(keys)
        if pose_key is not None:
            keys.append(pose_key)
        point_slot = None if point_key is None else len(keys)
        if point_key is not None:
            keys.append(point_key)
        fixed = None if point is None else as_point(point, f"{name}_point", where)
        sides.append((pose_slot, point_slot, fixed))
    if len(set(keys)) != len(keys):
        raise InputError("range_factor_with_point_variables: the two ends share a key; a range links two different points")

    eye, origin = np.eye(3), np.zeros(3)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        these = this.keys()
        ends: list = []  # (R, T, the end's point in its own frame): a known or variable world point has R = I, T = 0
        for pose_slot, point_slot, fixed in sides:
            local = np.asarray(fixed if point_slot is None else values.atPoint3(these[point_slot]), dtype=float)[None]
            if pose_slot is None:
                ends.append((eye, origin, local))
            else:
                matrix = values.atPose3(these[pose_slot]).matrix()
                ends.append((matrix[:3, :3], matrix[:3, 3], local))
        world = [local @ rot.T + t for rot, t, local in ends]
        # the measurement model's row at each end, the other end's world point as its x (compiled):
        # [l x R^T u, R^T u] in the end's Pose3 tangent, and R^T u its derivative by the end's own point
        rows = [range_terms(rot, t, other, local, POSE3_COLUMNS, 0.0, jacobians is not None) for (rot, t, local), other in zip(ends, world[::-1])]
        if jacobians is not None:
            for (_, row), (pose_slot, point_slot, _) in zip(rows, sides):
                if pose_slot is not None:
                    jacobians[pose_slot] = row
                if point_slot is not None:
                    jacobians[point_slot] = row[:, 3:].copy()
        return residuals(rows[0][0], 0.0, 0.0, measured)

    return gtsam.CustomFactor(noise_model, keys, error)
