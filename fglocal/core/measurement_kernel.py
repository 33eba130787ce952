"""The measurement model's compiled twin: one range's residual and Jacobian row (numba).

The arithmetic of :mod:`fglocal.core.measurement` (see its docstring for the derivation), one
range at a time, for the compiled loops to call: the search's screen and polish
(:mod:`fglocal.pipeline.screen_kernel`), the region walks (:mod:`fglocal.pipeline.region_kernel`)
and the gtsam factors' callbacks (:mod:`fglocal.factors.range_kernel`). With lever q, world
rotation tangent A and translation columns B_t of the caller's chart:

    r = (1 + k) |p - x| + b - d,
    row_j = (1 + k) [(q x u) . A[:, j] + u . B_t[:, j]]  (+1 in the bias column, + |p - x| in the scale column).

``tests/test_measurement.py`` checks both against the numpy reference.
"""

from __future__ import annotations

from numba import njit

#: As :data:`fglocal.core.measurement.MIN_DISTANCE`: below it the direction is 0.
MIN_DISTANCE = 1e-12


@njit(cache=True, inline="always")
def range_residual(dist, bias, scale, measured):
    """r = (1 + k) |p - x| + b - d."""
    return (1.0 + scale) * dist + bias - measured


@njit(cache=True, inline="always")
def range_row(qx, qy, qz, dx, dy, dz, dist, a, b_t, scale, bias_col, scale_col, out, k):
    """Fill row ``k`` of ``out`` (.., width) with dr/d delta of one range.

    (qx, qy, qz): the lever q; (dx, dy, dz): p - x and ``dist`` its length; ``a`` (3, n_rot): the
    rotation's world tangent and ``b_t`` (3, n_t): the translation columns (columns past their
    widths count as 0); ``bias_col`` / ``scale_col``: the calibration's columns in the row (-1:
    none). Inlined into its callers and written in place by row index: a call per range, or a view
    per range, costs more than the row (measured: the region walks 1.4x slower)."""
    inv = 1.0 / dist if dist >= MIN_DISTANCE else 0.0
    ux, uy, uz = dx * inv, dy * inv, dz * inv
    cx, cy, cz = qy * uz - qz * uy, qz * ux - qx * uz, qx * uy - qy * ux  # q x u
    factor = 1.0 + scale
    n_rot, n_t = a.shape[1], b_t.shape[1]
    for j in range(out.shape[1]):
        s = 0.0
        if j < n_t:
            s += ux * b_t[0, j] + uy * b_t[1, j] + uz * b_t[2, j]
        if j < n_rot:
            s += cx * a[0, j] + cy * a[1, j] + cz * a[2, j]
        out[k, j] = factor * s
    if bias_col >= 0:
        out[k, bias_col] += 1.0
    if scale_col >= 0:
        out[k, scale_col] += dist
