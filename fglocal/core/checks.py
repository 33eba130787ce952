"""Argument checks of the library's entry points: wrong types and shapes become one-line
:class:`fglocal.errors.InputError`s naming the argument and what to pass (never a raw numpy,
gtsam or attribute error from deep inside)."""

from __future__ import annotations

import numpy as np

from fglocal.errors import InputError


def shown(value) -> str:
    """A short one-line description of a bad value (for error messages)."""
    if isinstance(value, (str, bytes, bool, int, float, type(None), np.generic)):
        text = repr(value)
        return text if len(text) <= 40 else text[:37] + "..."
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    if isinstance(value, (list, tuple)) and len(repr(value)) <= 40:
        return repr(value)
    return type(value).__name__


def as_flag(value, name: str) -> bool:
    """A boolean option (True/False, or numpy's bool); strings such as 'yes' or 'False' are refused."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise InputError(f"{name} must be True or False, got {shown(value)}")


def as_real(value, name: str, what: str = "a number") -> float:
    """A finite real number; booleans and strings are refused."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be {what}, got {shown(value)}")
    number = float(value)
    if not np.isfinite(number):
        raise InputError(f"{name} must be {what} (finite), got {value!r}")
    return number


def as_positive(value, name: str, what: str) -> float:
    """A finite real number above zero (:func:`as_real`, then the sign)."""
    number = as_real(value, name, what)
    if not number > 0:
        raise InputError(f"{name} must be {what}, got {number!r}")
    return number


def as_count(value, name: str, what: str, low: int = 1) -> int:
    """A whole number >= ``low``; booleans, floats and strings are refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"{name} must be {what}, got {shown(value)}")
    return int(value)


def as_array(value, name: str, shape: tuple, what: str = "numbers") -> np.ndarray:
    """``value`` as a finite float array of ``shape`` (None: any length on that axis; a leading
    ``...``: any number of leading axes, a stack)."""
    from fglocal.core.problem import as_real_array

    stack = bool(shape) and shape[0] is Ellipsis
    tail = shape[1:] if stack else shape
    expected = "(" + ("..., " if stack else "") + ", ".join("N" if s is None else str(s) for s in tail) + ("," if len(shape) == 1 else "") + ")"
    try:
        array = as_real_array(value, name, "")
    except InputError:
        raise
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of shape {expected} of {what}, got {shown(value)}") from None
    fits = array.ndim >= len(tail) if stack else array.ndim == len(tail)
    if not fits or any(s is not None and s != a for s, a in zip(tail, array.shape[array.ndim - len(tail):])):
        raise InputError(f"{name} must be an array of shape {expected} of {what}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"{name} holds a NaN or infinite value; pass finite {what}")
    return array


def require(value, kind: type | tuple[type, ...], name: str, what: str):
    """``value`` itself when it is a ``kind``, else one line naming ``name`` and ``what`` to pass."""
    if not isinstance(value, kind):
        raise InputError(f"{name} must be {what}, got {shown(value)}")
    return value


def require_problem(problem, where: str):
    """``problem`` when it is a :class:`fglocal.RangeProblem`, else one line naming ``where``."""
    from fglocal.core.problem import RangeProblem

    if not isinstance(problem, RangeProblem):
        raise InputError(f"{where}: problem must be a fglocal.RangeProblem (one agent's measurements), got {shown(problem)}; "
                         "build one with fglocal.RangeProblem(ref_position_m, local_position_m, range_m) or read a CSV")
    return problem


def require_initial(initial, where: str):
    """A start: a ``gtsam.Pose3`` or anything with ``world_R_local`` and ``world_t_local``."""
    import gtsam

    if not isinstance(initial, gtsam.Pose3) and not (hasattr(initial, "world_R_local") and hasattr(initial, "world_t_local")):
        raise InputError(f"{where}: initial must be a gtsam.Pose3 or an estimate with world_R_local and world_t_local "
                         f"(an InitialEstimate), got {shown(initial)}")
    return initial


def measured_array(value, name: str, shape_tail: tuple[int, ...], n: int | None, source: str) -> np.ndarray:
    """``value`` as a read-only float array of shape (n, *shape_tail) (n None: any length), finite;
    one-line errors naming ``source``'s ``name`` and the bad range."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{source}: {name} must be numeric; pass an array of floats") from None
    if array.ndim != 1 + len(shape_tail) or array.shape[1:] != shape_tail or (n is not None and len(array) != n):
        want = f"({'M' if n is None else n}{', 3' if shape_tail else ''})"
        raise InputError(f"{source}: {name} has shape {array.shape}, expected {want}: one entry per range")
    bad = ~np.isfinite(array)
    if bad.any():
        raise InputError(f"{source}: {name} has a NaN or infinite value at range {int(np.argwhere(bad)[0][0])}; repair or drop that range")
    array.setflags(write=False)
    return array


def per_axis_sigmas(value, name: str, n: int, source: str) -> np.ndarray:
    """None / scalar / (3,) / (M,) / (M, 3) -> (M, 3) per-axis sigmas [m], each row all zero or all positive."""
    if value is None:
        sigma = np.zeros((n, 3))
    else:
        raw = np.asarray(value, dtype=float)
        if raw.ndim == 1 and len(raw) == n and n != 3:
            raw = raw[:, None]
        try:
            sigma = np.array(np.broadcast_to(raw, (n, 3)), dtype=float)
        except ValueError:
            raise InputError(f"{source}: {name} has shape {raw.shape}; give a scalar, 3 per-axis values, or one row per range [m]") from None
    sigma = measured_array(sigma, name, (3,), n, source)
    partial = (sigma < 0).any(axis=1) | ((sigma == 0).any(axis=1) & (sigma > 0).any(axis=1))
    if partial.any():
        k = int(np.argmax(partial))
        raise InputError(f"{source}: {name}[{k}] = {sigma[k].tolist()}: give three positive per-axis sigmas [m], or zeros for an exact position")
    return sigma
