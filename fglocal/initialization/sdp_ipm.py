"""A structure-exploiting interior-point solver for fglocal's 17x17 SDP relaxation.

Problem (paper Sec. III-A; the relaxation of eq. SDP without the rank constraint)::

    min <C, X>   s.t.  <A_i, X> = b_i  (i = 1..m),   X PSD (17 x 17),
                       [RLT]  <G_j, X> >= 0  (j = 1..180)

A_i are the Q_i of :func:`fglocal.initialization.sdp.constraint_matrices` (b_i = 0) and E = e16 e16^T
(b = 1). C11 is identically C1 + C2 + C3 - C4 - C5, so that row is dropped (the Schur complement
would otherwise be singular); X still satisfies it. The RLT bounds (1 -/+ r_a)(1 -/+ r_b) >= 0 are
homogenised with X[16, 16] (= 1 on the feasible set): G_j = sym(u_j v_j^T), u_j, v_j in
{e16 - e_a, e16 + e_a}, rank two, which makes their Schur-complement blocks cheap.

Method: the homogeneous self-dual embedding (as in Clarabel, CVXOPT conelp, SeDuMi), so
infeasibility gives a certificate instead of a diverging iteration; the HKM search direction in
factored form (X = Lx Lx^T, Z = Lz Lz^T, F_i = Lz^-1 A_i Lx, Schur complement M = F F^T, m x m
with m = 29, or 209 + 180 with RLT); Mehrotra predictor-corrector; exact step lengths from the
smallest eigenvalues of Lx^-1 dX Lx^-T and Lz^-1 dZ Lz^-T. The start is X0 = E[x x^T] over
uniform rotations (exactly feasible for every valid equality and well conditioned), Z0 = I.
Everything that does not depend on C is built once per (constraint set, rlt) and cached.

``solve_relaxation`` never raises on numerical trouble: it returns a status. Measured against
cvxpy + Clarabel (``scripts/bench_sdp.py``, ``tests/test_sdp_ipm.py``): the objective agrees to
1.5e-7 or better on seeded problems (X itself is determined only to about 1e-5..1e-2 there: the
optimal face is degenerate, and Clarabel's own X moves by up to 3e-2 between tolerances 1e-8 and
1e-10), the rank-1 rounding gives the same rotation to a fraction of a degree, infeasible and
unbounded problems are reported as such; it takes 12 iterations (9-17).

Without RLT rows the iteration runs compiled (:func:`fglocal.initialization.sdp_kernel.plain_loop`,
the same steps; :func:`_loop_plain` is its numpy reference, ``solve_sdp(compiled=False)``): 1.2 ms
per solve against 4.2 ms for the numpy loop and 23 ms for cvxpy + Clarabel (``scripts/bench_sdp.py``:
interleaved medians over 500 solves, 2-core machine with other load), the same iterations.
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack

from fglocal.initialization import sdp_kernel
from fglocal.initialization.lifting import ConstraintSet, constraint_matrices

N = 17  # 16 lifted unknowns + the homogeneous coordinate
ONE = 16
_potrf = lapack.dpotrf
_potrs = lapack.dpotrs
_trtri = lapack.dtrtri
_EYE = np.eye(N)
_eigvalsh = np.linalg.eigvalsh

#: statuses that carry a solution X
SOLVED = ("optimal", "optimal_inaccurate")


@dataclasses.dataclass(frozen=True)
class SdpSolution:
    """What :func:`solve_relaxation` found.

    Attributes:
        X: the 17x17 primal solution (None unless status is "optimal" or "optimal_inaccurate").
        status: "optimal", "optimal_inaccurate", "infeasible", "unbounded", "max_iterations" or
            "numerical_error" (cvxpy's words where they apply).
        iterations: interior-point iterations.
        primal_objective: <C, X> (at the returned iterate; the last iterate when there is no X).
        dual_objective: b^T y (= the multiplier of X[16, 16] = 1).
        gap: |primal - dual|.
        solve_s: wall time of the solve [s].
        y: equality multipliers (None unless a solution is present), for the kept rows.
        primal_residual / dual_residual: relative residuals |A(X) - b| / max(1, |b|) and
            |C - A^T y - Z| / max(1, |C|) at the returned iterate.
        detail: why a non-optimal status was returned (empty otherwise).
    """

    X: np.ndarray | None
    status: str
    iterations: int
    primal_objective: float
    dual_objective: float
    gap: float
    solve_s: float
    y: np.ndarray | None = None
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")
    detail: str = ""


# ----------------------------------------------------------------------------------------------
# problem structure (cost independent, cached)


@dataclasses.dataclass(frozen=True, eq=False)
class Structure:
    """Cost-independent data of one relaxation: the equality operator and the RLT rows."""

    a3: np.ndarray  # (m, 17, 17) equality matrices A_i (independent rows only)
    a_flat: np.ndarray  # (m, 289)
    a_stack: np.ndarray  # (17 m, 17): the A_i stacked vertically
    b: np.ndarray  # (m,)
    aat_inv: np.ndarray  # (A A^T)^-1, for the feasibility projection of dX
    kept: tuple  # indices of the input rows that were kept
    nz_index: np.ndarray  # (nnz, 4) int64: (i, p, q, 17 p + q) of each nonzero A_i[p, q] (the compiled loop's sparse products)
    nz_value: np.ndarray  # (nnz,) its value
    u: np.ndarray | None = None  # (17, nl): G_j = sym(u_j v_j^T)
    v: np.ndarray | None = None


def _rlt_factors() -> tuple[np.ndarray, np.ndarray]:
    """fglocal's 4 x 45 RLT rows (``CompiledSdp``): for each pair a <= b of the nine r entries,
    (1 - r_a)(1 - r_b), (1 + r_a)(1 + r_b), (1 - r_a)(1 + r_b), (1 + r_a)(1 - r_b) >= 0; the last
    repeats the third when a == b, so those 9 duplicates are left out (171 distinct rows)."""
    pairs = [(a, b) for a in range(9) for b in range(a, 9)]
    e = np.eye(N)
    us, vs = [], []
    for su, sv in ((-1, -1), (1, 1), (-1, 1), (1, -1)):
        for a, b in pairs:
            if a == b and (su, sv) == (1, -1):
                continue  # the same row as (-1, 1) when a == b: 1 - r_a^2 >= 0
            us.append(e[ONE] + su * e[a])
            vs.append(e[ONE] + sv * e[b])
    return np.array(us).T.copy(), np.array(vs).T.copy()


def independent_rows(a_flat: np.ndarray, rhs: np.ndarray) -> list[int]:
    """A maximal linearly independent subset of the equality rows, in order. A row that is a
    combination of earlier ones is dropped only when its right-hand side is consistent; an
    inconsistent one is kept, so that the solver sees (and certifies) the infeasibility."""
    keep: list[int] = []
    for i in range(len(a_flat)):
        if keep:
            basis = a_flat[keep].T
            coef, *_ = np.linalg.lstsq(basis, a_flat[i], rcond=None)
            resid = np.linalg.norm(basis @ coef - a_flat[i])
            if resid <= 1e-10 * max(1.0, float(np.linalg.norm(a_flat[i]))) and abs(coef @ rhs[keep] - rhs[i]) <= 1e-12:
                continue
        keep.append(i)
    return keep


def build_structure(matrices, rhs, rlt: bool = False) -> Structure:
    """Cost-independent data for equality matrices ``matrices`` (symmetrised) with right-hand sides
    ``rhs``; ``rlt`` adds fglocal's 180 RLT rows on the nine rotation entries."""
    a3 = np.array([(np.asarray(q, float) + np.asarray(q, float).T) / 2 for q in matrices])
    rhs = np.asarray(rhs, float)
    keep = independent_rows(a3.reshape(len(a3), N * N), rhs)
    a3, rhs = np.ascontiguousarray(a3[keep]), rhs[keep].copy()
    m = len(a3)
    af = a3.reshape(m, N * N).copy()
    u, v = _rlt_factors() if rlt else (None, None)
    i, p, q = np.nonzero(a3)
    return Structure(a3, af, a3.reshape(m * N, N).copy(), rhs, np.ascontiguousarray(np.linalg.pinv(af @ af.T)), tuple(keep),
                     np.stack([i, p, q, N * p + q], axis=1).astype(np.int64), a3[i, p, q], u, v)


@lru_cache(maxsize=8)
def relaxation_structure(constraints: str = "extended", rlt: bool = False) -> Structure:
    """The cached structure of fglocal's relaxation for a constraint set ("extended" / "paper")."""

    qs = constraint_matrices(ConstraintSet(constraints))
    e = np.zeros((N, N))
    e[ONE, ONE] = 1.0
    return build_structure([*qs, e], np.r_[np.zeros(len(qs)), 1.0], rlt)


# E[x x^T] with x = [vec R, T, R^T T, |T|^2, 1], R Haar-uniform on SO(3), T ~ N(0, I/3):
# satisfies every valid equality exactly (they are linear in x x^T), eigenvalues in [0.28, 2.4].
_X0 = np.zeros((N, N))
_X0[:9, :9] = np.eye(9) / 3
_X0[9:15, 9:15] = np.eye(6) / 3
_X0[15, 15] = 15 / 9
_X0[15, ONE] = _X0[ONE, 15] = 1.0
_X0[ONE, ONE] = 1.0


# ----------------------------------------------------------------------------------------------
# the interior-point method


class _Stop(Exception):
    def __init__(self, status: str, detail: str):
        super().__init__(detail)
        self.status, self.detail = status, detail


def _chol(a: np.ndarray, what: str) -> np.ndarray:
    c, info = _potrf(a, lower=1, clean=1)
    if info != 0:
        raise _Stop("numerical_error", f"Cholesky factorisation of {what} failed")
    return c


def _inv_tri(c: np.ndarray, what: str) -> np.ndarray:
    ci, info = _trtri(c, lower=1)
    if info != 0:
        raise _Stop("numerical_error", f"inverse of the Cholesky factor of {what} failed")
    return ci


def _schur_factor(schur: np.ndarray) -> np.ndarray:
    lm, info = _potrf(schur, lower=1, clean=0)
    if info != 0:  # numerically singular: one retry with a tiny diagonal shift
        shift = 1e-13 * max(1.0, float(np.max(np.diag(schur))))
        lm, info = _potrf(schur + shift * np.eye(len(schur)), lower=1, clean=0)
        if info != 0:
            raise _Stop("numerical_error", "Schur complement not positive definite")
    return lm


def _psd_step(l2: np.ndarray, l2t: np.ndarray, d2: np.ndarray, alpha: float) -> float:
    """Largest step (capped at ``alpha``) keeping X + a dX and Z + a dZ PSD: d2 = [dX, dZ],
    l2 = [Lx^-1, Lz^-1]; uses the smallest eigenvalues of L^-1 d L^-T."""
    ev = _eigvalsh(np.matmul(np.matmul(l2, d2), l2t))
    e = min(ev[0, 0], ev[1, 0])
    return alpha if e >= 0.0 else min(alpha, -1.0 / e)


class _Monitor:
    """The phases both numpy loops share, once per iteration: the embedding's figures of merit,
    Clarabel's termination tests, the best loose iterate (``inaccurate_tol``) and the progress check.
    :meth:`check` returns a final status, None to iterate on, or raises :class:`_Stop`."""

    def __init__(self, c: np.ndarray, b: np.ndarray, nu: float, tol, tol_feas, tol_infeas, inaccurate_tol, max_iter, history):
        self.cnorm = max(1.0, math.sqrt(float(c.ravel() @ c.ravel())))
        self.bnorm = max(1.0, math.sqrt(float(b @ b)))
        self.nu, self.tol, self.tol_feas, self.tol_infeas = nu, tol, tol_feas, tol_infeas
        self.inaccurate_tol, self.max_iter, self.history = inaccurate_tol, max_iter, history
        self.best: tuple | None = None
        self.pobj = self.dobj = self.pres = self.dres = self.mu = np.nan
        self.mu_ref, self.it_ref = np.inf, 0

    def check(self, it: int, x, y, tau: float, kappa: float, cx: float, by: float, rp_sq: float, rd_sq: float, dres_abs: float,
              ax_norm: float, complementarity: float) -> str | None:
        """``rp_sq``/``rd_sq``: squared primal/dual residuals of the embedding; ``dres_abs``: |A^T y + Z|
        (the infeasibility certificate's residual); ``ax_norm``: |A(X)|; ``complementarity``: <X, Z> (+ s^T z)."""
        self.mu = mu = (complementarity + tau * kappa) / self.nu
        self.pobj, self.dobj = pobj, dobj = cx / tau, by / tau
        self.pres = pres = math.sqrt(rp_sq) / tau / self.bnorm
        self.dres = dres = math.sqrt(rd_sq) / tau / self.cnorm
        gap = abs(pobj - dobj)
        gap_t = min(gap, gap / max(1.0, min(abs(pobj), abs(dobj))))
        if self.history is not None:
            self.history.append(dict(it=it, pobj=pobj, dobj=dobj, pres=pres, dres=dres, gap=gap, mu=mu, tau=tau, kappa=kappa, X=x / tau))
        if pres <= self.tol_feas and dres <= self.tol_feas and gap_t <= self.tol:
            return "optimal"
        if pres <= self.inaccurate_tol and dres <= self.inaccurate_tol and gap_t <= self.inaccurate_tol:
            score = max(pres, dres, gap_t)
            if self.best is None or score <= self.best[0]:
                self.best = (score, x / tau, y / tau, pobj, dobj, pres, dres)
        if by > 0.0 and dres_abs <= self.tol_infeas * by:  # b^T y > 0, -A^T y = Z >= 0
            return "infeasible"
        if cx < 0.0 and ax_norm <= self.tol_infeas * -cx:  # <C, X> < 0, A(X) = 0, X >= 0
            return "unbounded"
        if it == self.max_iter:
            return "max_iterations"
        if not math.isfinite(mu):
            raise _Stop("numerical_error", "non-finite iterate")
        if mu < 0.9 * self.mu_ref:  # progress check: mu must fall by 10% within 8 iterations
            self.mu_ref, self.it_ref = mu, it
        elif it - self.it_ref >= 8:
            raise _Stop("stalled", "no progress in 8 iterations")
        return None

    def finish(self, status: str, detail: str, x, y, tau: float, it: int):
        return _finish(status, detail, self.best, x, y, tau, it, self.pobj, self.dobj, self.pres, self.dres)


def _hkm_scaling(x: np.ndarray, z: np.ndarray, l2: np.ndarray):
    """The HKM scaling in factored form: Lx, Lz, their inverses, Z^-1, and ``l2`` = [Lx^-1, Lz^-1] with its transpose."""
    lx = _chol(x, "X")
    lz = _chol(z, "Z")
    lxi = _inv_tri(lx, "X")
    lzi = _inv_tri(lz, "Z")
    l2[0] = lxi
    l2[1] = lzi
    return lx, lzi, lzi.T @ lzi, l2.transpose(0, 2, 1)


def solve_sdp(cost: np.ndarray, st: Structure, max_iter: int = 200, tol: float = 1e-8, tol_feas: float | None = None,
              tol_infeas: float = 1e-8, step_fraction: float = 0.97, inaccurate_tol: float = 1e-6,
              project: bool = True, history: list | None = None, compiled: bool = True) -> SdpSolution:
    """Solve ``min <cost, X> s.t. <A_i, X> = b_i, [RLT] <G_j, X> >= 0, X PSD`` for ``st``.

    Termination follows Clarabel: relative primal and dual residuals <= ``tol_feas`` (default
    ``tol``) and absolute or relative duality gap <= ``tol``; infeasibility when a certificate holds
    to ``tol_infeas``. If the iteration stalls (numerical trouble, no progress, or max_iter) after
    an iterate met ``inaccurate_tol``, the best such iterate is returned as "optimal_inaccurate".
    ``project`` restores A(dX) = target exactly after each combined step once the primal residual
    is below 1e-6 (it removes a residual floor from rounding in X dZ Z^-1). ``history``, if a list, receives one dict per iteration.
    ``compiled``: without RLT rows and ``history``, the iteration runs in compiled code
    (:func:`fglocal.initialization.sdp_kernel.plain_loop`); False: the numpy loop, the reference.
    """
    start = time.perf_counter()
    c = np.array(cost, dtype=float)
    if c.shape != (N, N):
        raise ValueError(f"cost must be {N}x{N}, got {c.shape}")
    if not np.all(np.isfinite(c)):
        return SdpSolution(None, "numerical_error", 0, np.nan, np.nan, np.nan, time.perf_counter() - start,
                           detail="cost has non-finite entries")
    c = (c + c.T) * 0.5
    tol_feas = tol if tol_feas is None else tol_feas
    with np.errstate(all="ignore"):
        try:
            if st.u is None and compiled and history is None and sdp_kernel.plain_loop.ready():
                out = _loop_compiled(c, st, int(max_iter), float(tol), float(tol_feas), float(tol_infeas), float(step_fraction),
                                     float(inaccurate_tol), bool(project))
            else:
                loop = _loop_rlt if st.u is not None else _loop_plain
                out = loop(c, st, max_iter, tol, tol_feas, tol_infeas, step_fraction, inaccurate_tol, project, history)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError, ZeroDivisionError, OverflowError) as exc:
            out = _LoopOutcome.failed(f"{type(exc).__name__}: {exc}")
    x, status, it, pobj, dobj, y, pres, dres, detail = out
    return SdpSolution(x, status, it, float(pobj), float(dobj), float(abs(pobj - dobj)), time.perf_counter() - start,
                       y, float(pres), float(dres), detail)


