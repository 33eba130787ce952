"""The gravity-aligned (4-DOF) model's initializer: an exact lifted yaw search and a small SDP.

An INS frame's roll and pitch are observable from gravity, so the agent's local frame shares the
world's vertical: p_world = Rz(psi) p_local + T with 4 unknowns (psi, T).

Lifted system (paper eq. short z2 with R = Rz(psi), c = cos psi, s = sin psi, x the reference,
y the agent's INS point):

    d^2 - |x|^2 - |y|^2 = -2 x^T R y - 2 x^T T + 2 y^T R^T T + |T|^2
                        = -2 c (x1 y1 + x2 y2) - 2 s (x2 y1 - x1 y2) - 2 x3 y3
                          - 2 x1 T1 - 2 x2 T2 + 2 (y3 - x3) T3
                          + 2 y1 (c T1 + s T2) + 2 y2 (-s T1 + c T2) + |T|^2,

linear in the 8 unknowns (c, s, T1, T2, T3, c T1 + s T2, -s T1 + c T2, |T|^2) subject to
c^2 + s^2 = 1 and the bilinear links. Instead of a relaxation we solve it *exactly* in the one
remaining nonlinear unknown: for a fixed psi, |R y + T - x|^2 = d^2 is linear in (T, |T|^2)
(the T-given-R solve of :mod:`fglocal.initialization.starts`, 4 unknowns), so the lifted cost with |T|^2
freed is a smooth periodic function f(psi) of one variable. A 0.5 deg grid of f (one batched
4x4 solve per grid point) followed by a bounded Brent refinement of every grid minimum gives the
global minimum of that lifted cost for certain (no relaxation gap to worry about, nothing to
round), plus every other local minimum as a further start. With a range bias b the same solve
gains one column: |q + T|^2 = (d - b)^2 is linear in (T, |T|^2 - b^2, b). With a range scale
error k as well, |q + T|^2 = u (d - b)^2 with u = 1 / (1 + k)^2 is linear in
(T, |T|^2 - u b^2, u, v = u b): 2 q.T + S - u d^2 + 2 v d = -|q|^2 (without the bias, v = 0).
The same search serves the planar model (:mod:`fglocal.models.planar`): T_z = 0 is known, so only
(T_x, T_y) are unknown and the height difference stays in |q|^2.

The model itself (parameterisation, counts, starts) is :mod:`fglocal.models.gravity_aligned`.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.so3 import rz_batch, wrap_angle


class YawMinimum(NamedTuple):
    """A local minimum of the lifted cost over the yaw: yaw [rad], T (3,), bias, scale k, lifted cost
    (T and the bias in the units of the inputs)."""

    psi: float
    translation: np.ndarray
    bias: float
    scale: float
    cost: float


def lifted_given_yaw(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, psi: np.ndarray, weights: np.ndarray | None = None,
                     calibration: RangeCalibration = RangeCalibration(), dims: int = 3, with_norm: bool = False):
    """The lifted T-given-yaw solve with any range calibration, for a batch of yaws.

    Rows (q = Rz l - x; ``dims`` = 3 frees T, 2 frees only (T_x, T_y) with T_z = 0):
        none:          2 q.T + S          = d^2 - |q|^2
        bias:          2 q.T + S + 2 d b  = d^2 - |q|^2
        scale:         2 q.T + S - u d^2  = -|q|^2
        scale + bias:  2 q.T + S - u d^2 + 2 v d = -|q|^2,    u = 1 / (1 + k)^2, v = u b
    ``ref``, ``local``, ``ranges`` are (N, 3), (N, 3), (N,) or batched (K, N, ...) alike; ``psi``
    (K,). Returns (T (K, 3), bias (K,), scale (K,), lifted cost (K,) = sum w r^2); a scale whose
    u is not positive, or whose 1 + k is not physical, comes back as 0 (the start carries no scale).
    ``with_norm``: also |T|^2 (K,) as S implies it (S + b^2 with a bias, S + u b^2 with both).
    """
    psi = np.atleast_1d(np.asarray(psi, dtype=float))
    rot = rz_batch(psi)
    if np.ndim(ref) == 2:
        q = np.einsum("kij,nj->kni", rot, local) - ref[None]
        d = np.broadcast_to(ranges, (len(psi), len(ranges)))
    else:
        q = np.einsum("kij,knj->kni", rot, local) - ref
        d = ranges
    w = np.ones(d.shape) if weights is None else np.broadcast_to(weights, d.shape)
    cols = [2.0 * q[..., :dims], np.ones(q.shape[:2] + (1,))]
    rhs = -np.sum(q**2, axis=2)
    if calibration.scale:
        cols.append(-(d**2)[..., None])
    else:
        rhs = rhs + d**2
    if calibration.bias:
        cols.append(2.0 * d[..., None])
    a = np.concatenate(cols, axis=2)
    normal = np.einsum("kni,kn,knj->kij", a, w, a) + 1e-12 * np.eye(a.shape[2])
    solution = np.linalg.solve(normal, np.einsum("kni,kn,kn->ki", a, w, rhs)[..., None])[..., 0]
    residual = np.einsum("kni,ki->kn", a, solution) - rhs
    cost = np.einsum("kn,kn->k", w, residual**2)
    translation = np.zeros((len(psi), 3))
    translation[:, :dims] = solution[:, :dims]
    column = dims + 1
    scale, bias = np.zeros(len(psi)), np.zeros(len(psi))
    if calibration.scale:
        u = solution[:, column]
        positive = u > 1e-12
        scale = np.where(positive, 1.0 / np.sqrt(np.where(positive, u, 1.0)) - 1.0, 0.0)
        if calibration.bias:
            bias = np.where(positive, solution[:, column + 1] / np.where(positive, u, 1.0), 0.0)
        physical = np.array([calibration.is_physical(k) for k in scale])
        scale, bias = np.where(physical, scale, 0.0), np.where(physical, bias, 0.0)
    elif calibration.bias:
        bias = solution[:, column]
    if not with_norm:
        return translation, bias, scale, cost
    u_of = 1.0 / (1.0 + scale) ** 2 if calibration.scale else np.ones(len(psi))
    return translation, bias, scale, cost, solution[:, dims] + u_of * bias**2


def level_starts(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, psi: np.ndarray, weights: np.ndarray | None = None,
                 calibration: RangeCalibration = RangeCalibration()):
    """T with both signs of T_z for each yaw ``psi`` (K,), for both trajectories level (centred
    heights 0): the rows' T_z column 2 q_z vanishes, so the 3-D solve has no T_z (it returns 0,
    a stationary point of the range cost, not a minimum); T_z enters only through |T|^2, and the
    horizontal solve's S gives T_z^2 = |T|^2 - T_x^2 - T_y^2, the agent above and below the
    reference's plane (a mirror pair). Returns (T (2K, 3), bias (2K,), scale (2K,), psi (2K,))."""
    t, b, k, _, norm2 = lifted_given_yaw(ref, local, ranges, psi, weights, calibration, dims=2, with_norm=True)
    height = np.sqrt(np.maximum(norm2 - np.sum(t[:, :2] ** 2, axis=1), 0.0))
    up, down = t.copy(), t.copy()
    up[:, 2], down[:, 2] = height, -height
    return np.concatenate([up, down]), np.concatenate([b, b]), np.concatenate([k, k]), np.concatenate([psi, psi])


