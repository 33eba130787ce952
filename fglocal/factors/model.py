"""Range factors for any pose model (:mod:`fglocal.models`), with optional range-calibration variables.

Like :mod:`fglocal.factors.range`, every constructor takes the caller's keys and returns
``gtsam.CustomFactor`` s for the caller's graph. The pose key holds the model's gtsam variable
(``Pose3`` for 6 DOF, the Vector [psi, T] for 4 DOF, [psi, t_x, t_y] for the planar model); the
optional bias key a 1-vector b [m], the constant offset of every range of one agent, and the
optional scale key a 1-vector k [-], its scale error (d = (1 + k) |R l + T - x| + b + noise,
de/db = 1, de/dk = |R l + T - x|; with the bias alone and a Pose3 this is the model of gtsam's
``RangeFactorWithTransformBias3D``, vectorised). The pose Jacobian is the model's
(:meth:`fglocal.models.base.Model.jacobian`) times 1 + k, so one formula serves every model, and
:class:`fglocal.core.calibration.RangeCalibration` supplies the calibration columns for both.

Robust m-estimators: gtsam's ``noiseModel.Robust`` applies its loss to the *norm of the whole
whitened error* of a factor (verified: a 3-dimensional Huber factor's error equals
rho(|e|), not sum rho(e_i)). A robust model around an N-dimensional batch factor would therefore
down-weight all ranges together; robust graphs use one factor per range (:func:`model_range_factors`).
"""

from __future__ import annotations

import gtsam
import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement import residuals
from fglocal.errors import InputError
from fglocal.factors.arguments import as_key, as_noise, as_points, as_ranges
from fglocal.factors.range_kernel import range_terms
from fglocal.models import Model, get_model


def _arrays(where: str, range_m, local_position_m, ref_position_m):
    ranges = as_ranges(range_m, where)
    n = len(ranges)
    return as_points(ref_position_m, n, "ref_position_m", where), as_points(local_position_m, n, "local_position_m", where), ranges


def _legacy_order(range_m, ref_position_m) -> bool:
    """The 0.2 order (model, key, refs, locals, ranges, sigma): a position table where gtsam puts the ranges."""
    return np.ndim(range_m) == 2 or (np.shape(range_m) == (3,) and np.size(ref_position_m) == 1)


def _factor(model: Model, noise, pose_key: int, bias_key: int | None, scale_key: int | None, ref, local, ranges) -> gtsam.CustomFactor:
    calibration = RangeCalibration(bias=bias_key is not None, scale=scale_key is not None)
    keys = [pose_key] + [k for k in (bias_key, scale_key) if k is not None]

    columns = np.array(model.factor_columns, dtype=np.int64)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        rotation, translation = model.from_values(values, pose_key)
        bias = values.atVector(bias_key)[0] if bias_key is not None else 0.0
        scale = values.atVector(scale_key)[0] if scale_key is not None else 0.0
        # compiled (the measurement model's row): the distances and the model's Jacobian (its columns of [l x R^T u, R^T u, u]) times 1 + k
        dist, jacobian = range_terms(rotation, translation, ref, local, columns, scale, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jacobian
            if calibration.bias:
                jacobians[1] = np.ones((len(dist), 1))
            if calibration.scale:
                jacobians[1 + int(calibration.bias)] = dist[:, None].copy()
        return residuals(dist, bias, scale, ranges)

    return gtsam.CustomFactor(noise, keys, error)


def model_range_factor(model: str | Model, pose_key: int, range_m, noise_model=None, local_position_m=None, ref_position_m=None,
                       bias_key: int | None = None, scale_key: int | None = None) -> gtsam.CustomFactor:
    """All of one agent's ranges as one factor on the model's variable (gtsam's order after the model).

    Args:
        model: the pose model (or its name) whose variable ``pose_key`` holds.
        range_m: (N,) [m]; noise_model: an N-dimensional gtsam noise model, a sigma [m] (scalar or (N,)), or None (unit weights).
        local_position_m, ref_position_m: (N, 3) [m].
        bias_key: key of a 1-vector range bias b [m] (d = |.| + b), or None for no bias.
        scale_key: key of a 1-vector range scale error k [-] (d = (1 + k) |.| + b), or None for no scale.

    The 0.2 order ``(model, pose_key, ref_position_m, local_position_m, range_m, sigma_m)`` is still accepted.
    """
    where = "model_range_factor"
    if _legacy_order(range_m, ref_position_m):
        range_m, noise_model, local_position_m, ref_position_m = local_position_m, ref_position_m, noise_model, range_m
    model = get_model(model)
    ref, local, ranges = _arrays(where, range_m, local_position_m, ref_position_m)
    keys = [None if k is None else as_key(k, name, where) for k, name in ((bias_key, "bias_key"), (scale_key, "scale_key"))]
    return _factor(model, as_noise(noise_model, len(ranges), where), as_key(pose_key, "pose_key", where), keys[0], keys[1], ref, local, ranges)


def model_range_factors(model: str | Model, pose_key: int, range_m, noise_models=None, local_position_m=None, ref_position_m=None,
                        bias_key: int | None = None, scale_key: int | None = None) -> list[gtsam.CustomFactor]:
    """One factor per range (what a robust noise model needs, see the module docstring).

    ``noise_models``: one 1-dimensional gtsam noise model (or sigma [m]) per range, or a single one
    for all, or None (unit weights). The 0.2 order (positions before the ranges) is still accepted.
    """
    where = "model_range_factors"
    if _legacy_order(range_m, ref_position_m):
        range_m, noise_models, local_position_m, ref_position_m = local_position_m, ref_position_m, noise_models, range_m
    model = get_model(model)
    ref, local, ranges = _arrays(where, range_m, local_position_m, ref_position_m)
    if not isinstance(noise_models, (list, tuple)):
        noise_models = [noise_models] * len(ranges)
    if len(noise_models) != len(ranges):
        raise InputError(f"{where}: {len(noise_models)} noise models for {len(ranges)} ranges; give one per range, or one for all")
    noises = [as_noise(m, 1, where) for m in noise_models]
    key = as_key(pose_key, "pose_key", where)
    keys = [None if k is None else as_key(k, name, where) for k, name in ((bias_key, "bias_key"), (scale_key, "scale_key"))]
    return [_factor(model, noises[k], key, keys[0], keys[1], ref[k:k + 1], local[k:k + 1], ranges[k:k + 1]) for k in range(len(ranges))]