class _LoopOutcome(NamedTuple):
    """What an interior-point loop returns: X (or None), the status, iterations, objectives, y, residuals, the detail."""

    x: np.ndarray | None
    status: str
    iterations: int
    pobj: float
    dobj: float
    y: np.ndarray | None
    pres: float
    dres: float
    detail: str

    @classmethod
    def failed(cls, detail: str) -> _LoopOutcome:
        return cls(None, "numerical_error", 0, np.nan, np.nan, None, np.nan, np.nan, detail)


def _finish(status, detail, best, x, y, tau, it, pobj, dobj, pres, dres) -> _LoopOutcome:
    """Pick what to return: the converged iterate, the best loose iterate, or nothing."""
    if status == "optimal":
        xs, ys = x / tau, y / tau
    elif status in ("max_iterations", "numerical_error", "stalled") and best is not None:
        _, xs, ys, pobj, dobj, pres, dres = best
        detail = f"{status}: {detail}" if detail else status
        status = "optimal_inaccurate"
    else:
        if status == "stalled":
            status = "numerical_error"
        xs = ys = None
    if xs is not None:
        xs = (xs + xs.T) * 0.5
    return _LoopOutcome(xs, status, it, pobj, dobj, ys, pres, dres, detail)


#: the kernel's status and detail codes (sdp_kernel) as the numpy loop's strings
_KERNEL_STATUS = ("optimal", "max_iterations", "infeasible", "unbounded", "numerical_error", "stalled")
_KERNEL_DETAIL = ("", "Cholesky factorisation of X failed", "Cholesky factorisation of Z failed", "Schur complement not positive definite",
                 "degenerate tau equation", "non-finite iterate", "no progress in 8 iterations", "step length vanished")


