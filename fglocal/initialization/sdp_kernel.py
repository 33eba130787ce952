"""The interior-point SDP solver's default iteration compiled by numba: :func:`plain_loop` is
:func:`fglocal.initialization.sdp_ipm._loop_plain`, the method of :mod:`fglocal.initialization.sdp_ipm`
(homogeneous self-dual embedding, HKM direction in factored form, Mehrotra predictor-corrector,
exact step lengths), step by step in the same order, in one compiled call.

The numpy loop spends about two thirds of an iteration on numpy's and scipy's per-call overhead
(LAPACK and BLAS on 17x17 and 29x289 arrays are the rest); compiled, an iteration takes about a
quarter of its time (``scripts/bench_sdp.py``). Here:

* compiled code cannot catch the LAPACK wrappers' errors, so the Cholesky factorisations (X, Z, the
  predictor's step tests, the Schur complement with its one shifted retry), the triangular inverse
  and the Cholesky solves are small loops that report failure as a flag;
* products with the A_i, and F_i = Lz^-1 A_i Lx, are sums over the A_i's nonzeros (169 of
  29 x 289 entries in fglocal's relaxation);
* the Gram matrix of the F_i is its lower triangle in a reassociated (vectorised) loop, a third of
  the time of numba's np.dot, which calls dgemm for the whole matrix (numpy's ``@`` calls dsyrk);
* the step length's smallest eigenvalues (numpy: eigvalsh, LAPACK dsyevd, all 17) come from a
  Householder tridiagonalisation and bisection on Sturm counts to LAPACK dstebz's tolerance, only
  where they bind (below -step_fraction; Z's below X's): about a third of numba's eigvalsh;
* the other 17x17 products go to BLAS (np.dot); divisions follow IEEE (``error_model="numpy"``),
  as the numpy loop's do under ``np.errstate(all="ignore")``.

Both loops take the same iterations to the same statuses; the objective agrees to about 1e-10, X
to the round-off that the degenerate optimal face amplifies (the numpy loop's own X moves as much
when P moves by 1e-16): ``tests/test_sdp_ipm.py``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fglocal.core.compiled import kernel

#: status codes (as sdp_ipm's strings: sdp_ipm._KERNEL_STATUS)
OPTIMAL, MAX_ITERATIONS, INFEASIBLE, UNBOUNDED, NUMERICAL_ERROR, STALLED = range(6)
#: detail codes (sdp_ipm._KERNEL_DETAIL); EIGEN: a non-finite step matrix, where numpy's eigvalsh raises
NO_DETAIL, CHOLESKY_X, CHOLESKY_Z, SCHUR, TAU, NON_FINITE, NO_PROGRESS, STEP_VANISHED, EIGEN = range(9)


@njit(cache=True)
def _min(a, b):
    """Python's min(a, b): a unless b < a (so NaN handling matches the numpy loop)."""
    return b if b < a else a


@njit(cache=True)
def _max(a, b):
    """Python's max(a, b): a unless b > a."""
    return b if b > a else a


@njit(cache=True)
def _cholesky(a, out) -> bool:
    """out = the lower Cholesky factor of a (its lower triangle read; zeros above; out may be a);
    False, as LAPACK dpotrf's info > 0, when a pivot is not positive or NaN (reference LAPACK's
    test; OpenBLAS's dpotrf lets a NaN pivot through)."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= out[j, k] * out[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        out[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= out[i, k] * out[j, k]
            out[i, j] = s / d
        for i in range(j):
            out[i, j] = 0.0
    return True


@njit(cache=True)
def _positive_definite(a, d, step, work) -> bool:
    """Whether a + step d is positive definite (a Cholesky test, as sdp_ipm's bisection)."""
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 1):
            work[i, j] = a[i, j] + step * d[i, j]
    return _cholesky(work, work)


