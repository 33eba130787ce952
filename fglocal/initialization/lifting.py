"""The paper's lifted system and its quadratic constraints (Sec. III-A and the appendix).

The lifted unknown follows the paper's order (docs/design.md)::

    Theta = [r11 r12 r13 r21 r22 r23 r31 r32 r33 | t1 t2 t3 | (R^T T)_1..3 | |T|^2]   (16)

and eq. (short z2) reads, per measurement, A[k] Theta = b[k] with
A[k] = [-2 vec(x y^T), -2 x, 2 y, 1] and b[k] = d^2 - |x|^2 - |y|^2.
We homogenise with x = [Theta; +1] (the paper writes -1; the relaxation is the same up to the
sign of the last row and column) and X = x x^T, so <Q, X> = 0 encodes each quadratic constraint.
Both solvers of the relaxation read these (:mod:`fglocal.initialization.sdp` with cvxpy, and
:mod:`fglocal.initialization.sdp_ipm`), so neither imports the other's module for them.
"""

from __future__ import annotations

import enum

import numpy as np

DIM = 17  # 16 lifted unknowns + the homogeneous coordinate
ONE = 16  # index of the homogeneous coordinate


def _r(i: int, j: int) -> int:
    return 3 * i + j


def _t(i: int) -> int:
    return 9 + i


def _u(i: int) -> int:  # (R^T T)_i
    return 12 + i


_S = 15  # |T|^2


class ConstraintSet(str, enum.Enum):
    """Which valid equalities the relaxation imposes on X."""

    PAPER = "paper"  #: the 10 of the appendix plus the 4 redundant ones (C1-C14)
    EXTENDED = "extended"  #: PAPER plus R R^T = I, T = R (R^T T) and det R = +1 as cross products


def lifted_system(ref_n: np.ndarray, local_n: np.ndarray, range_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (N, 16) and b (N,) of eq. (short z2) on normalised coordinates."""
    x, y = np.asarray(ref_n), np.asarray(local_n)
    n = len(range_n)
    a = np.empty((n, 16))
    a[:, 0:9] = -2.0 * (x[:, :, None] * y[:, None, :]).reshape(n, 9)  # r_ij multiplies -2 x_i y_j
    a[:, 9:12] = -2.0 * x
    a[:, 12:15] = 2.0 * y
    a[:, 15] = 1.0
    b = np.asarray(range_n) ** 2 - np.sum(x**2, axis=1) - np.sum(y**2, axis=1)
    return a, b


def theta_from_pose(world_R_local: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The lifted 16-vector of a transform (used by tests and for warm starts)."""
    return np.concatenate([world_R_local.ravel(), t, world_R_local.T @ t, [t @ t]])


def _quadratic_form(terms: list[tuple[float, int, int]]) -> np.ndarray:
    """Symmetric Q with x^T Q x = sum(coef * x_i * x_j) over ``terms`` (use ONE for linear/constant)."""
    q = np.zeros((DIM, DIM))
    for coef, i, j in terms:
        q[i, j] += coef / 2.0
        q[j, i] += coef / 2.0
    return q


def _dot(a: list[int], b: list[int]) -> list[tuple[float, int, int]]:
    return [(1.0, i, j) for i, j in zip(a, b)]


def constraint_matrices(constraints: ConstraintSet = ConstraintSet.PAPER) -> list[np.ndarray]:
    """The Q_i of <Q_i, X> = 0 (constants folded into Q[ONE, ONE]); paper appendix, C1 to C14 first."""
    row = [[_r(i, j) for j in range(3)] for i in range(3)]
    col = [[_r(i, j) for i in range(3)] for j in range(3)]
    t = [_t(i) for i in range(3)]
    u = [_u(i) for i in range(3)]
    unit = [(-1.0, ONE, ONE)]
    paper = [
        _dot(row[0], row[0]) + unit,  # C1
        _dot(row[1], row[1]) + unit,  # C2
        _dot(row[2], row[2]) + unit,  # C3
        _dot(col[0], col[0]) + unit,  # C4
        _dot(col[1], col[1]) + unit,  # C5
        _dot(col[0], col[1]),  # C6
        _dot(col[0], t) + [(-1.0, u[0], ONE)],  # C7: (R^T T)_1
        _dot(col[1], t) + [(-1.0, u[1], ONE)],  # C8
        _dot(t, t) + [(-1.0, _S, ONE)],  # C9: |T|^2
        _dot(u, u) + [(-1.0, _S, ONE)],  # C10: |R^T T|^2 = |T|^2
        _dot(col[2], col[2]) + unit,  # C11 (redundant)
        _dot(col[0], col[2]),  # C12
        _dot(col[1], col[2]),  # C13
        _dot(col[2], t) + [(-1.0, u[2], ONE)],  # C14
    ]
    forms = list(paper)
    if constraints == ConstraintSet.EXTENDED:
        forms += [_dot(row[a], row[b]) for a, b in ((0, 1), (0, 2), (1, 2))]  # R R^T = I
        forms += [_dot(row[i], u) + [(-1.0, t[i], ONE)] for i in range(3)]  # T = R (R^T T)
        for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):  # det R = +1: col_a x col_b = col_c
            for k in range(3):
                k1, k2 = (k + 1) % 3, (k + 2) % 3
                forms.append([(1.0, col[a][k1], col[b][k2]), (-1.0, col[a][k2], col[b][k1]), (-1.0, col[c][k], ONE)])
    return [_quadratic_form(f) for f in forms]


def _rlt_pairs() -> list[tuple[int, int]]:
    return [(a, b) for a in range(9) for b in range(a, 9)]