def yaw_minima(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, weights: np.ndarray | None = None,
               calibration: RangeCalibration = RangeCalibration(), dims: int = 3, grid: int = 720) -> list[YawMinimum]:
    """Every local minimum of the lifted cost f(psi) of :func:`lifted_given_yaw`, best first.

    Grid of ``grid`` yaws over the circle, then a bounded Brent refinement of each grid minimum
    (the grid spacing brackets it). Works in whatever units the inputs are (normalised here).
    """
    from scipy.optimize import minimize_scalar

    psi = np.linspace(-np.pi, np.pi, grid, endpoint=False)
    cost = lifted_given_yaw(ref, local, ranges, psi, weights, calibration, dims)[3]
    is_min = (cost <= np.roll(cost, 1)) & (cost <= np.roll(cost, -1))
    step = 2.0 * np.pi / grid
    minima = []
    for k in np.flatnonzero(is_min):
        f = lambda p: float(lifted_given_yaw(ref, local, ranges, np.array([p]), weights, calibration, dims)[3][0])  # noqa: E731
        best = minimize_scalar(f, bounds=(psi[k] - step, psi[k] + step), method="bounded", options={"xatol": 1e-12})
        p = wrap_angle(best.x if best.fun <= cost[k] else psi[k])
        t, b, scale, c = lifted_given_yaw(ref, local, ranges, np.array([p]), weights, calibration, dims)
        minima.append(YawMinimum(p, t[0], float(b[0]), float(scale[0]), float(c[0])))
    minima.sort(key=lambda m: m.cost)
    return minima


