"""The region walks' cost and Jacobian compiled by numba (issue 14): the arithmetic of
:meth:`fglocal.pipeline.regions.MultiChart.evaluate`, walk by walk in compiled code.

The walks evaluate a few dozen poses at a time, so the numpy form spends most of its time on
per-call overhead (some 30 numpy calls per evaluation on arrays of a few hundred numbers). The
mathematics (pivoted chart, see :mod:`fglocal.pipeline.regions`): for walk m on chart c with
step delta,
    phi = A_c delta,  W = Exp(phi),  q_k = W (p_k - pivot_c),
    p'_k = q_k + pivot_c + B_t delta,  r_k = (1 + s) |p'_k - x_k| + b - d_k,  f = sum w_k r_k^2,
    dr_k / d delta = (1 + s) ((q_k x u_k)^T J_l(phi) A_c + u_k^T B_t)  (+1 for a free bias,
    + |p'_k - x_k| for a free scale),
with b, s the chart's calibration plus the step's calibration coordinates.
``tests/test_regions.py`` checks it against the numpy form.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MIN_DISTANCE = 1e-12  # as fglocal.pipeline.regions (np.maximum(dist, 1e-12))


@njit(cache=True)
def _exp_and_left_jacobian(phi, w, jl):
    """w = Exp(phi), jl = J_l(phi) (3, 3) from one Rodrigues evaluation."""
    x, y, z = phi[0], phi[1], phi[2]
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-10:
        a, b, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = np.sqrt(theta2)
        sin, cos = np.sin(theta), np.cos(theta)
        a, b, c = sin / theta, (1.0 - cos) / theta2, (theta - sin) / (theta2 * theta)
    # K = [phi]x, K^2 = phi phi^T - theta^2 I
    k2 = np.empty((3, 3))
    k2[0, 0], k2[1, 1], k2[2, 2] = x * x - theta2, y * y - theta2, z * z - theta2
    k2[0, 1] = k2[1, 0] = x * y
    k2[0, 2] = k2[2, 0] = x * z
    k2[1, 2] = k2[2, 1] = y * z
    for i in range(3):
        for j in range(3):
            w[i, j] = b * k2[i, j]
            jl[i, j] = c * k2[i, j]
        w[i, i] += 1.0
        jl[i, i] += 1.0
    w[0, 1] -= a * z
    w[1, 0] += a * z
    w[0, 2] += a * y
    w[2, 0] -= a * y
    w[1, 2] -= a * x
    w[2, 1] += a * x
    jl[0, 1] -= b * z
    jl[1, 0] += b * z
    jl[0, 2] += b * y
    jl[2, 0] -= b * y
    jl[1, 2] -= b * x
    jl[2, 1] += b * x


@njit(cache=True)
def walk_evaluate(delta, rows, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, want_jacobian):
    """(f (M,), r (M, N), jac (M, N, d)) of every walk (see the module docstring); ``bias_col`` /
    ``scale_col`` are the step's calibration columns (-1: held at the chart's value). Without
    ``want_jacobian`` r and jac are left empty (shape (0, ...))."""
    m_count, d = delta.shape
    n = ref.shape[0]
    dof = a_omega.shape[2]
    f = np.empty(m_count)
    r_out = np.empty((m_count if want_jacobian else 0, n))
    jac = np.empty((m_count if want_jacobian else 0, n, d))
    phi, w, jl, aj = np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, dof))
    shift, q, diff = np.empty(3), np.empty(3), np.empty(3)
    for m in range(m_count):
        c = rows[m]
        for i in range(3):
            s = 0.0
            for j in range(dof):
                s += a_omega[c, i, j] * delta[m, j]
            phi[i] = s
            s = pivots[c, i]
            for j in range(d):
                s += b_t[i, j] * delta[m, j]
            shift[i] = s
        _exp_and_left_jacobian(phi, w, jl)
        if want_jacobian:
            for i in range(3):
                for j in range(dof):
                    aj[i, j] = jl[i, 0] * a_omega[c, 0, j] + jl[i, 1] * a_omega[c, 1, j] + jl[i, 2] * a_omega[c, 2, j]
        bias = bias0[c] + (delta[m, bias_col] if bias_col >= 0 else 0.0)
        scale = scale0[c] + (delta[m, scale_col] if scale_col >= 0 else 0.0)
        total = 0.0
        for k in range(n):
            for i in range(3):
                q[i] = w[i, 0] * centred[c, k, 0] + w[i, 1] * centred[c, k, 1] + w[i, 2] * centred[c, k, 2]
                diff[i] = q[i] + shift[i] - ref[k, i]
            dist = np.sqrt(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
            r = (1.0 + scale) * dist + bias - ranges[k]
            total += weights[k] * r * r
            if want_jacobian:
                r_out[m, k] = r
                inv = 1.0 / max(dist, _MIN_DISTANCE)
                ux, uy, uz = diff[0] * inv, diff[1] * inv, diff[2] * inv
                cx, cy, cz = q[1] * uz - q[2] * uy, q[2] * ux - q[0] * uz, q[0] * uy - q[1] * ux
                for j in range(d):
                    s = ux * b_t[0, j] + uy * b_t[1, j] + uz * b_t[2, j]
                    if j < dof:
                        s += cx * aj[0, j] + cy * aj[1, j] + cz * aj[2, j]
                    jac[m, k, j] = (1.0 + scale) * s
                if bias_col >= 0:
                    jac[m, k, bias_col] += 1.0
                if scale_col >= 0:
                    jac[m, k, scale_col] += dist
        f[m] = total
    return f, r_out, jac
