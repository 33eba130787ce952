"""The screen's inner loop compiled by numba (issue 14): each start's Levenberg-Marquardt to the
basin, with the same step, damping and stopping rule as the vectorised numpy screen
(:func:`fglocal.pipeline.search.screen`), one start at a time in compiled code.

The numpy screen spends most of its time on numpy's per-call overhead (some 25 calls per
iteration on arrays of a few hundred numbers, 50-100 iterations); here a start costs what its
arithmetic costs. ``scripts/bench_pipeline.py`` (Table 0) times both on the same problems, and
``tests/test_search.py`` checks that they reach the same minima.

Step (pivoted, see :func:`fglocal.pipeline.search._pivoted_jacobian`): the measurement model's
residual and row (:mod:`fglocal.core.measurement_kernel`) in the chart with lever p_k = R l_k + t,
A = R B_omega and B_t, then
    R' = Exp(A delta_pose) R,  t' = Exp(A delta_pose) t + B_t delta_pose,  b' = b + delta_b,  k' = k + delta_k.
Damping: Nielsen's update from the gain ratio; stop on an accepted step that lowers the cost by less
than ``rel_tol`` of it, or when the damping reaches 1e10.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fglocal.core.compiled import kernel
from fglocal.core.measurement_kernel import range_residual, range_row

_DAMPING_INITIAL, _DAMPING_MIN, _DAMPING_MAX, _DAMPING_STOP = 1e-3, 1e-12, 1e12, 1e10


@njit(cache=True)
def _rodrigues(w: np.ndarray, out: np.ndarray) -> None:
    """out = Exp(w) (3, 3)."""
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if theta2 < 1e-16:
        a, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a, c = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
    x, y, z = w[0], w[1], w[2]
    out[0, 0] = 1.0 - c * (y * y + z * z)
    out[1, 1] = 1.0 - c * (x * x + z * z)
    out[2, 2] = 1.0 - c * (x * x + y * y)
    out[0, 1], out[1, 0] = c * x * y - a * z, c * x * y + a * z
    out[0, 2], out[2, 0] = c * x * z + a * y, c * x * z - a * y
    out[1, 2], out[2, 1] = c * y * z - a * x, c * y * z + a * x


@njit(cache=True)
def _retract(rot, t, a, b_t, step, dof, w, omega, new_rot, new_t) -> None:
    """new_rot = Exp(A step) rot, new_t = Exp(A step) t + B_t step (A = rot B_omega)."""
    for i in range(3):
        s = 0.0
        for j in range(dof):
            s += a[i, j] * step[j]
        omega[i] = s
    _rodrigues(omega, w)
    for i in range(3):
        for j in range(3):
            new_rot[i, j] = w[i, 0] * rot[0, j] + w[i, 1] * rot[1, j] + w[i, 2] * rot[2, j]
        s = w[i, 0] * t[0] + w[i, 1] * t[1] + w[i, 2] * t[2]
        for j in range(dof):
            s += b_t[i, j] * step[j]
        new_t[i] = s


@njit(cache=True)
def _cost(rot, t, bias, scale, ref, local, ranges, weights) -> float:
    total = 0.0
    for i in range(ranges.shape[0]):
        px = rot[0, 0] * local[i, 0] + rot[0, 1] * local[i, 1] + rot[0, 2] * local[i, 2] + t[0] - ref[i, 0]
        py = rot[1, 0] * local[i, 0] + rot[1, 1] * local[i, 1] + rot[1, 2] * local[i, 2] + t[1] - ref[i, 1]
        pz = rot[2, 0] * local[i, 0] + rot[2, 1] * local[i, 1] + rot[2, 2] * local[i, 2] + t[2] - ref[i, 2]
        r = range_residual(np.sqrt(px * px + py * py + pz * pz), bias, scale, ranges[i])
        total += weights[i] * r * r
    return total


@njit(cache=True)
def _normal_equations(rot, t, bias, scale, ref, local, ranges, weights, a, b_t, free_bias, free_scale, d, hessian, gradient) -> None:
    """H = J^T W J and g = J^T W r at (rot, t, bias, scale), J in the pivoted step (lever q = p)."""
    dof = a.shape[1]
    bias_col = dof if free_bias else -1
    scale_col = dof + (1 if free_bias else 0) if free_scale else -1
    hessian[:, :] = 0.0
    gradient[:] = 0.0
    row = np.empty((1, d))
    for i in range(ranges.shape[0]):
        qx = rot[0, 0] * local[i, 0] + rot[0, 1] * local[i, 1] + rot[0, 2] * local[i, 2] + t[0]
        qy = rot[1, 0] * local[i, 0] + rot[1, 1] * local[i, 1] + rot[1, 2] * local[i, 2] + t[1]
        qz = rot[2, 0] * local[i, 0] + rot[2, 1] * local[i, 1] + rot[2, 2] * local[i, 2] + t[2]
        dx, dy, dz = qx - ref[i, 0], qy - ref[i, 1], qz - ref[i, 2]
        dist = np.sqrt(dx * dx + dy * dy + dz * dz)
        range_row(qx, qy, qz, dx, dy, dz, dist, a, b_t, scale, bias_col, scale_col, row, 0)
        r = range_residual(dist, bias, scale, ranges[i])
        w = weights[i]
        for j in range(d):
            wj = w * row[0, j]
            gradient[j] += wj * r
            for m in range(j, d):
                hessian[j, m] += wj * row[0, m]
    for j in range(d):
        for m in range(j):
            hessian[j, m] = hessian[m, j]


@njit(cache=True)
def _damped_step(hessian, gradient, damping, d, step) -> bool:
    """Solve (H + damping diag(H) + 1e-12 I) step = -g by Cholesky; False when not positive definite."""
    m = np.empty((d, d))  # small: d <= 8
    for j in range(d):
        for k in range(d):
            m[j, k] = hessian[j, k]
        m[j, j] += damping * hessian[j, j] + 1e-12
    for j in range(d):  # in place, lower triangle
        s = m[j, j]
        for k in range(j):
            s -= m[j, k] * m[j, k]
        if not s > 0.0:
            return False
        m[j, j] = np.sqrt(s)
        for i in range(j + 1, d):
            s = m[i, j]
            for k in range(j):
                s -= m[i, k] * m[j, k]
            m[i, j] = s / m[j, j]
    y = np.empty(d)
    for i in range(d):
        s = -gradient[i]
        for k in range(i):
            s -= m[i, k] * y[k]
        y[i] = s / m[i, i]
    for i in range(d - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, d):
            s -= m[k, i] * step[k]
        step[i] = s / m[i, i]
    return True


# pays: about 30 ms saved per call (70 starts); cache load 20-50 ms, compile about 11 s of CPU
@kernel(cached_calls=2, compile_calls=300)
@njit(cache=True)
def screen_kernel(rotations, translations, calibration, ref, local, ranges, weights, b_omega, b_t, free_bias, free_scale, iterations, rel_tol):
    """Every start's LM to its basin (see the module docstring); returns (rotations, translations,
    calibration (K, 2) = (bias, scale) of each, costs, iterations). ``ref``/``local`` (S, N, 3),
    ``ranges``/``weights`` (S, N) with S = 1 (shared by every start) or S = K (each start its own
    data); the bias and the scale are held at each start's value unless ``free_bias`` / ``free_scale``."""
    num = rotations.shape[0]
    dof = b_omega.shape[1]
    d = dof + (1 if free_bias else 0) + (1 if free_scale else 0)
    rot_out, t_out, c_out, cost_out = rotations.copy(), translations.copy(), calibration.copy(), np.empty(num)
    iterations_out = np.zeros(num, np.int64)
    hessian, gradient, step = np.empty((d, d)), np.empty(d), np.empty(d)
    a, w, omega = np.empty((3, dof)), np.empty((3, 3)), np.empty(3)
    rot, t, new_rot, new_t = np.empty((3, 3)), np.empty(3), np.empty((3, 3)), np.empty(3)
    for k in range(num):
        s = 0 if ref.shape[0] == 1 else k
        rot[:, :] = rotations[k]
        t[:] = translations[k]
        bias, scale = calibration[k, 0], calibration[k, 1]
        cost = _cost(rot, t, bias, scale, ref[s], local[s], ranges[s], weights[s])
        damping, nu = _DAMPING_INITIAL, 2.0
        moved = True  # the normal equations are rebuilt only where the estimate moved (not after a rejected step)
        for _ in range(iterations):
            iterations_out[k] += 1
            if moved:
                for i in range(3):
                    for j in range(dof):
                        a[i, j] = rot[i, 0] * b_omega[0, j] + rot[i, 1] * b_omega[1, j] + rot[i, 2] * b_omega[2, j]
                _normal_equations(rot, t, bias, scale, ref[s], local[s], ranges[s], weights[s], a, b_t, free_bias, free_scale, d, hessian, gradient)
                moved = False
            new_bias, new_scale = bias, scale
            if _damped_step(hessian, gradient, damping, d, step):
                _retract(rot, t, a, b_t, step, dof, w, omega, new_rot, new_t)
                if free_bias:
                    new_bias = bias + step[dof]
                if free_scale:
                    new_scale = scale + step[d - 1]
                new_cost = _cost(new_rot, new_t, new_bias, new_scale, ref[s], local[s], ranges[s], weights[s])
            else:
                new_cost = np.inf
            if new_cost < cost:
                predicted = 0.0
                for j in range(d):
                    predicted -= 2.0 * gradient[j] * step[j]
                    for m in range(d):
                        predicted -= step[j] * hessian[j, m] * step[m]
                rho = min(max((cost - new_cost) / max(predicted, 1e-300), 0.0), 1.0)
                done = cost - new_cost <= rel_tol * cost
                damping = min(max(damping * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), _DAMPING_MIN), _DAMPING_MAX)
                nu = 2.0
                moved = True
                rot[:, :] = new_rot
                t[:] = new_t
                bias, scale, cost = new_bias, new_scale, new_cost
                if done:
                    break
            else:
                if damping >= _DAMPING_STOP:
                    break
                damping = min(damping * nu, _DAMPING_MAX)
                nu *= 2.0
        rot_out[k], t_out[k], cost_out[k] = rot, t, cost
        c_out[k, 0], c_out[k, 1] = bias, scale
    return rot_out, t_out, c_out, cost_out, iterations_out