def translation_given_yaw(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, psi: np.ndarray, weights: np.ndarray | None = None, with_bias: bool = False):
    """Lifted T-given-R solve for a batch of yaws: 2 q.T + S (+ 2 d b) = d^2 - |q|^2, q = Rz l - x.

    S stands for |T|^2 (or |T|^2 - b^2 with a bias) and is freed, which makes the solve linear.
    ``ref``, ``local``, ``ranges`` are (N, 3), (N, 3), (N,) or batched (K, N, ...) alike; ``psi``
    is (K,). Returns (T (K, 3), bias (K,) or zeros, lifted cost (K,) = sum w r^2).
    """
    psi = np.atleast_1d(np.asarray(psi, dtype=float))
    rot = rz_batch(psi)
    if np.ndim(ref) == 2:
        q = np.einsum("kij,nj->kni", rot, local) - ref[None]
        d = np.broadcast_to(ranges, (len(psi), len(ranges)))
    else:
        q = np.einsum("kij,knj->kni", rot, local) - ref
        d = ranges
    w = np.ones(d.shape) if weights is None else np.broadcast_to(weights, d.shape)
    cols = [2.0 * q, np.ones(q.shape[:2] + (1,))]
    if with_bias:
        cols.append(2.0 * d[..., None])
    a = np.concatenate(cols, axis=2)
    b = d**2 - np.sum(q**2, axis=2)
    normal = np.einsum("kni,kn,knj->kij", a, w, a) + 1e-12 * np.eye(a.shape[2])
    solution = np.linalg.solve(normal, np.einsum("kni,kn,kn->ki", a, w, b)[..., None])[..., 0]
    residual = np.einsum("kni,ki->kn", a, solution) - b
    cost = np.einsum("kn,kn->k", w, residual**2)
    bias = solution[:, 4] if with_bias else np.zeros(len(psi))
    return solution[:, :3], bias, cost


def lifted_yaw_minima(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, weights: np.ndarray | None = None, with_bias: bool = False, grid: int = 720):
    """Every local minimum of the lifted cost f(psi), best first, as (psi, T, bias, cost).

    Grid of ``grid`` yaws over the circle, then a bounded Brent refinement of each grid minimum
    (the grid spacing brackets it). Works in whatever units the inputs are (normalised here).
    """
    from scipy.optimize import minimize_scalar

    psi = np.linspace(-np.pi, np.pi, grid, endpoint=False)
    _, _, cost = translation_given_yaw(ref, local, ranges, psi, weights, with_bias)
    is_min = (cost <= np.roll(cost, 1)) & (cost <= np.roll(cost, -1))
    step = 2.0 * np.pi / grid
    minima = []
    for k in np.flatnonzero(is_min):
        f = lambda p: float(translation_given_yaw(ref, local, ranges, np.array([p]), weights, with_bias)[2][0])  # noqa: E731
        best = minimize_scalar(f, bounds=(psi[k] - step, psi[k] + step), method="bounded", options={"xatol": 1e-12})
        p = wrap_angle(best.x if best.fun <= cost[k] else psi[k])
        t, b, c = translation_given_yaw(ref, local, ranges, np.array([p]), weights, with_bias)
        minima.append((p, t[0], float(b[0]), float(c[0])))
    minima.sort(key=lambda m: m[3])
    return minima


