"""The solver: initialization -> refinement -> uncertainty for each agent (DESIGN.md data flow).

``solve_agent`` handles one GPS-denied agent; ``solve`` runs every agent of a star problem on its
own (paper Remark, Sec. III: a star is a collection of two-agent problems).
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from fglocal.errors import ProblemError, SolverError
from fglocal.initialization import InitialEstimate, SdpSettings, linear_initialize, sdp_initialize
from fglocal.problem import MIN_SOLVABLE_MEASUREMENTS, MIN_UNIQUE_MEASUREMENTS, RangeProblem, StarProblem
from fglocal.hypotheses import (
    HypothesisSettings, likelihood_ratio_close, plane_reflection, same_minimum, search_minima, translation_given_rotation,
)
from fglocal.normalization import Normalization
from fglocal.observability import assess
from fglocal.refinement import AgentGraph, RefineSettings, refine_gradient_flow, refine_lm, residuals_m
from fglocal.result import AgentResult, Alternative, StarResult, Status
from fglocal.so3 import geodesic_angle_rad
from fglocal.uncertainty import estimate_sigma_m, pose_covariance, world_sigmas

#: A trajectory whose RMS spread is below this fraction of the mean range counts as stationary.
STATIONARY_RELATIVE_TOL = 1e-6

INITIALIZERS = ("sdp", "linear", "auto")
REFINERS = ("lm", "gradient_flow")


@dataclasses.dataclass(frozen=True)
class SolveParams:
    """How to solve each agent.

    Attributes:
        init: "sdp" (paper III-A/B), "linear" (unconstrained lifted least squares, N >= 16), or
            "auto" (SDP, falling back to linear when the SDP fails and N >= 16).
        refiner: "lm" (gtsam Levenberg-Marquardt) or "gradient_flow" (the paper's, for comparison).
        sdp: relaxation settings.
        refine: refinement settings.
        hypotheses: multi-hypothesis search settings (``enabled=False`` gives the paper's single
            SDP rounding + refinement).
    """

    init: str = "auto"
    refiner: str = "lm"
    sdp: SdpSettings = SdpSettings()
    refine: RefineSettings = RefineSettings()
    hypotheses: HypothesisSettings = HypothesisSettings()

    def __post_init__(self) -> None:
        if self.init not in INITIALIZERS:
            raise ProblemError(f"init must be one of {', '.join(INITIALIZERS)}, got {self.init!r}")
        if self.refiner not in REFINERS:
            raise ProblemError(f"refiner must be one of {', '.join(REFINERS)}, got {self.refiner!r}")


def check_solvable(problem: RangeProblem) -> None:
    """Raise :class:`ProblemError` when no estimate could mean anything.

    Five or fewer ranges leave a manifold of exact solutions (paper Sec. IV-B); a reference that
    does not move leaves every rotation about it free; an agent that does not move has no
    observable rotation.
    """
    n = problem.num_measurements
    if n < MIN_SOLVABLE_MEASUREMENTS:
        raise ProblemError(
            f"agent {problem.agent!r}: {n} measurements cannot determine the 6 unknowns of R and T; "
            f"give at least {MIN_UNIQUE_MEASUREMENTS} (6 can be solved but stay ambiguous)"
        )
    check_trajectories_move(problem, "rotation")


def check_trajectories_move(problem: RangeProblem, unknown: str) -> None:
    """Raise :class:`ProblemError` when the reference or the agent stands still (RMS spread below
    STATIONARY_RELATIVE_TOL of the mean range): then ``unknown`` is not determined."""
    scale = float(np.mean(problem.range_m))
    for name, points, fix in (
        ("reference positions (ref_x, ref_y, ref_z)", problem.ref_position_m, "the reference must move during the measurements"),
        ("INS positions (local_x, local_y, local_z)", problem.local_position_m, "the agent must move during the measurements"),
    ):
        spread = np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1)))
        if spread <= STATIONARY_RELATIVE_TOL * scale:
            raise ProblemError(f"agent {problem.agent!r}: the {name} do not move, so the {unknown} is not determined; {fix}")


def _initialize(problem: RangeProblem, params: SolveParams) -> tuple[InitialEstimate, list[str]]:
    notes: list[str] = []
    if params.init == "linear":
        return linear_initialize(problem), notes
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            initial = sdp_initialize(problem, params.sdp)
        notes += [str(w.message) for w in caught if "SDP status" in str(w.message)]
        return initial, notes
    except SolverError as exc:
        if params.init == "auto" and problem.num_measurements >= 16:
            notes.append(f"{exc}; fell back to the linear initializer")
            return linear_initialize(problem), notes
        raise


def _search_only_start(problem: RangeProblem) -> InitialEstimate:
    """A neutral seed (identity rotation, T solved given it) when no initializer succeeded;
    the multi-start search then carries the solution."""
    norm = Normalization.for_problem(problem)
    t_n = translation_given_rotation(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m, np.eye(3))
    return InitialEstimate(np.eye(3), norm.translation_from_normalized(np.eye(3), t_n), "search_only")


def ambiguity_verdict(alternatives, observability, too_few_for_unique: bool) -> tuple[Status, str]:
    """(status, reason) before the covariance: ambiguous with fewer ranges than make the solution
    unique, or when other minima fit statistically as well (named, with the coplanarity finding)."""
    if too_few_for_unique:
        return Status.AMBIGUOUS, observability.reasons[0]
    if not alternatives:
        return Status.OK, ""
    coplanar = [r for r in observability.reasons if "coplanar" in r]
    return Status.AMBIGUOUS, (f"{len(alternatives)} other solution(s) fit statistically as well (likelihood-ratio p = "
                              + ", ".join(f"{a.p_value:.2f}" for a in alternatives) + "); see alternatives" + (f"; {coplanar[0]}" if coplanar else ""))


def _failed(problem: RangeProblem, reason: str, timings: dict[str, float]) -> AgentResult:
    return AgentResult(problem.agent, Status.FAILED, reason, None, None, None, None, False, None, None, None,
                       problem.num_measurements, None, None, None, None, None, timings, (reason,))


def _refine(problem: RangeProblem, initial: InitialEstimate, params: SolveParams, agent_graph: AgentGraph):
    if params.refiner == "lm":
        return refine_lm(problem, initial, params.refine, agent_graph)[0]
    return refine_gradient_flow(problem, initial, params.refine)


def _local_minima(problem: RangeProblem, initial: InitialEstimate, params: SolveParams, agent_graph: AgentGraph, timings: dict) -> tuple[list, int]:
    """Refined distinct minima, best first, and the number of starts tried.

    With hypotheses enabled: screen every start (:mod:`fglocal.hypotheses`), then refine the
    best ``polish`` distinct screened minima and merge those that converge together.
    """
    settings = params.hypotheses
    if not settings.enabled:
        refinement = _refine(problem, initial, params, agent_graph)
        timings["refine"] = refinement.seconds
        return [refinement], 1
    search = search_minima(problem, initial, settings)
    timings["hypotheses"] = search.seconds
    scale = float(np.mean(problem.range_m))
    kept: list = []
    refine_s = 0.0
    for screened in search.minima[: settings.polish]:
        start = InitialEstimate(screened.world_R_local, screened.world_t_local, f"hypothesis:{screened.name}")
        refinement = _refine(problem, start, params, agent_graph)
        refine_s += refinement.seconds
        if not any(same_minimum(k.world_R_local, k.world_t_local, refinement.world_R_local, refinement.world_t_local, scale, settings) for k in kept):
            kept.append(refinement)
    timings["refine"] = refine_s
    kept.sort(key=lambda r: r.final_cost)
    return kept, search.num_starts


def _alternative(problem: RangeProblem, best, other, p_value: float) -> Alternative:
    """Describe ``other`` against ``best`` in plain language."""
    best_world = problem.local_position_m @ best.world_R_local.T + best.world_t_local
    other_world = problem.local_position_m @ other.world_R_local.T + other.world_t_local
    householder, offset = plane_reflection(problem.ref_position_m)
    mirrored = best_world @ householder.T + offset
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d**2, axis=1))))  # noqa: E731
    residuals = residuals_m(problem, other.world_R_local, other.world_t_local)
    residual_rms = float(np.sqrt(np.mean(residuals**2)))
    best_rms = float(np.sqrt(np.mean(residuals_m(problem, best.world_R_local, best.world_t_local) ** 2)))
    altitude, best_altitude = float(other_world[:, 2].mean()), float(best_world[:, 2].mean())
    if rms(mirrored - other_world) < 0.25 * rms(best_world - other_world):
        note = (f"mirror solution: the agent reflected about the reference trajectory's plane; mean altitude {altitude:.0f} m "
                f"against {best_altitude:.0f} m; residual RMS {residual_rms:.2f} m against {best_rms:.2f} m")
    else:
        note = (f"another local minimum: rotation differs by {np.degrees(geodesic_angle_rad(best.world_R_local, other.world_R_local)):.1f} deg, "
                f"translation by {np.linalg.norm(other.world_t_local - best.world_t_local):.0f} m, mean altitude {altitude:.0f} m against "
                f"{best_altitude:.0f} m; residual RMS {residual_rms:.2f} m against {best_rms:.2f} m")
    return Alternative(other.world_R_local, np.asarray(other.world_t_local), residual_rms, float(other.final_cost), p_value, altitude, note)


def solve_agent(problem: RangeProblem, params: SolveParams = SolveParams(), initial: InitialEstimate | None = None) -> AgentResult:
    """Estimate ``world_T_local`` for one agent, with its covariance, alternatives and diagnostics.

    Args:
        problem: the agent's measurements.
        params: initializer, multi-hypothesis search, refiner and their settings.
        initial: a caller's own initial guess (skips the initializer and the search).

    Raises:
        ProblemError: too few measurements or a stationary trajectory (see :func:`check_solvable`).
    """
    check_solvable(problem)
    start = time.perf_counter()
    timings: dict[str, float] = {}
    notes: list[str] = []
    if initial is not None:  # the caller's own start: refine it, no search
        params = dataclasses.replace(params, hypotheses=dataclasses.replace(params.hypotheses, enabled=False))
    else:
        try:
            initial, notes = _initialize(problem, params)
        except (SolverError, ProblemError) as exc:
            if not params.hypotheses.enabled:
                timings["total"] = time.perf_counter() - start
                return _failed(problem, str(exc), timings)
            initial = _search_only_start(problem)
            notes = [f"{exc}; continued from the multi-start search alone"]
    if initial.sdp is not None:
        timings["sdp_compile"] = initial.sdp.compile_s
        timings["sdp_solve"] = initial.sdp.solve_s
    timings["procrustes"] = initial.procrustes_s

    agent_graph = AgentGraph.build(problem, problem.sigma_m)
    minima, num_starts = _local_minima(problem, initial, params, agent_graph, timings)
    refinement = minima[0]
    if not refinement.converged:
        notes.append(f"refinement {refinement.stop_reason}")

    residuals = residuals_m(problem, refinement.world_R_local, refinement.world_t_local)
    if problem.sigma_known:
        sigma, estimated, variance_scale = float(np.mean(problem.sigma_m)), False, 1.0
    else:
        sigma, estimated = estimate_sigma_m(residuals), True
        variance_scale = None if sigma is None else sigma**2
    result_pose = _pose(refinement)
    observability = assess(problem, result_pose)
    fisher = observability.fisher

    alternatives = []
    for other in minima[1:]:
        close, p_value = likelihood_ratio_close(refinement.final_cost, other.final_cost, problem.num_measurements, estimated, params.hypotheses.confidence)
        if close:
            alternatives.append(_alternative(problem, refinement, other, p_value))

    status, reason = ambiguity_verdict(alternatives, observability, problem.num_measurements < MIN_UNIQUE_MEASUREMENTS)
    covariance = None
    t0 = time.perf_counter()
    if not observability.observable:
        status, reason = Status.UNOBSERVABLE, "; ".join(observability.reasons) or "the geometry does not determine the pose"
    elif variance_scale is None:
        notes.append("sigma unknown and N - 6 = 0 degrees of freedom: no covariance; pass --sigma")
    else:
        try:
            covariance = pose_covariance(agent_graph, agent_graph.centred_pose(refinement.world_R_local, refinement.world_t_local), variance_scale)
        except RuntimeError as exc:  # gtsam: indeterminant linear system
            status, reason = Status.UNOBSERVABLE, f"the information matrix is singular ({str(exc).splitlines()[0]})"
    timings["marginals"] = time.perf_counter() - t0
    cost = 0.5 * float(np.sum((residuals / (problem.sigma_m if problem.sigma_known else 1.0)) ** 2))
    determined = status != Status.UNOBSERVABLE  # never report numbers the geometry does not fix
    sigmas = world_sigmas(result_pose, covariance, problem.local_position_m) if covariance is not None and determined else None
    waypoints = problem.local_position_m @ refinement.world_R_local.T + refinement.world_t_local
    timings["total"] = time.perf_counter() - start
    return AgentResult(
        agent=problem.agent, status=status, status_reason=reason,
        world_R_local=refinement.world_R_local if determined else None,
        world_t_local=np.asarray(refinement.world_t_local) if determined else None,
        covariance=covariance if determined else None, sigma_m=sigma, sigma_estimated=estimated, residuals_m=residuals,
        residual_rms_m=float(np.sqrt(np.mean(residuals**2))), cost=cost,
        num_measurements=problem.num_measurements, world_sigmas=sigmas, waypoints_world_m=waypoints if determined else None,
        fisher=fisher, initial=initial, refinement=refinement, timings_s=timings, warnings=tuple(notes),
        alternatives=tuple(alternatives) if determined else (), observability=observability,
        num_starts=num_starts, num_minima=len(minima),
    )


def _pose(refinement):
    import gtsam

    return gtsam.Pose3(gtsam.Rot3(refinement.world_R_local), np.asarray(refinement.world_t_local, dtype=float))


def solve(star: StarProblem, params: SolveParams = SolveParams()) -> StarResult:
    """Solve every agent of a star problem on its own (paper Remark, Sec. III)."""
    return StarResult({name: solve_agent(problem, params) for name, problem in star.agents.items()}, star.source)