def _loop_compiled(c: np.ndarray, st: Structure, max_iter: int, tol: float, tol_feas: float, tol_infeas: float, step_fraction: float,
                   inaccurate_tol: float, project: bool) -> _LoopOutcome:
    """:func:`_loop_plain` in compiled code (:func:`fglocal.initialization.sdp_kernel.plain_loop`), the same answer."""
    status, detail, it, x, y, tau, obj, has_best, best_x, best_y, best_obj = sdp_kernel.plain_loop(
        c, st.nz_index, st.nz_value, st.b, st.aat_inv, _X0, max_iter, tol, tol_feas, tol_infeas, step_fraction, inaccurate_tol, project)
    if detail == sdp_kernel.EIGEN:  # where numpy's eigvalsh raises in _loop_plain (solve_sdp's except)
        return _LoopOutcome.failed("LinAlgError: Eigenvalues did not converge")
    best = (0.0, best_x, best_y, *best_obj) if has_best else None
    return _finish(_KERNEL_STATUS[status], _KERNEL_DETAIL[detail], best, x, y, tau, it, *obj)


def _loop_plain(c, st, max_iter, tol, tol_feas, tol_infeas, step_fraction, inaccurate_tol, project, history):
    """The embedding without inequality rows (the default relaxation) in numpy: the reference of
    the compiled loop (:func:`_loop_compiled`), and the loop that records ``history``."""
    a_flat, a_stack, b, aat_inv = st.a_flat, st.a_stack, st.b, st.aat_inv
    m = len(b)
    cflat = c.ravel()
    monitor = _Monitor(c, b, N + 1.0, tol, tol_feas, tol_infeas, inaccurate_tol, max_iter, history)

    x = _X0.copy()
    z = _EYE.copy()
    y = np.zeros(m)
    tau = kappa = 1.0
    l2 = np.empty((2, N, N))
    d2 = np.empty((2, N, N))
    ext = np.empty(((m + 2) * N, N))  # [A_1; ...; A_m; C; dual residual] stacked
    ext[: m * N] = a_stack
    ext[m * N:(m + 1) * N] = c
    rhs2 = np.empty((m, 2), order="F")
    rhs2[:, 1] = b

    status, detail = "max_iterations", ""
    it = 0
    try:
        for it in range(max_iter + 1):
            # ---- residuals of the embedding and termination
            xf = x.ravel()
            zf = z.ravel()
            ax = a_flat @ xf
            rdf = y @ a_flat + zf  # A^T y + Z (the infeasibility certificate's residual)
            dres_abs = math.sqrt(float(rdf @ rdf))
            rdf -= tau * cflat
            rp = ax - tau * b
            cx = float(cflat @ xf)
            by = float(b @ y)
            rg = kappa + cx - by
            final = monitor.check(it, x, y, tau, kappa, cx, by, float(rp @ rp), float(rdf @ rdf), dres_abs, math.sqrt(float(ax @ ax)),
                                  float(xf @ zf))
            if final is not None:
                status = final
                break
            mu, pres = monitor.mu, monitor.pres

            # ---- HKM scaling in factored form
            lx, lzi, zi, l2t = _hkm_scaling(x, z, l2)
            # F_i = Lz^-1 A_i Lx: <A_i, sym(X V Z^-1)> = <F_i, Lz^-1 V Lx>, M_ij = tr(A_i X A_j Z^-1);
            # the same transform of C and of the dual residual rides along as two more rows, so
            # one Gram matrix holds M, A(W(C)), A(W(rd)) and <C, W(rd)>
            ext[(m + 1) * N:] = rdf.reshape(N, N)
            fall = np.matmul(lzi, (ext @ lx).reshape(m + 2, N, N)).reshape(m + 2, N * N)
            gram = fall @ fall.T
            lm = _schur_factor(gram[:m, :m])
            f = fall[:m]
            c_t = fall[m]
            a_c = gram[:m, m]
            f_rd = gram[:m, m + 1]
            c_rd = float(gram[m, m + 1])
            g2 = a_c - b
            # two right-hand sides; the tau-equation's denominator as a sum of squares
            rhs2[:, 0] = a_c
            pab = _potrs(lm, rhs2, lower=1)[0]
            pa, pb = pab[:, 0], pab[:, 1]
            p_vec = pa + pb
            resid_c = c_t - pa @ f
            denom = -(float(resid_c @ resid_c) + float(b @ pb) + kappa / tau)
            if not denom < 0.0:
                raise _Stop("numerical_error", "degenerate tau equation")
            rp_frd = rp + f_rd
            rg_crd = rg + c_rd

            # ---- predictor (affine scaling, XZ -> 0: rc = -X, r_kappa = -tau kappa, eta = 1)
            q = _potrs(lm, ax - rp_frd, lower=1)[0]
            dta = (cx + kappa - rg_crd - float(g2 @ q)) / denom
            dy = q + dta * p_vec
            dza = (dta * cflat - rdf - dy @ a_flat).reshape(N, N)
            t = x @ dza @ zi
            dxa = -x - 0.5 * (t + t.T)
            dka = -kappa - kappa * dta / tau
            # its step length only sets sigma: 3 bisection steps of Cholesky tests suffice
            hi = 1.0
            if dta < 0.0:
                hi = min(hi, -tau / dta)
            if dka < 0.0:
                hi = min(hi, -kappa / dka)
            if _potrf(x + hi * dxa, lower=1, clean=0)[1] == 0 and _potrf(z + hi * dza, lower=1, clean=0)[1] == 0:
                alpha_aff = hi
            else:
                lo = 0.0
                for _ in range(3):
                    mid = 0.5 * (lo + hi)
                    if _potrf(x + mid * dxa, lower=1, clean=0)[1] == 0 and _potrf(z + mid * dza, lower=1, clean=0)[1] == 0:
                        lo = mid
                    else:
                        hi = mid
                alpha_aff = lo
            sigma = (1.0 - alpha_aff) ** 3  # in the embedding mu falls exactly as (1 - alpha)
            smu = sigma * mu
            eta = 1.0 - sigma

            # ---- combined direction: XZ -> sigma mu I with Mehrotra's second-order term
            t = dxa @ dza @ zi
            rc = smu * zi - x - 0.5 * (t + t.T)
            rcf = rc.ravel()
            r_kappa = smu - tau * kappa - dta * dka
            q = _potrs(lm, -eta * rp_frd - a_flat @ rcf, lower=1)[0]
            dtau = (-eta * rg_crd - float(cflat @ rcf) - r_kappa / tau - float(g2 @ q)) / denom
            dy = q + dtau * p_vec
            dz = (dtau * cflat - eta * rdf - dy @ a_flat).reshape(N, N)
            t = x @ dz @ zi
            dx = rc - 0.5 * (t + t.T)
            if project and pres < 1e-6:  # A(dX) = b dtau - eta rp exactly: removes a residual floor
                err = (dtau * b - eta * rp) - a_flat @ dx.ravel()  # from rounding in X dZ Z^-1
                dx += ((aat_inv @ err) @ a_flat).reshape(N, N)
            dkappa = (r_kappa - kappa * dtau) / tau
            d2[0] = dx
            d2[1] = dz
            alpha = _psd_step(l2, l2t, d2, 1.0 / step_fraction)
            if dtau < 0.0:
                alpha = min(alpha, -tau / dtau)
            if dkappa < 0.0:
                alpha = min(alpha, -kappa / dkappa)
            alpha *= step_fraction
            if not alpha > 1e-10:
                raise _Stop("stalled", "step length vanished")
            x = x + alpha * dx
            z = z + alpha * dz
            y = y + alpha * dy
            tau += alpha * dtau
            kappa += alpha * dkappa
    except _Stop as stop:
        status, detail = stop.status, stop.detail
    return monitor.finish(status, detail, x, y, tau, it)


