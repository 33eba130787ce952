"""The factors' one argument convention and its checks (docs/library.md, "gtsam-native API").

Every factor constructor takes gtsam's order: keys, measured range(s) [m], noise model, then the
lever arms / positions. A noise model may be a gtsam noise model of the factor's dimension, a
range sigma [m] (a number, or one per range for a batch factor), or None for unit weights. A
position may be 3 numbers, a ``gtsam.Point3`` or a ``gtsam.Pose3`` (a range sees only where the
sensor is, so a ``body_T_sensor`` Pose3 counts as its translation; its rotation cannot change a
range). Anything else is refused with an :class:`fglocal.errors.InputError` naming the argument.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fglocal.core.checks import shown
from fglocal.errors import InputError


def as_key(value, name: str, where: str) -> int:
    """A gtsam key (an int such as ``gtsam.symbol('a', 0)``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InputError(f"{where}: {name} must be a gtsam key (an int such as gtsam.symbol('a', 0)), got {shown(value)}")
    return int(value)


def as_point(value, name: str, where: str = "") -> np.ndarray:
    """3 finite numbers [m]; a Pose3 gives its translation."""
    if isinstance(value, gtsam.Pose3):
        value = value.translation()
    try:
        point = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        point = np.zeros(0)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        prefix = f"{where}: " if where else ""
        raise InputError(f"{prefix}{name} must be 3 finite numbers [m] (a gtsam.Point3, or a gtsam.Pose3 whose translation is taken), got {shown(value)}")
    return point


def as_points(value, n: int, name: str, where: str) -> np.ndarray:
    """(n, 3) finite positions [m] (a list of Point3 or Pose3 allowed)."""
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], gtsam.Pose3):
        value = [p.translation() for p in value]
    try:
        points = np.ascontiguousarray(np.atleast_2d(np.asarray(value, dtype=float)))
    except (TypeError, ValueError):
        raise InputError(f"{where}: {name} must be ({n}, 3) positions [m], got {type(value).__name__}") from None
    if points.shape != (n, 3) or not np.all(np.isfinite(points)):
        raise InputError(f"{where}: {name} has shape {points.shape}; give ({n}, 3) finite positions [m], one row per range")
    return points


def positive_number(value, name: str, what: str, type_hint: str = "") -> float:
    """``value`` as a finite float > 0, else one line: "{name} must be {what}, got ..."; booleans and
    strings are refused (``True`` is not a range of 1 m)."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise InputError(f"{name} must be {what}{type_hint}, got {shown(value)}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {what}{type_hint}, got {type(value).__name__}") from None
    if not np.isfinite(number) or number <= 0:
        raise InputError(f"{name} must be {what}, got {shown(value)}")
    return number


def as_range(value, where: str) -> float:
    """One measured distance [m] > 0."""
    return positive_number(value, f"{where}: range_m", "a positive distance [m]", " (measured comes after the keys, gtsam's order)")


def as_ranges(value, where: str) -> np.ndarray:
    """(N,) measured distances [m] > 0."""
    try:
        ranges = np.ascontiguousarray(np.atleast_1d(np.asarray(value, dtype=float)))
    except (TypeError, ValueError):
        raise InputError(f"{where}: range_m must be positive distances [m], got {type(value).__name__}") from None
    if ranges.ndim != 1 or not np.all(np.isfinite(ranges)) or np.any(ranges <= 0):
        raise InputError(f"{where}: range_m must be a 1-D array of positive distances [m] (measured comes after the keys, gtsam's order)")
    return ranges


#: The one-factor-per-range constructor to use instead of each batch factor with a robust loss.
PER_RANGE_FACTOR = {"batch_range_factor": "range_factor", "model_range_factor": "model_range_factors",
                    "batch_pose_pose_range_factor": "pose_pose_range_factor"}


def as_noise(value, n: int, where: str) -> gtsam.noiseModel.Base:
    """A noise model of dimension ``n`` from a gtsam noise model, a sigma [m] (scalar or (n,)), or None (unit).

    A ``noiseModel.Robust`` of dimension > 1 is refused: gtsam applies its loss to the norm of the
    factor's whole whitened error, so one outlier would down-weight every range of the batch."""
    if isinstance(value, gtsam.noiseModel.Base):
        if value.dim() != n:
            raise InputError(f"{where}: noise_model has dimension {value.dim()}; give a {n}-dimensional one, or a sigma [m]")
        if n > 1 and isinstance(value, gtsam.noiseModel.Robust):
            per_range = PER_RANGE_FACTOR.get(where, "one factor per range")
            raise InputError(f"{where}: a Robust noise model on {n} ranges applies its loss to their joint norm (one outlier "
                             f"down-weights them all); use {per_range} with a 1-dimensional Robust noise per range")
        return value
    if value is None:
        return gtsam.noiseModel.Unit.Create(n)
    try:
        sigma = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    except (TypeError, ValueError):
        raise InputError(f"{where}: noise_model must be a gtsam noise model, a range sigma [m] (one, or one per range) or None (unit weights), "
                         f"got {type(value).__name__}") from None
    if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
        raise InputError(f"{where}: the range sigma must be positive standard deviations [m]; omit it for unit weights")
    return gtsam.noiseModel.Isotropic.Sigma(1, float(sigma[0])) if n == 1 else gtsam.noiseModel.Diagonal.Sigmas(sigma)


def is_position(value) -> bool:
    """True when ``value`` looks like a 3-vector position (the 0.2 argument order put one where gtsam puts the range)."""
    if isinstance(value, gtsam.Pose3):
        return True
    try:
        return np.asarray(value, dtype=float).shape == (3,)
    except (TypeError, ValueError):
        return False
