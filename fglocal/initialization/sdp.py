"""Initial values for (R, T): the paper's SDP relaxation (Sec. III-A), its rank-1 rounding and
Procrustes projection (Sec. III-B), and the plain linear least squares for N >= 16.

Everything here runs on centred, scaled coordinates (:mod:`fglocal.core.normalization`).

The lifted unknown follows the paper's order (docs/design.md)::

    Theta = [r11 r12 r13 r21 r22 r23 r31 r32 r33 | t1 t2 t3 | (R^T T)_1..3 | |T|^2]   (16)

and the lifted system and its constraints (the paper's appendix) are :mod:`fglocal.initialization.lifting`.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from functools import lru_cache

import numpy as np

from fglocal.core.checks import require_problem
from fglocal.core.normalization import Normalization
from fglocal.core.options import SdpSolver
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import project_to_so3
from fglocal.errors import ProblemError, SolverError
from fglocal.initialization.lifting import DIM, ONE, ConstraintSet, _rlt_pairs, constraint_matrices, lifted_system


@dataclasses.dataclass(frozen=True)
class SdpSettings:
    """How the relaxation is built and solved.

    Attributes:
        constraints: which valid equalities to impose (see :class:`ConstraintSet`).
        rlt: add reformulation-linearisation bounds from -1 <= r_ij <= 1 (paper Sec. III-A).
        max_iter: the solver's iteration cap.
        solver: "ipm" (fglocal's structure-exploiting interior-point method,
            :mod:`fglocal.initialization.sdp_ipm`; cvxpy + Clarabel takes over when it does not
            report a solution) or "cvxpy" (cvxpy + Clarabel, compiled once: the reference).
        compiled: the interior-point method's iteration in numba (without RLT rows,
            :mod:`fglocal.initialization.sdp_kernel`); False: its numpy loop, the reference.
    """

    constraints: ConstraintSet = ConstraintSet.EXTENDED
    rlt: bool = False
    max_iter: int = 200
    solver: SdpSolver | str = SdpSolver.IPM  # a name is stored as the member
    compiled: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "solver", SdpSolver.parse(self.solver, "SDP solver"))




class CompiledSdp:
    """The relaxation of paper eq. (SDP) without the rank constraint, compiled once (DPP).

    ``min <P, X>  s.t.  <Q_i, X> = 0,  X[17,17] = 1,  X PSD``; only P changes between solves, so
    cvxpy canonicalises the problem once and each solve just refills the parameter.
    """

    def __init__(self, settings: SdpSettings):
        import cvxpy as cp

        start = time.perf_counter()  # after the import: compile_s is the canonicalisation alone
        self.settings = settings
        self.cost = cp.Parameter((DIM, DIM), symmetric=True, name="P")
        self.X = cp.Variable((DIM, DIM), PSD=True, name="X")
        qs = constraint_matrices(settings.constraints)
        q_stack = np.stack([q.ravel() for q in qs])  # <Q, X> = vec(Q) . vec(X)
        vec_x = cp.reshape(self.X, (DIM * DIM,), order="C")
        cons = [q_stack @ vec_x == 0, self.X[ONE, ONE] == 1]
        if settings.rlt:
            pairs = _rlt_pairs()
            xab = cp.hstack([self.X[a, b] for a, b in pairs])
            xa = cp.hstack([self.X[a, ONE] for a, _ in pairs])
            xb = cp.hstack([self.X[b, ONE] for _, b in pairs])
            cons += [xab - xa - xb + 1 >= 0, xab + xa + xb + 1 >= 0, -xab + xb - xa + 1 >= 0, -xab - xb + xa + 1 >= 0]
        self.problem = cp.Problem(cp.Minimize(cp.trace(self.cost @ self.X)), cons)
        if not self.problem.is_dcp(dpp=True):  # type: ignore[call-arg]  # construction invariant, not user input
            raise SolverError("the SDP relaxation is not DPP-compliant (a bug in fglocal)")
        # Canonicalise now so that the first real solve costs what every later one does.
        self.cost.value = np.eye(DIM)
        self.problem.get_problem_data(cp.CLARABEL)
        self._warm = False
        self.compile_s = time.perf_counter() - start

    def solve(self, cost: np.ndarray) -> tuple[np.ndarray | None, str, float]:
        """Solve for one cost matrix P; returns (X or None, cvxpy status, solve seconds)."""
        import cvxpy as cp

        self.cost.value = (cost + cost.T) / 2.0
        start = time.perf_counter()
        try:
            self.problem.solve(solver=cp.CLARABEL, max_iter=self.settings.max_iter, ignore_dpp=False)
            status = self.problem.status
        except cp.error.SolverError as exc:  # Clarabel raised (numerical failure)
            status = f"solver_error: {exc}".splitlines()[0]
        elapsed = time.perf_counter() - start
        value = self.X.value if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) else None
        return value, status, elapsed


@lru_cache(maxsize=8)
def compiled_sdp(settings: SdpSettings = SdpSettings()):
    """The process-wide relaxation for ``settings`` (built on first use): cvxpy + Clarabel compiled
    once (``solver="cvxpy"``), or the interior-point method with its cached structure."""
    if settings.solver == "cvxpy":
        return CompiledSdp(settings)
    from fglocal.initialization.sdp_ipm import IpmSdp

    return IpmSdp(settings)


def solve_relaxation_matrix(cost: np.ndarray, settings: SdpSettings) -> tuple[np.ndarray | None, str, float, float, str]:
    """Solve the relaxation for ``cost`` with ``settings``: (X or None, status, solve seconds,
    compile seconds of this call, the solver that answered). The interior-point method hands over
    to cvxpy + Clarabel when it reports no solution (its status is then in the answer's name)."""
    misses = compiled_sdp.cache_info().misses
    sdp = compiled_sdp(settings)  # built on first use, then a cache hit
    compile_s = sdp.compile_s if compiled_sdp.cache_info().misses > misses else 0.0
    x, status, solve_s = sdp.solve(cost)
    if x is None and settings.solver == "ipm":
        reference = dataclasses.replace(settings, solver="cvxpy")
        x, fallback_status, fallback_s = compiled_sdp(reference).solve(cost)
        return x, fallback_status, solve_s + fallback_s, compile_s, f"cvxpy (ipm: {status})"
    return x, status, solve_s, compile_s, settings.solver


@dataclasses.dataclass(frozen=True)
class SdpDiagnostics:
    """What the relaxation reported.

    Attributes:
        status: cvxpy's status string ("optimal", "optimal_inaccurate", "infeasible", ...).
        eigenvalues: the three largest eigenvalues of X, descending.
        eigenvalue_ratio: lambda_1 / lambda_2; large means X is close to rank 1 (tight).
        objective: <P, X> on normalised coordinates (mean squared lifted residual).
        rotation_singular_values: singular values of the 3x3 block before Procrustes (1 if tight).
        compile_s: seconds this call spent building the relaxation (cvxpy: canonicalising it, not
            counting the import of cvxpy; only the first call per process and settings pays;
            later calls hit the cache and report 0).
        solve_s: seconds in this solve.
        solver: the solver that answered ("ipm", "cvxpy", or "cvxpy (ipm: <status>)" when the
            interior-point method handed over).
    """

    status: str
    eigenvalues: tuple[float, ...]
    eigenvalue_ratio: float
    objective: float
    rotation_singular_values: tuple[float, float, float]
    compile_s: float
    solve_s: float
    solver: str = "cvxpy"


@dataclasses.dataclass(frozen=True)
class InitialEstimate:
    """An initial transform ``p_world = R p_local + T``.

    Attributes:
        world_R_local: 3x3 rotation.
        world_t_local: translation [m].
        method: "sdp", "linear" or "given".
        sdp: SDP diagnostics (None unless method is "sdp").
        procrustes_s: seconds spent in rank-1 rounding and Procrustes projection.
        alternatives: further roundings the SDP solution offers, as (name, R, T) with T [m]: the
            homogeneous column X[:, 17] and the next eigenvectors, each Procrustes-projected.
            Multi-hypothesis initialization (:mod:`fglocal.initialization.starts`) starts from them too.
    """

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    method: str
    sdp: SdpDiagnostics | None = None
    procrustes_s: float = 0.0
    alternatives: tuple = ()

    @property
    def world_T_local(self):
        """The estimate as a ``gtsam.Pose3``."""
        import gtsam

        return gtsam.Pose3(gtsam.Rot3(self.world_R_local), np.asarray(self.world_t_local, dtype=float))

    @classmethod
    def from_pose(cls, world_T_local, method: str = "given") -> InitialEstimate:
        """An estimate from a ``gtsam.Pose3`` (a caller's own initial value)."""
        return cls(world_T_local.rotation().matrix(), np.asarray(world_T_local.translation(), dtype=float), method)


def _normalized_system(problem: RangeProblem, norm: Normalization):
    return lifted_system(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m)


#: Rows of the lifted system built at once (bounds the memory on huge problems).
LIFTED_CHUNK_ROWS = 65536


def lifted_blocks(problem: RangeProblem, norm: Normalization, weighted: bool = True):
    """Yield M = [A, -b] (rows weighted by sigma_min / sigma_k when sigma is given) chunk by chunk,
    so that A Theta - b = M [Theta; 1] (paper eq. short z2) without holding all N rows at once."""
    n = problem.num_measurements
    for lo in range(0, n, LIFTED_CHUNK_ROWS):
        rows = slice(lo, min(lo + LIFTED_CHUNK_ROWS, n))
        a, b = lifted_system(norm.world(problem.ref_position_m[rows]), norm.local(problem.local_position_m[rows]), problem.range_m[rows] / norm.scale_m)
        if weighted and problem.sigma_m is not None:  # weight each lifted equation by 1 / sigma (relative)
            w = problem.sigma_m.min() / problem.sigma_m[rows]
            a, b = a * w[:, None], b * w
        yield np.hstack([a, -b[:, None]])


def lifted_cost(problem: RangeProblem, norm: Normalization) -> np.ndarray:
    """The paper's P = [A b]^T [A b] / N (17 x 17) in normalised units, accumulated chunk by chunk."""
    cost = np.zeros((DIM, DIM))
    for m in lifted_blocks(problem, norm):
        cost += m.T @ m
    return cost / problem.num_measurements


def _round_theta(theta: np.ndarray, norm: Normalization) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    raw_r = theta[:9].reshape(3, 3)
    world_R_local = project_to_so3(raw_r)  # paper Sec. III-B
    return world_R_local, norm.translation_from_normalized(world_R_local, theta[9:12]), np.linalg.svd(raw_r, compute_uv=False)


def sdp_initialize(problem: RangeProblem, settings: SdpSettings = SdpSettings(), norm: Normalization | None = None, warn: bool = True) -> InitialEstimate:
    """Paper Sec. III-A/B: solve the relaxation, take its rank-1 part, project R onto SO(3).

    Raises:
        SolverError: Clarabel failed or reported the problem infeasible.
        InputError: ``problem`` is not a RangeProblem.
    """
    require_problem(problem, "sdp_initialize")
    norm = norm or Normalization.for_problem(problem)
    cost = lifted_cost(problem, norm)
    x, status, solve_s, compile_s, solver = solve_relaxation_matrix(cost, settings)
    if x is None:
        raise SolverError(f"agent {problem.agent!r}: SDP relaxation failed (status {status}); try --init linear (N >= 16) or check the input")
    if status != "optimal" and warn:  # the status is in the result's diagnostics either way
        warnings.warn(f"agent {problem.agent!r}: SDP status {status}; the initial value may be poor", stacklevel=2)
    start = time.perf_counter()
    eigval, eigvec = np.linalg.eigh((x + x.T) / 2.0)
    eigval, eigvec = eigval[::-1], eigvec[:, ::-1]
    lead = eigvec[:, 0] * np.sqrt(max(eigval[0], 0.0))
    if abs(lead[ONE]) < 1e-9:
        raise SolverError(f"agent {problem.agent!r}: SDP solution has no usable rank-1 part (homogeneous entry 0)")
    theta = lead[:16] / lead[ONE]  # dehomogenise the rank-1 part
    world_R_local, world_t_local, singular = _round_theta(theta, norm)
    alternatives = [("sdp_column", *_round_theta(x[:16, ONE] / max(x[ONE, ONE], 1e-12), norm)[:2])]
    for k in (1, 2):  # the next eigenvectors, when they carry a homogeneous part
        if abs(eigvec[ONE, k]) > 1e-6:
            alternatives.append((f"sdp_eigenvector_{k + 1}", *_round_theta(eigvec[:16, k] / eigvec[ONE, k], norm)[:2]))
    procrustes_s = time.perf_counter() - start
    ratio = float(eigval[0] / max(eigval[1], 1e-300))
    diagnostics = SdpDiagnostics(
        status=status, eigenvalues=tuple(float(v) for v in eigval[:3]), eigenvalue_ratio=ratio,
        objective=float(np.sum(cost * x)), rotation_singular_values=(float(singular[0]), float(singular[1]), float(singular[2])),
        compile_s=compile_s, solve_s=solve_s, solver=solver,
    )
    return InitialEstimate(world_R_local, world_t_local, "sdp", diagnostics, procrustes_s, tuple(alternatives))


def linear_initialize(problem: RangeProblem, norm: Normalization | None = None) -> InitialEstimate:
    """Paper Sec. III-A, first part: unconstrained least squares of A Theta = b (N >= 16), then Procrustes.

    Raises:
        ProblemError: fewer than 16 measurements, or A is rank deficient.
        InputError: ``problem`` is not a RangeProblem.
    """
    require_problem(problem, "linear_initialize")
    if problem.num_measurements < 16:
        raise ProblemError(f"agent {problem.agent!r}: the linear initializer needs >= 16 measurements, got {problem.num_measurements}; use the SDP initializer")
    norm = norm or Normalization.for_problem(problem)
    a, b = _normalized_system(problem, norm)
    theta, _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    if rank < 16:
        raise ProblemError(f"agent {problem.agent!r}: the lifted system has rank {rank} < 16 (degenerate trajectory); use the SDP initializer")
    start = time.perf_counter()
    world_R_local, world_t_local, _ = _round_theta(theta, norm)
    return InitialEstimate(world_R_local, world_t_local, "linear", None, time.perf_counter() - start)