def _loop_rlt(c, st, max_iter, tol, tol_feas, tol_infeas, step_fraction, inaccurate_tol, project, history):
    """The embedding with the RLT rows <G_j, X> - s_j = 0, s >= 0 (a nonnegative block)."""
    a_flat, a_stack, b, aat_inv = st.a_flat, st.a_stack, st.b, st.aat_inv
    ug, vg = st.u, st.v
    m, nl = len(b), ug.shape[1]
    cflat = c.ravel()
    monitor = _Monitor(c, b, N + nl + 1.0, tol, tol_feas, tol_infeas, inaccurate_tol, max_iter, history)
    b_all = np.concatenate((b, np.zeros(nl)))
    diag_l = np.diag_indices(nl)

    def g_of(mat):  # <G_j, mat> = u_j^T mat v_j for symmetric mat
        return np.sum(ug * (mat @ vg), axis=0)

    def gt_of(wv):  # sum_j w_j G_j
        t = (ug * wv) @ vg.T
        return 0.5 * (t + t.T)

    x = _X0.copy()
    z = _EYE.copy()
    y = np.zeros(m)
    s_l = g_of(x)  # slacks of the RLT rows at X0 (all > 0)
    z_l = np.ones(nl)  # their dual slacks
    w = np.ones(nl)  # multipliers of the rows <G_j, X> - s_j = 0
    tau = kappa = 1.0
    l2 = np.empty((2, N, N))
    d2 = np.empty((2, N, N))
    # work arrays (allocated once: arrays this size would be mmap-ed afresh on every use)
    fg3 = np.empty((N, N, nl))
    fg3b = np.empty((N, N, nl))
    fg = fg3.reshape(N * N, nl)  # [vec F_Gj]
    schur = np.empty((m + nl, m + nl), order="F")
    buf = np.empty((nl, nl))

    status, detail = "max_iterations", ""
    it = 0
    try:
        for it in range(max_iter + 1):
            xf = x.ravel()
            ax = a_flat @ xf
            rd = (y @ a_flat).reshape(N, N) + z + gt_of(w)
            rp = ax - tau * b
            rp_l = g_of(x) - s_l
            rd_l = z_l - w
            dres_abs = math.sqrt(float(rd.ravel() @ rd.ravel()) + float(rd_l @ rd_l))
            rd -= tau * c
            rdf = rd.ravel()
            cx = float(cflat @ xf)
            by = float(b @ y)
            rg = kappa + cx - by
            final = monitor.check(it, x, y, tau, kappa, cx, by, float(rp @ rp) + float(rp_l @ rp_l), float(rdf @ rdf) + float(rd_l @ rd_l),
                                  dres_abs, math.sqrt(float(ax @ ax) + float(rp_l @ rp_l)), float(xf @ z.ravel()) + float(s_l @ z_l))
            if final is not None:
                status = final
                break
            mu, pres = monitor.mu, monitor.pres

            lx, lzi, zi, l2t = _hkm_scaling(x, z, l2)
            f = np.matmul(lzi, (a_stack @ lx).reshape(m, N, N)).reshape(m, N * N)
            c_t = lzi @ c @ lx
            rd_t = lzi @ rd @ lx
            # RLT rows in the same factored form: F_Gj = (ut_j vh_j^T + vt_j uh_j^T) / 2, with
            # ut = Lz^-1 u, vh = Lx^T v etc.; fg = [vec F_Gj] (289 x nl), a Khatri-Rao product.
            ut, vt = lzi @ ug, lzi @ vg
            uh, vh = lx.T @ ug, lx.T @ vg
            np.multiply(ut[:, None, :], vh[None, :, :], out=fg3)
            np.multiply(vt[:, None, :], uh[None, :, :], out=fg3b)
            fg3 += fg3b
            fg3 *= 0.5
            dl2 = s_l / z_l
            # <F_Gj, F_Gk> from Gram matrices: ut^T ut = U^T Z^-1 U, vh^T vh = V^T X V, ...
            schur[:m, :m] = f @ f.T
            m_ag = f @ fg
            schur[:m, m:] = m_ag
            schur[m:, :m] = m_ag.T
            gg = schur[m:, m:]
            np.multiply(ug.T @ zi @ ug, vg.T @ x @ vg, out=gg)
            np.multiply(vg.T @ zi @ vg, ug.T @ x @ ug, out=buf)
            gg += buf
            np.multiply(ut.T @ vt, vh.T @ uh, out=buf)
            gg += buf
            gg += buf.T
            gg *= 0.25
            gg[diag_l] += dl2
            lm = _schur_factor(schur)

            def g_tilde(t):  # <F_Gj, t> for a factored-space matrix t
                return t.ravel() @ fg

            a_c = np.concatenate((f @ c_t.ravel(), g_tilde(c_t)))
            f_rd = np.concatenate((f @ rd_t.ravel(), g_tilde(rd_t)))
            c_rd = float(c_t.ravel() @ rd_t.ravel())
            rp_all = np.concatenate((rp, rp_l))
            g2 = a_c - b_all
            pab = _potrs(lm, np.column_stack((a_c, b_all)), lower=1)[0]
            pa, pb = pab[:, 0], pab[:, 1]
            p_vec = pa + pb
            resid_c = c_t.ravel() - pa[:m] @ f - fg @ pa[m:]
            denom = -(float(resid_c @ resid_c) + float((pa[m:] * pa[m:]) @ dl2) + float(b_all @ pb) + kappa / tau)
            if not denom < 0.0:
                raise _Stop("numerical_error", "degenerate tau equation")

            def newton(eta, rc, rc_l, r_kappa, proj):
                # dX + sym(X dZ Z^-1) = rc, ds + (s/z) dz = rc_l, kappa dtau + tau dkappa = r_kappa
                r1 = -eta * (rp_all + f_rd)
                r1[:m] -= a_flat @ rc.ravel()
                r1[m:] += rc_l + eta * dl2 * rd_l - g_of(rc)
                r3 = -eta * (rg + c_rd) - float(cflat @ rc.ravel()) - r_kappa / tau
                q = _potrs(lm, r1, lower=1)[0]
                dtau = (r3 - float(g2 @ q)) / denom
                dy_all = q + dtau * p_vec
                dw = dy_all[m:]
                dz = dtau * c - eta * rd - (dy_all[:m] @ a_flat).reshape(N, N) - gt_of(dw)
                dz_l = dw - eta * rd_l
                ds_l = rc_l - dl2 * dz_l
                t = x @ dz @ zi
                dx = rc - 0.5 * (t + t.T)
                if proj and pres < 1e-6:
                    err = (dtau * b - eta * rp) - a_flat @ dx.ravel()
                    dx += ((aat_inv @ err) @ a_flat).reshape(N, N)
                    ds_l = g_of(dx) + eta * rp_l  # keep G(dX) - ds = -eta rp_l consistent
                return dx, dz, dy_all, ds_l, dz_l, dtau, (r_kappa - kappa * dtau) / tau

            def step(dx, dz, ds_l, dz_l, dtau, dkappa, cap):
                d2[0] = dx
                d2[1] = dz
                alpha = _psd_step(l2, l2t, d2, cap)
                for v, dv in ((s_l, ds_l), (z_l, dz_l)):
                    neg = dv < 0.0
                    if neg.any():
                        alpha = min(alpha, float(np.min(-v[neg] / dv[neg])))
                if dtau < 0.0:
                    alpha = min(alpha, -tau / dtau)
                if dkappa < 0.0:
                    alpha = min(alpha, -kappa / dkappa)
                return alpha

            aff = newton(1.0, -x, -s_l, -tau * kappa, False)
            alpha_aff = step(aff[0], aff[1], aff[3], aff[4], aff[5], aff[6], 1.0)
            sigma = (1.0 - alpha_aff) ** 3
            t = aff[0] @ aff[1] @ zi
            rc = (sigma * mu) * zi - x - 0.5 * (t + t.T)
            rcl = (sigma * mu - aff[3] * aff[4]) / z_l - s_l
            dx, dz, dy_all, ds_l, dz_l, dtau, dkappa = newton(1.0 - sigma, rc, rcl, sigma * mu - tau * kappa - aff[5] * aff[6], project)
            alpha = step_fraction * step(dx, dz, ds_l, dz_l, dtau, dkappa, 1.0 / step_fraction)
            if not alpha > 1e-10:
                raise _Stop("stalled", "step length vanished")
            x = x + alpha * dx
            z = z + alpha * dz
            y = y + alpha * dy_all[:m]
            w = w + alpha * dy_all[m:]
            s_l = s_l + alpha * ds_l
            z_l = z_l + alpha * dz_l
            tau += alpha * dtau
            kappa += alpha * dkappa
    except _Stop as stop:
        status, detail = stop.status, stop.detail
    return monitor.finish(status, detail, x, y, tau, it)


