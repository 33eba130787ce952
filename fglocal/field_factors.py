"""GTSAM range factors for the field models: gravity-aligned 4-DOF poses and a range bias.

Like :mod:`fglocal.factors`, every constructor takes the caller's keys and returns a
``gtsam.CustomFactor`` to add to the caller's graph.

* 4-DOF pose: a ``gtsam`` Vector variable [psi rad, T m] (world_R_local = Rz(psi)); error
  ``|Rz(psi) l + T - x| + b - d`` with Jacobian [u^T dRz/dpsi l, u^T] (see
  :func:`fglocal.gravity.yaw_errors_and_jacobian`).
* Range bias: an optional second key holding a 1-vector b [m], the constant offset of every
  range of one agent (d = |.| + b + noise); de/db = 1. For a Pose3 this is the cost of gtsam's
  ``RangeFactorWithTransformBias3D``-style model, vectorised.

Robust m-estimators: gtsam's ``noiseModel.Robust`` applies its loss to the *norm of the whole
whitened error* of a factor (verified: a 3-dimensional Huber factor's error equals
rho(|e|), not sum rho(e_i)). A robust model around an N-dimensional batch factor would therefore
down-weight all ranges together; robust graphs must use one factor per range, which
:func:`range_factors` builds.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fglocal.errors import InputError
from fglocal.factors import range_errors_and_jacobian
from fglocal.gravity import yaw_errors_and_jacobian

MODELS = ("6dof", "4dof")


def _evaluate(model: str, values: gtsam.Values, keys, ref, local, ranges, want_jacobian: bool):
    bias = float(values.atVector(keys[1])[0]) if len(keys) > 1 else 0.0
    if model == "4dof":
        return yaw_errors_and_jacobian(values.atVector(keys[0]), ref, local, ranges, bias, want_jacobian)
    error, jac = range_errors_and_jacobian(values.atPose3(keys[0]), ref, local, ranges, want_jacobian)
    return error + bias, jac


def _factor(model: str, noise, keys, ref, local, ranges) -> gtsam.CustomFactor:
    if model not in MODELS:
        raise InputError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    ones = np.ones((len(ranges), 1))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        err, jac = _evaluate(model, values, keys, ref, local, ranges, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = jac
            if len(keys) > 1:
                jacobians[1] = ones
        return err

    return gtsam.CustomFactor(noise, list(keys), error)


def _arrays(ref_position_m, local_position_m, range_m):
    ref = np.ascontiguousarray(np.atleast_2d(ref_position_m), dtype=float)
    local = np.ascontiguousarray(np.atleast_2d(local_position_m), dtype=float)
    ranges = np.ascontiguousarray(np.atleast_1d(range_m), dtype=float)
    n = len(ranges)
    if ref.shape != (n, 3) or local.shape != (n, 3):
        raise InputError(f"ref_position_m {ref.shape} and local_position_m {local.shape} must both be ({n}, 3)")
    return ref, local, ranges


def batch_field_range_factor(model: str, pose_key: int, ref_position_m, local_position_m, range_m, sigma_m=None, bias_key: int | None = None) -> gtsam.CustomFactor:
    """All of one agent's ranges as one factor.

    Args:
        model: "6dof" (``pose_key`` holds a ``gtsam.Pose3`` world_T_local) or "4dof" (``pose_key``
            holds a 4-vector [psi rad, T m]).
        ref_position_m, local_position_m: (N, 3) [m]; range_m: (N,) [m].
        sigma_m: scalar or (N,) range standard deviation [m]; None for unit weights.
        bias_key: key of a 1-vector range bias b [m] (d = |.| + b), or None for no bias.
    """
    ref, local, ranges = _arrays(ref_position_m, local_position_m, range_m)
    n = len(ranges)
    noise = gtsam.noiseModel.Unit.Create(n) if sigma_m is None else gtsam.noiseModel.Diagonal.Sigmas(np.broadcast_to(np.asarray(sigma_m, dtype=float), (n,)).copy())
    keys = [pose_key] if bias_key is None else [pose_key, bias_key]
    return _factor(model, noise, keys, ref, local, ranges)


def range_factors(model: str, pose_key: int, ref_position_m, local_position_m, range_m, noise_models, bias_key: int | None = None) -> list[gtsam.CustomFactor]:
    """One factor per range (what a robust noise model needs, see the module docstring).

    ``noise_models``: one 1-dimensional gtsam noise model per range, or a single one for all.
    """
    ref, local, ranges = _arrays(ref_position_m, local_position_m, range_m)
    if not isinstance(noise_models, (list, tuple)):
        noise_models = [noise_models] * len(ranges)
    keys = [pose_key] if bias_key is None else [pose_key, bias_key]
    return [_factor(model, noise_models[k], keys, ref[k:k + 1], local[k:k + 1], ranges[k:k + 1]) for k in range(len(ranges))]


def yaw_range_factor(pose_key: int, ref_position, local_position, range_m: float, noise_model, bias_key: int | None = None) -> gtsam.CustomFactor:
    """One range for a gravity-aligned agent whose key holds [psi rad, T m] (4-vector)."""
    return range_factors("4dof", pose_key, ref_position, local_position, range_m, noise_model, bias_key)[0]