@njit(cache=True)
def _lower_inverse(l, out) -> None:
    """out = l^-1 for lower-triangular l with a positive diagonal (a successful Cholesky factor,
    so the inverse exists: dtrtri's failure in sdp_ipm cannot occur)."""
    n = l.shape[0]
    out[:, :] = 0.0
    for j in range(n):
        out[j, j] = 1.0 / l[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= l[i, k] * out[k, j]
            out[i, j] = s / l[i, i]


@njit(cache=True)
def _cholesky_solve(l, rhs):
    """(L L^T)^-1 rhs for the lower factor l (as dpotrs)."""
    n = l.shape[0]
    v = rhs.copy()
    for i in range(n):
        s = v[i]
        for k in range(i):
            s -= l[i, k] * v[k]
        v[i] = s / l[i, i]
    for i in range(n - 1, -1, -1):
        s = v[i]
        for k in range(i + 1, n):
            s -= l[k, i] * v[k]
        v[i] = s / l[i, i]
    return v


@njit(cache=True)
def _schur_factor(schur, out) -> bool:
    """Cholesky of the Schur complement, with sdp_ipm's one retry shifted by 1e-13 max(1, max diag)."""
    if _cholesky(schur, out):
        return True
    m = schur.shape[0]
    top = -np.inf
    for i in range(m):
        if np.isnan(schur[i, i]):
            top = np.nan  # np.max propagates NaN; max(1.0, NaN) is then 1.0
            break
        top = _max(top, schur[i, i])
    shift = 1e-13 * _max(1.0, top)
    for i in range(m):
        schur[i, i] += shift
    return _cholesky(schur, out)


@njit(cache=True)
def _apply(index, value, v, m):
    """A(V) = (<A_k, V>)_k for v = vec(V), from the A_k's nonzeros: rows (k, p, q, p n + q) of
    ``index`` and their ``value`` (the A_k are sparse: 169 of 29 x 289 entries in fglocal's
    relaxation)."""
    out = np.zeros(m)
    for e in range(value.shape[0]):
        out[index[e, 0]] += value[e] * v[index[e, 3]]
    return out


@njit(cache=True)
def _adjoint(index, value, w, nn):
    """vec(A^T w) = vec(sum_k w_k A_k)."""
    out = np.zeros(nn)
    for e in range(value.shape[0]):
        out[index[e, 3]] += value[e] * w[index[e, 0]]
    return out


@njit(cache=True)
def _factored_rows(index, value, lzi, lx, out3) -> None:
    """out3[k] = Lz^-1 A_k Lx = sum over A_k's nonzeros a_pq of a_pq (Lz^-1 e_p) (Lx^T e_q)^T:
    both factors lower triangular, so only rows r >= p and columns c <= q."""
    n = lx.shape[0]
    out3[:, :, :] = 0.0
    for e in range(value.shape[0]):
        k, p, q = index[e, 0], index[e, 1], index[e, 2]
        for r in range(p, n):
            w = value[e] * lzi[r, p]
            for col in range(q + 1):
                out3[k, r, col] += w * lx[q, col]


@njit(cache=True, fastmath={"reassoc", "contract"})
def _gram_lower(f, g) -> None:
    """The lower triangle of g = f f^T, in 2 x 4 blocks of dot products. Reassociated (so that the
    dot products vectorise; no NaN or inf assumptions): half of BLAS dgemm's work and a third of
    its time (numpy's ``f @ f.T`` calls dsyrk, which numba does not offer)."""
    k, length = f.shape
    for i in range(0, k, 2):
        i1 = min(i + 1, k - 1)
        for j in range(0, i + 1, 4):
            j1, j2, j3 = min(j + 1, k - 1), min(j + 2, k - 1), min(j + 3, k - 1)
            s00 = s01 = s02 = s03 = s10 = s11 = s12 = s13 = 0.0
            for col in range(length):
                a0, a1 = f[i, col], f[i1, col]
                b0, b1, b2, b3 = f[j, col], f[j1, col], f[j2, col], f[j3, col]
                s00 += a0 * b0
                s01 += a0 * b1
                s02 += a0 * b2
                s03 += a0 * b3
                s10 += a1 * b0
                s11 += a1 * b1
                s12 += a1 * b2
                s13 += a1 * b3
            g[i, j], g[i1, j] = s00, s10
            if j1 <= i1:
                g[i1, j1] = s11
                if j1 <= i:
                    g[i, j1] = s01
            if j2 <= i1:
                g[i1, j2] = s12
                if j2 <= i:
                    g[i, j2] = s02
            if j3 <= i1:
                g[i1, j3] = s13
                if j3 <= i:
                    g[i, j3] = s03


@njit(cache=True)
def _pivot(q, pivmin):
    """A Sturm pivot kept away from zero (dlaebz)."""
    return -pivmin if abs(q) < pivmin else q


@njit(cache=True)
def _sturm_count(d, e2, x, pivmin) -> int:
    """How many eigenvalues of the tridiagonal (d, e) are <= x (LAPACK dlaebz's recurrence)."""
    q = _pivot(d[0] - x, pivmin)
    count = int(q <= 0.0)
    for i in range(1, d.shape[0]):
        q = _pivot(d[i] - e2[i - 1] / q - x, pivmin)
        count += q <= 0.0
    return count


@njit(cache=True)
def _sturm_counts(d, e2, x1, x2, x3, x4, pivmin):
    """:func:`_sturm_count` at four points, the four recurrences in one loop so that their divisions overlap."""
    q1, q2, q3, q4 = _pivot(d[0] - x1, pivmin), _pivot(d[0] - x2, pivmin), _pivot(d[0] - x3, pivmin), _pivot(d[0] - x4, pivmin)
    c1, c2, c3, c4 = int(q1 <= 0.0), int(q2 <= 0.0), int(q3 <= 0.0), int(q4 <= 0.0)
    for i in range(1, d.shape[0]):
        q1 = _pivot(d[i] - e2[i - 1] / q1 - x1, pivmin)
        q2 = _pivot(d[i] - e2[i - 1] / q2 - x2, pivmin)
        q3 = _pivot(d[i] - e2[i - 1] / q3 - x3, pivmin)
        q4 = _pivot(d[i] - e2[i - 1] / q4 - x4, pivmin)
        c1 += q1 <= 0.0
        c2 += q2 <= 0.0
        c3 += q3 <= 0.0
        c4 += q4 <= 0.0
    return c1, c2, c3, c4


@njit(cache=True)
def _smallest_eigenvalue(l, d_mat, ceiling, w, d, e2, v, p):
    """min(the smallest eigenvalue of l d_mat l^T, ``ceiling``) (its lower triangle, as numpy's
    eigvalsh reads it): Householder tridiagonalisation of the matrix scaled to |entries| < 1 (as
    dsyevd scales), a Sturm count at the ceiling, and below it bisection on Sturm counts, four
    points per pass, to LAPACK dstebz's tolerance (relative 2 eps, absolute eps |T|). NaN when
    the matrix is not finite (numpy's eigvalsh raises there)."""
    t = np.dot(np.dot(l, d_mat), l.T)
    n = t.shape[0]
    top = 0.0
    for i in range(n):
        for j in range(i + 1):
            if not np.isfinite(t[i, j]):
                return np.nan
            top = max(top, abs(t[i, j]))
    if top == 0.0:
        return min(0.0, ceiling)
    scale = math.ldexp(1.0, -math.frexp(top)[1])  # a power of two (exact): no overflow in the squares below
    for i in range(n):
        for j in range(i + 1):
            w[i, j] = w[j, i] = t[i, j] * scale
    for k in range(n - 2):  # w -> H w H with H x = alpha e_1 on column k below the diagonal (w stays exactly symmetric)
        s = 0.0
        for i in range(k + 2, n):
            s += w[k, i] * w[k, i]
        x0 = w[k + 1, k]
        if s == 0.0:
            e2[k] = x0 * x0
            continue
        norm = np.sqrt(s + x0 * x0)
        alpha = -norm if x0 >= 0.0 else norm
        e2[k] = norm * norm
        v[k + 1] = x0 - alpha
        for i in range(k + 2, n):
            v[i] = w[k, i]
        beta = 1.0 / (norm * (norm + abs(x0)))  # 2 / v^T v
        p[k + 1:] = 0.0
        for j in range(k + 1, n):  # p = beta w v, then p -= (beta / 2) (p^T v) v
            vj = v[j]
            for i in range(k + 1, n):
                p[i] += w[j, i] * vj
        pv = 0.0
        for i in range(k + 1, n):
            p[i] *= beta
            pv += p[i] * v[i]
        half = 0.5 * beta * pv
        for i in range(k + 1, n):
            p[i] -= half * v[i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                w[i, j] -= v[i] * p[j] + p[i] * v[j]
    for i in range(n):
        d[i] = w[i, i]
    e2[n - 2] = w[n - 1, n - 2] * w[n - 1, n - 2]
    lo, hi, e2max = np.inf, -np.inf, 0.0
    for i in range(n):  # Gershgorin bounds
        r = (np.sqrt(e2[i - 1]) if i > 0 else 0.0) + (np.sqrt(e2[i]) if i < n - 1 else 0.0)
        lo, hi = min(lo, d[i] - r), max(hi, d[i] + r)
        if i < n - 1:
            e2max = max(e2max, e2[i])
    eps = np.finfo(np.float64).eps
    pivmin = np.finfo(np.float64).tiny * max(1.0, e2max)
    atol = eps * max(abs(lo), abs(hi))
    if ceiling * scale < hi:
        if _sturm_count(d, e2, ceiling * scale, pivmin) == 0:
            return ceiling
        hi = ceiling * scale
    for _ in range(100):
        if not hi - lo > max(atol, pivmin, 2.0 * eps * max(abs(lo), abs(hi))):
            break
        step = (hi - lo) / 5.0
        x1, x2, x3, x4 = lo + step, lo + 2.0 * step, lo + 3.0 * step, lo + 4.0 * step
        c1, c2, c3, c4 = _sturm_counts(d, e2, x1, x2, x3, x4, pivmin)
        if c1 > 0:
            hi = x1
        elif c2 > 0:
            lo, hi = x1, x2
        elif c3 > 0:
            lo, hi = x2, x3
        elif c4 > 0:
            lo, hi = x3, x4
        else:
            lo = x4
    return min(0.5 * (lo + hi) / scale, ceiling)


# pays: 3 ms saved per solve; cache load 0.3-0.6 s, compile about 25 s of CPU
@kernel(cached_calls=150, compile_calls=8000)
@njit(cache=True, error_model="numpy")
def plain_loop(c, index, value, b, aat_inv, x0, max_iter, tol, tol_feas, tol_infeas, step_fraction, inaccurate_tol, project):
    """sdp_ipm._loop_plain (see the module docstring) for the symmetric cost c, the structure's
    (nonzeros of the A_k as in :func:`_apply`, b, aat_inv) and the start x0. Returns (status, detail, iterations, X, y, tau,
    [pobj, dobj, pres, dres], has_best, best X / tau, best y / tau, its [pobj, dobj, pres, dres])."""
    n = x0.shape[0]
    nn = n * n
    m = b.shape[0]
    cflat = c.reshape(nn)
    cnorm = _max(1.0, np.sqrt(np.dot(cflat, cflat)))
    bnorm = _max(1.0, np.sqrt(np.dot(b, b)))

    x = x0.copy()
    z = np.eye(n)
    y = np.zeros(m)
    tau = kappa = 1.0
    nu = n + 1.0
    fall3 = np.empty((m + 2, n, n))  # F_i, then Lz^-1 C Lx and Lz^-1 rd Lx
    fall = fall3.reshape(m + 2, nn)
    fa = fall[:m]
    lx, lz, lxi, lzi, work = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    diag, offdiag2, hv, hp = np.empty(n), np.empty(n), np.empty(n), np.empty(n)  # the eigenvalue's tridiagonal and Householder vectors
    gram, schur, lm = np.zeros((m + 2, m + 2)), np.empty((m, m)), np.empty((m, m))  # gram: lower triangle
    a_c, f_rd = np.empty(m), np.empty(m)

    status, detail = MAX_ITERATIONS, NO_DETAIL
    has_best, best_score = False, np.inf
    best_x, best_y, best_obj = np.empty((n, n)), np.empty(m), np.empty(4)
    pobj = dobj = pres = dres = np.nan
    mu_ref, it_ref = np.inf, 0
    it = 0
    for it in range(max_iter + 1):
        # ---- residuals of the embedding and termination
        xf = x.reshape(nn)
        zf = z.reshape(nn)
        ax = _apply(index, value, xf, m)
        rdf = _adjoint(index, value, y, nn) + zf  # A^T y + Z (the infeasibility certificate's residual)
        dres_abs = np.sqrt(np.dot(rdf, rdf))
        rdf -= tau * cflat
        rp = ax - tau * b
        cx = np.dot(cflat, xf)
        by = np.dot(b, y)
        rg = kappa + cx - by
        mu = (np.dot(xf, zf) + tau * kappa) / nu
        pobj, dobj = cx / tau, by / tau
        pres = np.sqrt(np.dot(rp, rp)) / tau / bnorm
        dres = np.sqrt(np.dot(rdf, rdf)) / tau / cnorm
        gap = abs(pobj - dobj)
        gap_t = _min(gap, gap / _max(1.0, _min(abs(pobj), abs(dobj))))
        if pres <= tol_feas and dres <= tol_feas and gap_t <= tol:
            status = OPTIMAL
            break
        if pres <= inaccurate_tol and dres <= inaccurate_tol and gap_t <= inaccurate_tol:
            score = _max(_max(pres, dres), gap_t)
            if not has_best or score <= best_score:
                has_best, best_score = True, score
                best_x[:, :] = x / tau
                best_y[:] = y / tau
                best_obj[0], best_obj[1], best_obj[2], best_obj[3] = pobj, dobj, pres, dres
        if by > 0.0 and dres_abs <= tol_infeas * by:  # b^T y > 0, -A^T y = Z >= 0
            status = INFEASIBLE
            break
        if cx < 0.0 and np.sqrt(np.dot(ax, ax)) <= tol_infeas * -cx:  # <C, X> < 0, A(X) = 0, X >= 0
            status = UNBOUNDED
            break
        if it == max_iter:
            break
        if not np.isfinite(mu):
            status, detail = NUMERICAL_ERROR, NON_FINITE
            break
        if mu < 0.9 * mu_ref:  # progress check: mu must fall by 10% within 8 iterations
            mu_ref, it_ref = mu, it
        elif it - it_ref >= 8:
            status, detail = STALLED, NO_PROGRESS
            break

        # ---- HKM scaling in factored form: F_i = Lz^-1 A_i Lx, with C and the dual residual as
        # two more rows, so one Gram matrix holds M, A(W(C)), A(W(rd)) and <C, W(rd)>
        if not _cholesky(x, lx):
            status, detail = NUMERICAL_ERROR, CHOLESKY_X
            break
        if not _cholesky(z, lz):
            status, detail = NUMERICAL_ERROR, CHOLESKY_Z
            break
        _lower_inverse(lx, lxi)
        _lower_inverse(lz, lzi)
        zi = np.dot(lzi.T, lzi)
        _factored_rows(index, value, lzi, lx, fall3)
        fall3[m] = np.dot(lzi, np.dot(c, lx))
        fall3[m + 1] = np.dot(lzi, np.dot(rdf.reshape(n, n), lx))
        _gram_lower(fall, gram)
        schur[:, :] = gram[:m, :m]
        if not _schur_factor(schur, lm):
            status, detail = NUMERICAL_ERROR, SCHUR
            break
        a_c[:] = gram[m, :m]
        f_rd[:] = gram[m + 1, :m]
        c_rd = gram[m + 1, m]
        g2 = a_c - b
        pa = _cholesky_solve(lm, a_c)
        pb = _cholesky_solve(lm, b)
        p_vec = pa + pb
        resid_c = fall[m] - np.dot(pa, fa)
        denom = -(np.dot(resid_c, resid_c) + np.dot(b, pb) + kappa / tau)  # the tau-equation's
        if not denom < 0.0:
            status, detail = NUMERICAL_ERROR, TAU
            break
        rp_frd = rp + f_rd
        rg_crd = rg + c_rd

        # ---- predictor (affine scaling, XZ -> 0: rc = -X, r_kappa = -tau kappa, eta = 1)
        q = _cholesky_solve(lm, ax - rp_frd)
        dta = (cx + kappa - rg_crd - np.dot(g2, q)) / denom
        dy = q + dta * p_vec
        dza = (dta * cflat - rdf - _adjoint(index, value, dy, nn)).reshape(n, n)
        t = np.dot(np.dot(x, dza), zi)
        dxa = -x - 0.5 * (t + t.T)
        dka = -kappa - kappa * dta / tau
        # its step length only sets sigma: 3 bisection steps of Cholesky tests
        hi = 1.0
        if dta < 0.0:
            hi = _min(hi, -tau / dta)
        if dka < 0.0:
            hi = _min(hi, -kappa / dka)
        if _positive_definite(x, dxa, hi, work) and _positive_definite(z, dza, hi, work):
            alpha_aff = hi
        else:
            lo = 0.0
            for _ in range(3):
                mid = 0.5 * (lo + hi)
                if _positive_definite(x, dxa, mid, work) and _positive_definite(z, dza, mid, work):
                    lo = mid
                else:
                    hi = mid
            alpha_aff = lo
        sigma = (1.0 - alpha_aff) ** 3  # in the embedding mu falls exactly as (1 - alpha)
        smu = sigma * mu
        eta = 1.0 - sigma

        # ---- combined direction: XZ -> sigma mu I with Mehrotra's second-order term
        t = np.dot(np.dot(dxa, dza), zi)
        rc = smu * zi - x - 0.5 * (t + t.T)
        rcf = rc.reshape(nn)
        r_kappa = smu - tau * kappa - dta * dka
        q = _cholesky_solve(lm, -eta * rp_frd - _apply(index, value, rcf, m))
        dtau = (-eta * rg_crd - np.dot(cflat, rcf) - r_kappa / tau - np.dot(g2, q)) / denom
        dy = q + dtau * p_vec
        dz = (dtau * cflat - eta * rdf - _adjoint(index, value, dy, nn)).reshape(n, n)
        t = np.dot(np.dot(x, dz), zi)
        dx = rc - 0.5 * (t + t.T)
        if project and pres < 1e-6:  # A(dX) = b dtau - eta rp exactly: removes a residual floor
            err = (dtau * b - eta * rp) - _apply(index, value, dx.reshape(nn), m)  # from rounding in X dZ Z^-1
            dx += _adjoint(index, value, np.dot(aat_inv, err), nn).reshape(n, n)
        dkappa = (r_kappa - kappa * dtau) / tau
        # exact step: the smallest eigenvalue e of Lx^-1 dX Lx^-T and Lz^-1 dZ Lz^-T, where it binds
        # (above -step_fraction the step is the cap 1 / step_fraction; Z's only below X's)
        e = _smallest_eigenvalue(lxi, dx, -step_fraction, work, diag, offdiag2, hv, hp)
        if not np.isnan(e):
            e = _smallest_eigenvalue(lzi, dz, e, work, diag, offdiag2, hv, hp)
        if np.isnan(e):
            status, detail = NUMERICAL_ERROR, EIGEN
            break
        alpha = 1.0 / step_fraction
        if e < 0.0:
            alpha = _min(alpha, -1.0 / e)
        if dtau < 0.0:
            alpha = _min(alpha, -tau / dtau)
        if dkappa < 0.0:
            alpha = _min(alpha, -kappa / dkappa)
        alpha *= step_fraction
        if not alpha > 1e-10:
            status, detail = STALLED, STEP_VANISHED
            break
        x = x + alpha * dx
        z = z + alpha * dz
        y = y + alpha * dy
        tau += alpha * dtau
        kappa += alpha * dkappa
    obj = np.array([pobj, dobj, pres, dres])
    return status, detail, it, x, y, tau, obj, has_best, best_x, best_y, best_obj