def solve_relaxation(cost: np.ndarray, constraints: str = "extended", rlt: bool = False, max_iter: int = 200,
                     tol: float = 1e-8, compiled: bool = True) -> SdpSolution:
    """Solve fglocal's SDP relaxation for one cost P (17x17, symmetrised here).

    Args:
        cost: P = M^T M / N as built in ``fglocal.initialization.sdp_initialize``.
        constraints: "extended" (29 equalities) or "paper" (14); a ``ConstraintSet`` works too.
        rlt: add the 180 RLT inequalities of ``SdpSettings(rlt=True)``.
        max_iter: interior-point iteration cap.
        tol: relative feasibility and duality-gap tolerance (Clarabel's defaults are 1e-8).
        compiled: the iteration in compiled code (without RLT rows; False: the numpy reference loop).

    Returns:
        an :class:`SdpSolution`; numerical trouble is reported in ``status``, never raised.
    """
    st = relaxation_structure(str(getattr(constraints, "value", constraints)), bool(rlt))
    return solve_sdp(cost, st, max_iter=max_iter, tol=tol, compiled=compiled)


class IpmSdp:
    """The relaxation for :func:`fglocal.initialization.sdp.sdp_initialize` with this solver:
    ``solve(cost) -> (X or None, status, seconds)``, like :class:`fglocal.initialization.sdp.CompiledSdp`."""

    def __init__(self, settings):
        start = time.perf_counter()
        self.settings = settings
        self.structure = relaxation_structure(str(getattr(self.settings.constraints, "value", self.settings.constraints)),
                                              bool(self.settings.rlt))
        self.compile_s = time.perf_counter() - start
        self.last: SdpSolution | None = None

    def solve(self, cost: np.ndarray) -> tuple[np.ndarray | None, str, float]:
        self.last = solve_sdp(cost, self.structure, max_iter=self.settings.max_iter, compiled=self.settings.compiled)
        return self.last.X, self.last.status, self.last.solve_s
