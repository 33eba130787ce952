"""The region walks' cost and Jacobian compiled by numba (issue 14): the arithmetic of
:meth:`fglocal.pipeline.regions.MultiChart.evaluate`, walk by walk in compiled code.

The walks evaluate a few dozen poses at a time, so the numpy form spends most of its time on
per-call overhead (some 30 numpy calls per evaluation on arrays of a few hundred numbers). The
mathematics (pivoted chart, see :mod:`fglocal.pipeline.regions`): for walk m on chart c with
step delta,
    phi = A_c delta,  W = Exp(phi),  q_k = W (p_k - pivot_c),
    p'_k = q_k + pivot_c + B_t delta,  f = sum w_k r_k^2,
and r_k and its row from the measurement model (:mod:`fglocal.core.measurement_kernel`) with lever
q_k, rotation tangent J_l(phi) A_c and translation columns B_t, the calibration the chart's plus
the step's calibration coordinates.
``tests/test_regions.py`` checks it against the numpy form.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fglocal.core.compiled import kernel
from fglocal.core.measurement_kernel import range_residual, range_row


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
def _evaluate_one(c, delta, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, want_jacobian, r_out, jac):
    """f of one step ``delta`` (d,) on chart c; with ``want_jacobian`` r_out (N,) and jac (N, d) filled."""
    d = delta.shape[0]
    n = ref.shape[0]
    dof = a_omega.shape[2]
    phi, w, jl, aj = np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, dof))
    shift, q, diff = np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        s = 0.0
        for j in range(dof):
            s += a_omega[c, i, j] * delta[j]
        phi[i] = s
        s = pivots[c, i]
        for j in range(d):
            s += b_t[i, j] * delta[j]
        shift[i] = s
    _exp_and_left_jacobian(phi, w, jl)
    if want_jacobian:
        for i in range(3):
            for j in range(dof):
                aj[i, j] = jl[i, 0] * a_omega[c, 0, j] + jl[i, 1] * a_omega[c, 1, j] + jl[i, 2] * a_omega[c, 2, j]
    bias = bias0[c] + (delta[bias_col] if bias_col >= 0 else 0.0)
    scale = scale0[c] + (delta[scale_col] if scale_col >= 0 else 0.0)
    total = 0.0
    for k in range(n):
        for i in range(3):
            q[i] = w[i, 0] * centred[c, k, 0] + w[i, 1] * centred[c, k, 1] + w[i, 2] * centred[c, k, 2]
            diff[i] = q[i] + shift[i] - ref[k, i]
        dist = np.sqrt(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
        r = range_residual(dist, bias, scale, ranges[k])
        total += weights[k] * r * r
        if want_jacobian:
            r_out[k] = r
            range_row(q[0], q[1], q[2], diff[0], diff[1], diff[2], dist, aj, b_t, scale, bias_col, scale_col, jac, k)
    return total


# pays: about 0.2 ms saved per call; cache load 15-25 ms, compile about 2 s of CPU
@kernel(cached_calls=100, compile_calls=10000)
@njit(cache=True)
def walk_evaluate(delta, rows, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, want_jacobian):
    """(f (M,), r (M, N), jac (M, N, d)) of every walk (see the module docstring); ``bias_col`` /
    ``scale_col`` are the step's calibration columns (-1: held at the chart's value). Without
    ``want_jacobian`` r and jac are left empty (shape (0, ...))."""
    m_count, d = delta.shape
    n = ref.shape[0]
    f = np.empty(m_count)
    r_out = np.empty((m_count if want_jacobian else 0, n))
    jac = np.empty((m_count if want_jacobian else 0, n, d))
    r_tmp, jac_tmp = np.empty(n), np.empty((n, d))
    for m in range(m_count):
        f[m] = _evaluate_one(rows[m], delta[m], centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col,
                             want_jacobian, r_out[m] if want_jacobian else r_tmp, jac[m] if want_jacobian else jac_tmp)
    return f, r_out, jac


@njit(cache=True)
def _solve_small(a, b, out):
    """out = a^-1 b for a small (d, d) system by Gaussian elimination with partial pivoting; the
    pseudo-inverse when a pivot is exactly zero (data exactly in a plane leave a flat direction),
    as numpy's solve-or-pinv of the reference."""
    d = b.shape[0]
    m = a.copy()
    x = b.copy()
    for col in range(d):
        piv = col
        for i in range(col + 1, d):
            if abs(m[i, col]) > abs(m[piv, col]):
                piv = i
        if m[piv, col] == 0.0:
            out[:] = np.linalg.pinv(a) @ b
            return
        if piv != col:
            for j in range(d):
                m[col, j], m[piv, j] = m[piv, j], m[col, j]
            x[col], x[piv] = x[piv], x[col]
        for i in range(col + 1, d):
            factor = m[i, col] / m[col, col]
            for j in range(col, d):
                m[i, j] -= factor * m[col, j]
            x[i] -= factor * x[col]
    for i in range(d - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, d):
            s -= m[i, j] * out[j]
        out[i] = s / m[i, i]


