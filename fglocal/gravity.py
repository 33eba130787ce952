"""Gravity-aligned frames (4 DOF): world_R_local = Rz(yaw), only the yaw and T are unknown.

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
(the T-given-R solve of :mod:`fglocal.hypotheses`, 4 unknowns), so the lifted cost with |T|^2
freed is a smooth periodic function f(psi) of one variable. A 0.5 deg grid of f (one batched
4x4 solve per grid point) followed by a bounded Brent refinement of every grid minimum gives the
global minimum of that lifted cost for certain (no relaxation gap to worry about, nothing to
round), plus every other local minimum as a further start. With a range bias b the same solve
gains one column: |q + T|^2 = (d - b)^2 is linear in (T, |T|^2 - b^2, b).

Refinement parameterises the pose as a 4-vector [psi rad, T m] (a ``gtsam`` Vector variable, so
LM's retraction is plain addition) with the custom range factors below; it is exactly 4-DOF, not
a Pose3 pinned by a tight roll/pitch prior (which stays 6-DOF, makes the information matrix
ill-conditioned by the prior's weight, and leaks a little roll/pitch into the estimate).

Measurements: 4 ranges generically fix the 4 unknowns up to finitely many solutions; 5 give a
unique one (for each psi, 4 of the ranges fix T up to finitely many choices, and each further
range is one more condition on the single psi). See tests/test_gravity_aligned.py.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Degrees of freedom of a gravity-aligned transform (yaw, T).
YAW_DOF = 4
#: Fewest measurements that generically determine (yaw, T) uniquely.
MIN_UNIQUE_MEASUREMENTS_4DOF = 5
#: Fewest that can be solved at all (4 give finitely many exact solutions).
MIN_SOLVABLE_MEASUREMENTS_4DOF = 4

#: Below this distance [m] the range direction is undefined; the Jacobian is set to zero there.
_MIN_DISTANCE_M = 1e-12


def rz(psi: float) -> np.ndarray:
    """Rotation by ``psi`` [rad] about the vertical (world z)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rz_batch(psi: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations about z for a (K,) array of yaws [rad]."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.zeros((len(psi), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1], out[:, 2, 2] = c, -s, s, c, 1.0
    return out


def drz(psi: float) -> np.ndarray:
    """d Rz / d psi."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def yaw_of(rotation: np.ndarray) -> float:
    """The yaw of the rotation about z closest to ``rotation`` (Frobenius) [rad]."""
    r = np.asarray(rotation)
    return float(np.arctan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1]))


def wrap_angle(psi: float) -> float:
    """``psi`` wrapped to (-pi, pi]."""
    return float(np.arctan2(np.sin(psi), np.cos(psi)))


def is_gravity_aligned(rotation: np.ndarray, tol: float = 1e-9) -> bool:
    """True when ``rotation`` maps the vertical to itself (a rotation about z)."""
    return bool(abs(np.asarray(rotation)[2, 2] - 1.0) <= tol)


def yaw_errors_and_jacobian(params: np.ndarray, ref: np.ndarray, local: np.ndarray, range_m: np.ndarray, bias_m: float = 0.0, want_jacobian: bool = True):
    """Range errors e = |Rz(psi) l + T - x| + b - d (N,) and de/d[psi, T] (N, 4).

    ``params`` = [psi rad, T m (3)]; de/dpsi = u^T dRz l, de/dT = u^T with u the unit direction.
    """
    psi, t = float(params[0]), np.asarray(params[1:4], dtype=float)
    rot = rz(psi)
    diff = local @ rot.T + t - ref
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    error = dist + bias_m - range_m
    if not want_jacobian:
        return error, None
    unit = diff / np.maximum(dist, _MIN_DISTANCE_M)[:, None]
    unit[dist < _MIN_DISTANCE_M] = 0.0
    jacobian = np.empty((len(error), 4))
    jacobian[:, 0] = np.einsum("ij,ij->i", unit, local @ drz(psi).T)
    jacobian[:, 1:] = unit
    return error, jacobian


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


def covariance_yaw_to_pose(world_R_local: np.ndarray, covariance_4: np.ndarray) -> np.ndarray:
    """Covariance of [psi, T (world)] -> gtsam's 6x6 right-tangent covariance of world_T_local.

    Rz(psi + dpsi) = Rz(psi) Exp(e_z dpsi) and T + dT = T + R (R^T dT): omega = e_z dpsi,
    v = R^T dT. Roll and pitch rows and columns are zero (they are not estimated).
    """
    jac = np.zeros((6, 4))
    jac[2, 0] = 1.0
    jac[3:, 1:] = np.asarray(world_R_local).T
    return jac @ covariance_4 @ jac.T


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