def lifted_yaw_rows(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (N, 8), b (N,) of the 4-DOF lifted system in z = [c, s, T1, T2, T3, u1, u2, |T|^2]
    (u = the first two entries of Rz^T T), the x3 y3 term moved to the left."""
    x, y = ref, local
    a = np.column_stack([
        -2 * (x[:, 0] * y[:, 0] + x[:, 1] * y[:, 1]), -2 * (x[:, 1] * y[:, 0] - x[:, 0] * y[:, 1]),
        -2 * x[:, 0], -2 * x[:, 1], 2 * (y[:, 2] - x[:, 2]), 2 * y[:, 0], 2 * y[:, 1], np.ones(len(x)),
    ])
    b = ranges**2 - np.sum(x**2, axis=1) - np.sum(y**2, axis=1) + 2 * x[:, 2] * y[:, 2]
    return a, b


@lru_cache(maxsize=1)
def _compiled_yaw_sdp():
    """The 9x9 relaxation, compiled once (DPP): X = [z; 1][z; 1]^T PSD with c^2 + s^2 = 1,
    u = Rz^T T, T = Rz u (redundant), |T|^2 = S = u1^2 + u2^2 + T3^2."""
    import cvxpy as cp

    c, s, t1, t2, t3, u1, u2, big_s, one = range(9)
    cost = cp.Parameter((9, 9), symmetric=True)
    x = cp.Variable((9, 9), PSD=True)
    cons = [x[one, one] == 1, x[c, c] + x[s, s] == 1,
            x[c, t1] + x[s, t2] == x[u1, one], -x[s, t1] + x[c, t2] == x[u2, one],
            x[c, u1] - x[s, u2] == x[t1, one], x[s, u1] + x[c, u2] == x[t2, one],
            x[t1, t1] + x[t2, t2] + x[t3, t3] == x[big_s, one], x[u1, u1] + x[u2, u2] + x[t3, t3] == x[big_s, one]]
    problem = cp.Problem(cp.Minimize(cp.trace(cost @ x)), cons)
    cost.value = np.eye(9)
    problem.get_problem_data(cp.CLARABEL)
    return problem, cost, x


def sdp_yaw(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, weights: np.ndarray | None = None) -> tuple[float | None, float]:
    """Yaw [rad] from the small SDP relaxation (leading eigenvector, psi = atan2(s, c)) and its
    eigenvalue ratio; (None, 0) when Clarabel fails. Unlike :func:`lifted_yaw_minima` it keeps
    S = |T|^2, which makes it a slightly better start at low SNR (scripts/bench_yaw_init.py)."""
    import cvxpy as cp

    problem, cost, x = _compiled_yaw_sdp()
    a, b = lifted_yaw_rows(ref, local, ranges)
    if weights is not None:
        a, b = a * np.sqrt(weights)[:, None], b * np.sqrt(weights)
    m = np.hstack([a, -b[:, None]])
    cost.value = m.T @ m / len(b)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        return None, 0.0
    if x.value is None or problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return None, 0.0
    w, v = np.linalg.eigh((x.value + x.value.T) / 2.0)
    lead = v[:, -1]
    return float(np.arctan2(lead[1], lead[0]) if lead[8] >= 0 else np.arctan2(-lead[1], -lead[0])), float(w[-1] / max(w[-2], 1e-300))