@njit(cache=True)
def _rotation_translation_norms(a_omega, b_t, c, vec):
    """(|A_c vec|, |B_t vec|): the world rotation angle and the translation of a step on chart c."""
    rot2, tr2 = 0.0, 0.0
    for i in range(3):
        u, v = 0.0, 0.0
        for j in range(vec.shape[0]):
            u += a_omega[c, i, j] * vec[j]
            v += b_t[i, j] * vec[j]
        rot2 += u * u
        tr2 += v * v
    return np.sqrt(rot2), np.sqrt(tr2)


# pays: about 3.5 ms saved per call; cache load about 70 ms, compile about 11 s of CPU
@kernel(cached_calls=20, compile_calls=3000)
@njit(cache=True)
def profile_walks(rows, tangent0, wvec, max_levels, f0, thr, hessians, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0,
                  bias_col, scale_col, corrector, corrector_steps, restart_on_better, f_global, max_step_rad, max_step_m, max_whitened,
                  max_translation_m, step_halvings=0, overshoot=3.0):
    """Every profile walk of :func:`fglocal.pipeline.regions._explore` (predictor, constrained
    Gauss-Newton corrector on the hyperplane w^T delta = s, threshold crossing interpolated, secant
    tangent, step from f ~ alpha s^2, caps), one walk at a time. A step that overshoots the budget
    left by more than ``overshoot`` times is halved and retried from the same point, at most
    ``step_halvings`` times per walk (retries do not count as levels).

    Returns (samples (M, L + 2, d), sample statistics (M, L + 2), samples per walk (M,), capped,
    best walk (-1: none met a cost below ``f_global``), its step (d,), its cost)."""
    m_count, d = tangent0.shape
    n = ref.shape[0]
    width = int(max_levels.max()) + 2 if m_count else 2
    samples, stats, counts = np.zeros((m_count, width, d)), np.zeros((m_count, width)), np.zeros(m_count, np.int64)
    capped = False
    best_walk, best_delta, best_f = -1, np.zeros(d), np.inf
    delta, prev_delta, tg, pred, cur, cand, mid = np.empty(d), np.empty(d), np.empty(d), np.empty(d), np.empty(d), np.empty(d), np.empty(d)
    r, jac, r_c, jac_c = np.empty(n), np.empty((n, d)), np.empty(n), np.empty((n, d))
    a, g, x, y = np.empty((d, d)), np.empty(d), np.empty(d), np.empty(d)
    tol = 1e-9 * max(f_global, 1.0)
    for m in range(m_count):
        c = rows[m]
        root = np.sqrt(thr[m])
        delta[:] = 0.0
        prev_delta[:] = 0.0
        tg[:] = tangent0[m]
        s, prev_s, fval, step = 0.0, 0.0, 0.0, 0.85 * root
        active = True
        level, halvings = 0, step_halvings
        while level < max_levels[m]:
            rot_norm, tr_norm = _rotation_translation_norms(a_omega, b_t, c, tg)
            limit = min(max_step_rad / max(rot_norm, 1e-300), max_step_m / max(tr_norm, 1e-300))
            step = min(step, limit)
            s_new = s + step
            for j in range(d):
                pred[j] = delta[j] + step * tg[j]
            cur[:] = pred
            if corrector:
                fc = _evaluate_one(c, pred, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, True, r, jac)
                for _ in range(corrector_steps):
                    for i in range(d):
                        gi = 0.0
                        for k in range(n):
                            gi += jac[k, i] * weights[k] * r[k]
                        g[i] = gi
                        for j in range(i, d):
                            aij = 0.0
                            for k in range(n):
                                aij += jac[k, i] * weights[k] * jac[k, j]
                            a[i, j] = aij + 1e-6 * hessians[c, i, j]
                            a[j, i] = aij + 1e-6 * hessians[c, j, i]
                    _solve_small(a, g, x)
                    _solve_small(a, wvec[m].copy(), y)
                    num, den = 0.0, 0.0
                    for j in range(d):
                        num += wvec[m, j] * x[j]
                        den += wvec[m, j] * y[j]
                    lam = num / den
                    for j in range(d):
                        cand[j] = cur[j] - x[j] + lam * y[j]
                    f_c = _evaluate_one(c, cand, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, True,
                                        r_c, jac_c)
                    if f_c < fc:
                        cur[:] = cand
                        fc = f_c
                        r[:] = r_c
                        jac[:, :] = jac_c
            else:
                fc = _evaluate_one(c, pred, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, False, r, jac)
            stat = fc - f0[m]
            if restart_on_better and fc < f_global - tol and fc < best_f:
                best_walk, best_f = m, fc
                best_delta[:] = cur
            if stat > thr[m] and halvings > 0 and stat - fval > overshoot * (thr[m] - fval):  # overshot: halve the step, retry
                step *= 0.5
                halvings -= 1
                continue
            if stat > thr[m]:  # crossed: interpolate between the last inside point and this one
                frac = min(max((thr[m] - fval) / max(stat - fval, 1e-300), 0.0), 1.0)
                for _ in range(2):  # the interpolated point, then halfway back when it is outside
                    for j in range(d):
                        mid[j] = delta[j] + frac * (cur[j] - delta[j])
                    f_mid = _evaluate_one(c, mid, centred, a_omega, pivots, b_t, ref, ranges, weights, bias0, scale0, bias_col, scale_col, False,
                                          r_c, jac_c) - f0[m]
                    if f_mid <= thr[m]:
                        samples[m, counts[m]] = mid
                        stats[m, counts[m]] = f_mid
                        counts[m] += 1
                        break
                    frac *= 0.5
                active = False
                break
            samples[m, counts[m]] = cur
            stats[m, counts[m]] = stat
            counts[m] += 1
            level += 1
            prev_delta[:] = delta
            prev_s = s
            delta[:] = cur
            s, fval = s_new, stat
            # secant tangent (keeps w^T tangent = 1) and the next step from f ~ alpha s^2
            moved = max(s - prev_s, 1e-300)
            norm = 0.0
            for j in range(d):
                norm += wvec[m, j] * (delta[j] - prev_delta[j]) / moved
            if abs(norm) > 1e-9:
                for j in range(d):
                    tg[j] = (delta[j] - prev_delta[j]) / moved / norm
            alpha = max(fval, 1e-3 * thr[m]) / max(s, 1e-300) ** 2
            target = np.sqrt(thr[m] / alpha) * 1.02
            step = min(max(target - s, 0.15 * s), 1.5 * s)
            # caps: whitened length, rotation angle, translation after the pivot rotation
            rot_norm, tr_norm = _rotation_translation_norms(a_omega, b_t, c, delta)
            if s > max_whitened * root or rot_norm > np.pi or tr_norm > max_translation_m:
                capped = True
                active = False
                break
        if active:  # still inside when its levels ran out
            capped = True
    return samples, stats, counts, capped, best_walk, best_delta, best_f


@njit(cache=True)
def _inverse3(m, out) -> None:
    """out = m^-1 for a 3 x 3 matrix (adjugate over the determinant)."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    inv_det = 1.0 / (m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02)
    out[0, 0], out[1, 0], out[2, 0] = c00 * inv_det, c01 * inv_det, c02 * inv_det
    out[0, 1] = (m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]) * inv_det
    out[1, 1] = (m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]) * inv_det
    out[2, 1] = (m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]) * inv_det
    out[0, 2] = (m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]) * inv_det
    out[1, 2] = (m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]) * inv_det
    out[2, 2] = (m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]) * inv_det


@njit(cache=True)
def _volume_det(shape, q):
    """Product of the q largest eigenvalues of a symmetric 3 x 3 shape (its determinant for q = 3)."""
    if q == 3:
        return (shape[0, 0] * (shape[1, 1] * shape[2, 2] - shape[1, 2] * shape[2, 1]) - shape[0, 1] * (shape[1, 0] * shape[2, 2] - shape[1, 2] * shape[2, 0])
                + shape[0, 2] * (shape[1, 0] * shape[2, 1] - shape[1, 1] * shape[2, 0]))
    ev = np.linalg.eigvalsh(shape)
    out = 1.0
    for i in range(3 - q, 3):
        out *= ev[i]
    return out


# pays: about 0.5 ms saved per call; cache load 25-30 ms, compile about 4 s of CPU
@kernel(cached_calls=60, compile_calls=8000)
@njit(cache=True)
def fit_waypoint_ellipsoids(deltas, reported_centred, a_omega, pivot, b_t, centres, shape0, thr, floor, q, floor_moment=False):
    """The region's waypoint ellipsoids from one chart's samples (the compiled form of
    :func:`fglocal.pipeline.regions._fit_ellipsoids` on :meth:`Chart.reported_points`): sample s
    puts waypoint k at Exp(A delta_s) c_k + pivot + B_t delta_s; per waypoint the linearised shape
    shape0[k] scaled to enclose every sample (at least ``thr`` with ``floor``) and the samples'
    second moment scaled likewise (and, with ``floor_moment``, until it holds shape0 x thr too); the smaller
    volume (q of its dimensions) wins, the moment only from 12 samples on. Returns (shapes (K, 3, 3),
    k0 (K,), moment used (K,))."""
    num, dims = deltas.shape
    num_k = reported_centred.shape[0]
    rotations, shifts = np.empty((num, 3, 3)), np.empty((num, 3))
    phi, w, jl = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    for s in range(num):
        for i in range(3):
            u, v = 0.0, pivot[i]
            for j in range(dims):
                u += a_omega[i, j] * deltas[s, j]
                v += b_t[i, j] * deltas[s, j]
            phi[i], shifts[s, i] = u, v
        _exp_and_left_jacobian(phi, w, jl)
        rotations[s] = w
    shapes, k0_out, used = np.empty((num_k, 3, 3)), np.empty(num_k), np.zeros(num_k, np.bool_)
    dev = np.empty((num, 3))
    s0, inv, moment, shape_a = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    for k in range(num_k):
        c0, c1, c2 = reported_centred[k, 0], reported_centred[k, 1], reported_centred[k, 2]
        for s in range(num):
            for i in range(3):
                dev[s, i] = rotations[s, i, 0] * c0 + rotations[s, i, 1] * c1 + rotations[s, i, 2] * c2 + shifts[s, i] - centres[k, i]
        reg = 1e-12 * (shape0[k, 0, 0] + shape0[k, 1, 1] + shape0[k, 2, 2]) + 1e-18
        for i in range(3):
            for j in range(3):
                s0[i, j] = shape0[k, i, j]
            s0[i, i] += reg
        _inverse3(s0, inv)
        m0 = _max_quadratic(dev, inv)
        k0 = max(m0, thr) if floor else max(m0, 1e-12 * thr)
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for s in range(num):
                    acc += dev[s, i] * dev[s, j]
                moment[i, j] = acc / max(num, 1) + 1e-6 * s0[i, j]
                shape_a[i, j] = s0[i, j] * k0
        _inverse3(moment, inv)
        m1 = max(_max_quadratic(dev, inv), 1e-300)
        if floor_moment:  # the moment's ellipsoid, too, holds the linearised one at the threshold (s0 thr)
            for i in range(3):
                for j in range(3):
                    inv[i, j] = s0[i, j] * thr  # (inv reused as the floor shape)
            m1 *= max(floor_factor(moment * m1, inv, q), 1.0)
        det_a, det_b = _volume_det(shape_a, q), _volume_det(moment, q) * m1**q
        use_b = det_b < det_a and np.isfinite(det_b) and num >= 12
        for i in range(3):
            for j in range(3):
                shapes[k, i, j] = moment[i, j] * m1 if use_b else shape_a[i, j]
        k0_out[k], used[k] = k0, use_b
    return shapes, k0_out, used


#: The floor factor's relative floor on the eigenvalues of the shape it enlarges.
FLOOR_EIG_REL = 1e-12


@njit(cache=True)
def floor_factor(shape, floor_shape, q):
    """The least c >= 0 with c ``shape`` holding ``floor_shape`` (same centre) on the first q axes:
    the largest eigenvalue of S^-1 F there, as that of S^-1/2 F S^-1/2 (S's eigenvalues kept above
    FLOOR_EIG_REL of its largest: a degenerate S, e.g. noise-free samples, gets a huge factor and
    so loses to the linearised candidate)."""
    values, vectors = np.linalg.eigh(np.ascontiguousarray(shape[:q, :q]))
    values = np.maximum(values, FLOOR_EIG_REL * max(values[-1], 1e-300))
    root = (vectors / np.sqrt(values)) @ vectors.T  # S^-1/2
    both = root @ np.ascontiguousarray(floor_shape[:q, :q]) @ root
    return float(np.linalg.eigvalsh(0.5 * (both + both.T))[-1])


@njit(cache=True)
def _max_quadratic(dev, inv):
    """max over rows d of dev of d^T inv d."""
    best = -np.inf
    for s in range(dev.shape[0]):
        x, y, z = dev[s, 0], dev[s, 1], dev[s, 2]
        v = x * (inv[0, 0] * x + inv[0, 1] * y + inv[0, 2] * z) + y * (inv[1, 0] * x + inv[1, 1] * y + inv[1, 2] * z) + z * (inv[2, 0] * x + inv[2, 1] * y + inv[2, 2] * z)
        best = max(best, v)
    return best


# pays: about 0.5 ms saved per call; cache load about 10 ms, compile about 2 s of CPU
@kernel(cached_calls=20, compile_calls=4000)
@njit(cache=True)
def chart_pose_samples(deltas, a_omega, b_t, rot, t, pivot):
    """The poses of one chart's samples (the compiled form of :meth:`Chart.poses` and the rotation
    vectors of ``Region.samples_rotvec``): R' = Exp(A delta) R, t' = c + Exp(A delta)(t - c) + B_t delta,
    and Log(R') through the unit quaternion (largest component from the diagonal, as
    ``scipy.spatial.transform.Rotation.from_matrix``), angle in [0, pi]. Returns (rotvec (S, 3), t' (S, 3))."""
    num, dims = deltas.shape
    rotvec, t_out = np.empty((num, 3)), np.empty((num, 3))
    phi, w, jl, r, quat = np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(4)
    for s in range(num):
        for i in range(3):
            u = 0.0
            for j in range(dims):
                u += a_omega[i, j] * deltas[s, j]
            phi[i] = u
        _exp_and_left_jacobian(phi, w, jl)
        for i in range(3):
            v = pivot[i]
            for j in range(3):
                r[i, j] = w[i, 0] * rot[0, j] + w[i, 1] * rot[1, j] + w[i, 2] * rot[2, j]
                v += w[i, j] * (t[j] - pivot[j])
            for j in range(dims):
                v += b_t[i, j] * deltas[s, j]
            t_out[s, i] = v
        _log_rotation(r, quat, rotvec[s])
    return rotvec, t_out


@njit(cache=True)
def _log_rotation(r, quat, out) -> None:
    """out = Log(r) [rad] via the unit quaternion (x, y, z, w) in ``quat`` (work array)."""
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    pick, best = 3, trace
    for i in range(3):
        if r[i, i] > best:
            pick, best = i, r[i, i]
    if pick == 3:
        quat[0], quat[1], quat[2], quat[3] = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], 1.0 + trace
    else:
        i, j, k = pick, (pick + 1) % 3, (pick + 2) % 3
        quat[i] = 1.0 - trace + 2.0 * r[i, i]
        quat[j] = r[j, i] + r[i, j]
        quat[k] = r[k, i] + r[i, k]
        quat[3] = r[k, j] - r[j, k]
    norm = np.sqrt(quat[0] ** 2 + quat[1] ** 2 + quat[2] ** 2 + quat[3] ** 2)
    if quat[3] < 0.0:
        norm = -norm
    for i in range(4):
        quat[i] /= norm
    v = np.sqrt(quat[0] ** 2 + quat[1] ** 2 + quat[2] ** 2)
    angle = 2.0 * np.arctan2(v, quat[3])
    factor = 2.0 / quat[3] * (1.0 + angle * angle / 24.0) if v < 1e-8 else angle / v
    for i in range(3):
        out[i] = quat[i] * factor
