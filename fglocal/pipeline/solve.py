"""The one pipeline: problem -> result for every model and option (docs/design.md, "Data flow").

``solve_agent`` runs one GPS-denied agent through short stages:

    initialize -> search -> refine -> reject outliers (robust only) -> noise level
        -> consistency -> observability -> alternatives -> uncertainty -> region -> status

Each stage reads what the earlier ones left in a :class:`_Run` and adds its findings; the status
is decided from the findings' codes at the end. ``solve`` runs every agent of a star problem on its
own (paper Remark, Sec. III: a star is a collection of two-agent problems). Networks, planning,
sweeps and the CLI call these functions or their stages; nothing re-implements a stage.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import gtsam
import numpy as np

from fglocal.core.calibration import PHYSICAL_SCALE_FACTOR, RangeCalibration
from fglocal.core.findings import Code, Finding, has
from fglocal.core.normalization import Normalization, NormalizedData
from fglocal.core.problem import RangeProblem
from fglocal.errors import InputError, ProblemError, SolverError
from fglocal.initialization.starts import Initialization, Start, mirror_starts
from fglocal.models import Model
from fglocal.pipeline.ambiguity import Alternative, describe_alternatives, likelihood_ratio_close
from fglocal.pipeline.consistency import FitTest, consistency_findings, fit_finding, fit_test
from fglocal.pipeline.determination import weak_findings
from fglocal.pipeline.gradient_flow import refine_gradient_flow
from fglocal.pipeline.lm import converged_reason
from fglocal.pipeline.observability import Observability, assess, yaw_profile_rise
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.polish import polish
from fglocal.pipeline.refine import AgentGraph, CentredFrame, Covariances, Refinement, residuals_m, whitened_cost
from fglocal.pipeline.regions import Region, compute_region
from fglocal.pipeline.result import AgentResult, CalibrationPart, DiagnosticsPart, FitPart, PosePart, UncertaintyPart
from fglocal.pipeline.robust import REJECTION_ROUNDS, inlier_sigma, is_outlier, robust_starts
from fglocal.pipeline.search import Candidate, same_minimum, search
from fglocal.pipeline.status import decide_status
from fglocal.pipeline.uncertainty import PartialEstimate, WorldSigmas, partial_estimate, world_sigmas

#: A trajectory whose RMS spread is below this fraction of the mean range counts as stationary.
STATIONARY_RELATIVE_TOL = 1e-6
#: Two refinements into one minimum: the later replaces the earlier only when cheaper by more than
#: this (relative, absolute), so that round-off (a frame moved to UTM coordinates) cannot flip the choice.
MERGE_REL_TOL, MERGE_ABS_TOL = 1e-9, 1e-12
#: Above this many fitted ranges the region is the linearised (Gaussian) one at the likelihood-ratio
#: threshold: the exploration's cost grows with N, and with that many ranges the Gaussian is close.
REGION_MAX_ROWS = 5000
#: A region whose median waypoint volume exceeds the Gaussian ellipsoid's by more than this factor
#: (or that spans more than one minimum, or walks that hit a cap) is reported as non-Gaussian.
NON_GAUSSIAN_VOLUME_RATIO = 1.5
#: The likelihood-ratio level of ``SearchSettings.polish_margin`` (which screened basins may still fit).
POLISH_LEVEL = 0.999
#: gtsam runs of the polish at most, per ``SearchSettings.polish`` distinct minima wanted (runs
#: that meet an already polished minimum do not count towards those).
POLISH_RUNS_PER_MINIMUM = 2
#: Two-sided level of the rotation's interval: a rotation whose interval at this level spans the
#: whole circle (z sigma >= 180 deg about some axis) is not determined by the data.
ROTATION_LEVEL = 0.999
#: A nearly straight trajectory with a rotation 1-sigma beyond this [deg] is not claimed unique.
NEAR_LINE_ANGLE_DEG = 5.0


# --- checks before any work --------------------------------------------------------------------------


def check_solvable(problem: RangeProblem, params: SolveParams = SolveParams()) -> None:
    """Raise :class:`ProblemError` when no estimate could mean anything: fewer ranges than the
    model can solve (paper Sec. IV-B: five or fewer leave a 6-DOF manifold of exact solutions), or a
    reference or agent that does not move."""
    n, model = problem.num_measurements, params.model
    if n < params.min_solvable:
        bias = f" and {params.calibration.describe()}" if params.calibration else ""
        raise ProblemError(f"agent {problem.agent!r}: {n} measurements cannot determine the {params.dof} unknowns of {model.unknowns}{bias} "
                           f"(model {model.name}); give at least {params.min_unique} ({params.min_solvable} can be solved but stay ambiguous)")
    check_trajectories_move(problem, "pose")


def check_trajectories_move(problem: RangeProblem, unknown: str = "pose") -> None:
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


# --- the state of one solve ----------------------------------------------------------------------------


@dataclasses.dataclass
class _Run:
    """What one solve carries from stage to stage."""

    problem: RangeProblem
    params: SolveParams
    model: Model
    norm: Normalization
    data: NormalizedData
    screen_data: NormalizedData  # the data, or an evenly spaced subset of them on huge problems
    started: float
    timings: dict = dataclasses.field(default_factory=dict)
    findings: list = dataclasses.field(default_factory=list)
    screened: tuple[Candidate, ...] = ()  # every distinct basin of the search
    unpolished: tuple[Candidate, ...] = ()  # basins worth polishing that the polish's cap left (more seeds for the region)

    @classmethod
    def begin(cls, problem: RangeProblem, params: SolveParams) -> _Run:
        norm = params.model.normalization(problem)
        data = norm.apply(problem)
        return cls(problem, params, params.model, norm, data, data.at_most(params.search.screen_rows), time.perf_counter())

    @property
    def calibration(self) -> RangeCalibration:
        return self.params.calibration

    def candidate(self, start: Start) -> Candidate:
        """A start in world units."""
        return Candidate(start.name, start.rotation, self.norm.translation_from_normalized(start.rotation, start.translation_n),
                         start.bias_n * self.norm.scale_m, float("nan"), 1, start.scale)


@dataclasses.dataclass
class _Fit:
    """The minima and the ranges they were fitted to (all of them, or the robust inliers)."""

    minima: list[Refinement]
    graph: AgentGraph  # the graph of the reported fit (for its marginals)
    problem: RangeProblem  # the ranges fitted (a subset after hard rejection)
    mask: np.ndarray  # which of the problem's ranges those are
    refit: bool = False  # True after a hard rejection
    robust_scale_m: float | None = None  # the residual scale of a robust graph when sigma is unknown

    @property
    def best(self) -> Refinement:
        return self.minima[0]


@dataclasses.dataclass(frozen=True)
class _Noise:
    sigma_m: float | None
    estimated: bool
    variance_scale: float | None  # multiplies the graph's marginals (sigma_hat^2 for a unit-weight graph)


# --- stages ------------------------------------------------------------------------------------------------


def _initialize(run: _Run, initial) -> tuple[Initialization, float | None]:
    """Stage 1: the starts (the caller's, the robust consensus's, or the model's own)."""
    t0 = time.perf_counter()
    robust_scale = None
    if initial is not None:
        from fglocal.initialization.sdp import InitialEstimate

        estimate = initial if isinstance(initial, InitialEstimate) else _as_initial_estimate(initial)
        rotation, translation = run.model.project(estimate.world_R_local, np.asarray(estimate.world_t_local, dtype=float))
        start = Start(estimate.method, rotation, run.norm.translation_to_normalized(rotation, translation))
        init = Initialization((start,), estimate.method, estimate,
                              timings_s={} if estimate.sdp is None else {"sdp_compile": estimate.sdp.compile_s, "sdp_solve": estimate.sdp.solve_s,
                                                                         "procrustes": estimate.procrustes_s})
    elif run.params.robust is not None:
        robust = robust_starts(run.problem, run.model, run.norm, run.screen_data, run.params)
        init, robust_scale = robust.initialization, robust.scale_m
    else:
        init = run.model.initial_starts(run.problem, run.norm, run.screen_data, run.params)
    run.timings.update(init.timings_s)
    run.timings["initialization"] = time.perf_counter() - t0
    run.findings.extend(init.findings)
    return init, robust_scale


def _as_initial_estimate(initial):
    from fglocal.initialization.sdp import InitialEstimate

    if isinstance(initial, gtsam.Pose3):
        return InitialEstimate.from_pose(initial)
    if hasattr(initial, "world_R_local") and hasattr(initial, "world_t_local"):
        return InitialEstimate(np.asarray(initial.world_R_local, dtype=float), np.asarray(initial.world_t_local, dtype=float), "given")
    raise InputError(f"initial must be a gtsam.Pose3 (world_T_local) or an InitialEstimate, got {type(initial).__name__}")


def _search(run: _Run, init: Initialization, searching: bool) -> tuple[list[Candidate], int]:
    """Stage 2: screen every start at once and keep the best distinct minima (or, without the
    search, the starts themselves)."""
    if not searching:
        return [run.candidate(s) for s in init.starts], len(init.starts)
    outcome = search(run.model, list(init.starts), run.norm, run.screen_data, run.params.search, run.calibration, init.confident,
                     unambiguous=lambda candidates: len(_worth_polishing(run, candidates)) == 1)
    run.timings["hypotheses"] = outcome.seconds
    run.screened = outcome.candidates
    return _worth_polishing(run, list(outcome.candidates)), outcome.num_starts


@functools.lru_cache(maxsize=512)
def _polish_quantile(dof: int, residual_dof: int) -> float:
    """chi2_dof(POLISH_LEVEL) (residual_dof 0), else F(dof, residual_dof)(POLISH_LEVEL)."""
    from scipy import special  # stats.chi2.ppf / stats.f.ppf without importing scipy.stats

    return float(special.chdtri(dof, 1.0 - POLISH_LEVEL) if residual_dof == 0 else special.fdtri(dof, residual_dof, POLISH_LEVEL))


def _worth_polishing(run: _Run, candidates: list[Candidate]) -> list[Candidate]:
    """The best screened minimum and those whose screened cost is within ``polish_margin`` times the
    likelihood-ratio threshold of it (chi-square with sigma known, the F form without): the others
    can be neither the global minimum nor an alternative."""
    data, dof, margin = run.screen_data, run.params.dof, run.params.search.polish_margin
    if margin is None:
        return candidates[: run.params.search.polish]
    best = candidates[0].screen_cost
    n = len(data.ranges)
    if run.problem.sigma_m is not None:  # screened costs carry relative weights (sigma_min / sigma_k)^2 in normalised units
        to_chi2 = (run.norm.scale_m / float(np.min(run.problem.sigma_m))) ** 2
        limit = margin * _polish_quantile(dof, 0)
        keep = [c for c in candidates if (c.screen_cost - best) * to_chi2 <= limit]
    elif n > dof:
        limit = margin * dof * _polish_quantile(dof, n - dof)
        keep = [c for c in candidates if (c.screen_cost - best) / max(best / (n - dof), 1e-300) <= limit]
    else:
        keep = candidates
    return keep[: POLISH_RUNS_PER_MINIMUM * run.params.search.polish]


def _refine(run: _Run, graph: AgentGraph, candidates, wanted: int | None = None) -> list[Refinement]:
    """Stage 3: refine the candidates on ``graph`` in order; minima that meet are merged (the
    cheaper kept). With ``wanted``, stop once that many distinct minima are kept. With the compiled
    polish every candidate is converged in one batch and gtsam LM then refines the best."""
    t0 = time.perf_counter()
    compiled = _compiled_polish(run, graph, candidates)
    kept: list[Refinement] = []
    nonphysical: list[Refinement] = []
    for i, c in enumerate(candidates):
        if wanted is not None and len(kept) >= wanted:
            run.unpolished = tuple(candidates[i:])
            break
        if compiled is not None:
            refinement = compiled[i]
        elif run.params.refiner == "gradient_flow":
            refinement = refine_gradient_flow(graph.problem, c, run.params.refine)
        else:
            refinement = graph.optimize(c.world_R_local, c.world_t_local, c.bias_m, run.params.refine, scale=c.scale)
        if not np.isfinite(refinement.final_cost):
            continue
        if not run.calibration.is_physical(refinement.scale):  # a range scale no sensor has (PHYSICAL_SCALE_FACTOR)
            nonphysical.append(refinement)
            continue
        _merge(run, kept, refinement)
    if not kept and nonphysical:  # only non-physical fits: report the best, and say the data do not fix the scale
        kept = [min(nonphysical, key=lambda r: r.final_cost)]
        if not has(run.findings, Code.NONPHYSICAL_SCALE):
            run.findings.append(Finding(Code.NONPHYSICAL_SCALE, f"every fit needs a range scale 1 + k = {1.0 + kept[0].scale:.3g}, outside "
                                        f"{PHYSICAL_SCALE_FACTOR[0]:g}-{PHYSICAL_SCALE_FACTOR[1]:g}, which no ranging sensor has: the ranges do "
                                        "not determine the scale; drop --estimate-scale, or give ranges of more varied length"))
    kept.sort(key=lambda r: r.final_cost)
    if compiled is not None and kept:  # the maximum-likelihood step itself is gtsam's, from the best polished minimum
        best = kept.pop(0)
        final = graph.optimize(best.world_R_local, best.world_t_local, best.bias_m, run.params.refine, scale=best.scale)
        _merge(run, kept, final if np.isfinite(final.final_cost) and final.final_cost <= best.final_cost * (1.0 + MERGE_REL_TOL) + MERGE_ABS_TOL else best)
        kept.sort(key=lambda r: r.final_cost)
    run.timings["refine"] = run.timings.get("refine", 0.0) + time.perf_counter() - t0
    if not kept:
        raise SolverError(f"agent {run.problem.agent!r}: every refinement diverged; check the input")
    return kept


def _merge(run: _Run, kept: list[Refinement], refinement: Refinement) -> None:
    """Add ``refinement`` to the distinct minima ``kept``, or replace its twin if it is cheaper."""
    # Compared in normalised coordinates (T' = (R c_l + T - c_w) / s): a far local origin makes T
    # swing by |c_l| times the rotation's round-off, which is no difference of the minimum.
    t_n = run.norm.translation_to_normalized(refinement.world_R_local, refinement.world_t_local)
    twin = next((i for i, k in enumerate(kept) if same_minimum(k.world_R_local, run.norm.translation_to_normalized(k.world_R_local, k.world_t_local),
                                                                refinement.world_R_local, t_n, 1.0, run.params.search)), None)
    if twin is None:
        kept.append(refinement)
    elif refinement.final_cost < kept[twin].final_cost * (1.0 - MERGE_REL_TOL) - MERGE_ABS_TOL:
        kept[twin] = refinement  # the cheaper of two runs into one minimum, unless they tie to round-off


def _compiled_polish(run: _Run, graph: AgentGraph, candidates) -> list[Refinement] | None:
    """Every candidate converged by the compiled LM (:mod:`fglocal.pipeline.polish`) on ``graph``'s
    cost, or None where gtsam polishes each (a robust graph, the gradient-flow refiner, the "gtsam"
    engine, a single candidate)."""
    if (run.params.search.polish_engine != "compiled" or graph.robust is not None or run.params.refiner != "lm" or len(candidates) < 2):
        return None
    start = time.perf_counter()
    problem, settings = graph.problem, run.params.refine
    out = polish(run.model, run.calibration, run.norm, [c.world_R_local for c in candidates], [c.world_t_local for c in candidates],
                 [c.bias_m for c in candidates], [c.scale for c in candidates], problem.ref_position_m, problem.local_position_m, problem.range_m,
                 graph.sigma_m, settings.max_iterations)
    seconds = (time.perf_counter() - start) / len(candidates)
    refinements = []
    for k, c in enumerate(candidates):
        iterations = int(out.iterations[k])
        converged, reason = converged_reason(iterations, settings)
        initial = whitened_cost(problem, c.world_R_local, c.world_t_local, c.bias_m, c.scale, graph.sigma_m)
        refinements.append(Refinement(out.rotations[k], out.translations[k], f"{graph.method}_compiled", iterations, initial, float(out.costs[k]),
                                      converged, reason, seconds, float(out.biases_m[k]), float(out.scales[k])))
    return refinements


def _check_mirror(run: _Run, fit: _Fit) -> None:
    """Without the search: the mirror of the solution about the trajectories' best-fit planes (the
    ambiguity of nearly coplanar flight, paper Sec. IV) refined too, and added to the minima after
    the best if it is another minimum, so that the likelihood-ratio test can call it an alternative;
    the estimate itself stays the refinement of the caller's start (or the SDP's)."""
    if run.model.heights_known:
        return  # no mirror about a plane when the heights are known
    best = fit.best
    start = Start("given", best.world_R_local, run.norm.translation_to_normalized(best.world_R_local, best.world_t_local),
                  best.bias_m / run.norm.scale_m, best.scale)
    mirror = run.candidate(mirror_starts([start], run.data, run.model.project)[0])
    refined = fit.graph.optimize(mirror.world_R_local, mirror.world_t_local, mirror.bias_m, run.params.refine, scale=mirror.scale)
    if not np.isfinite(refined.final_cost) or not run.calibration.is_physical(refined.scale):
        return
    t_n = run.norm.translation_to_normalized(refined.world_R_local, refined.world_t_local)
    if not any(same_minimum(m.world_R_local, run.norm.translation_to_normalized(m.world_R_local, m.world_t_local), refined.world_R_local, t_n,
                            1.0, run.params.search) for m in fit.minima):
        fit.minima.append(refined)


def _as_candidates(minima: list[Refinement]) -> list[Candidate]:
    return [Candidate("refit", m.world_R_local, m.world_t_local, m.bias_m, m.final_cost, 1, m.scale) for m in minima]


def _residuals(problem: RangeProblem, fit: Refinement) -> np.ndarray:
    return residuals_m(problem, fit.world_R_local, fit.world_t_local, fit.bias_m, fit.scale)


def _least_squares_graph(run: _Run, problem: RangeProblem) -> AgentGraph:
    return AgentGraph(problem, run.model, problem.sigma_m, calibration=run.calibration, frame=_frame(run, problem))


def _frame(run: _Run, problem: RangeProblem) -> CentredFrame | None:
    """The run's own centring for a graph on its problem (the one AgentGraph would compute again), else None."""
    return CentredFrame(run.norm.world_centre_m, run.norm.local_centre_m) if problem is run.problem else None


def _reject_outliers(run: _Run, fit: _Fit) -> _Fit:
    """Stage 4 (robust only): rescale the robust graph when sigma is unknown, then the iterated hard
    rejection and least-squares refit (:mod:`fglocal.pipeline.robust`)."""
    problem, params = run.problem, run.params
    scale = fit.robust_scale_m if fit.robust_scale_m is not None else 1.0
    if problem.sigma_m is None:  # re-estimate sigma from the inliers of the first robust fit and refine again at that scale
        r = _residuals(problem, fit.best)
        scale = inlier_sigma(r, np.abs(r) <= params.outlier_sigma * scale, params.dof)
        graph = AgentGraph(problem, run.model, scale, robust=params.robust, robust_k=params.robust_k, calibration=run.calibration, frame=_frame(run, problem))
        fit = _Fit(_refine(run, graph, _as_candidates(fit.minima)), graph, problem, fit.mask, robust_scale_m=scale)
    if not params.refit_inliers:
        return fit
    limit = np.asarray(problem.sigma_m if problem.sigma_m is not None else scale)
    for _ in range(REJECTION_ROUNDS):
        r = _residuals(problem, fit.best)
        mask = ~is_outlier(r, params.outlier_sigma * limit, params.one_sided)
        if mask.sum() <= params.dof or (fit.refit and np.array_equal(mask, fit.mask)):
            break
        subset = problem.subset(mask)
        graph = _least_squares_graph(run, subset)
        # Every minimum is refit on the same ranges, so the alternatives' test compares like costs; with
        # them the model's least-squares starts on those ranges, because a robust minimum can lie in the
        # basin of a worse least-squares minimum.
        candidates = _as_candidates(fit.minima) + _least_squares_candidates(run, subset)
        fit = _Fit(_refine(run, graph, candidates), graph, subset, mask, refit=True, robust_scale_m=fit.robust_scale_m)
        if not problem.sigma_known:
            r = _residuals(problem, fit.best)
            limit = np.asarray(inlier_sigma(r, mask, params.dof))
    return fit


def _least_squares_candidates(run: _Run, problem: RangeProblem) -> list[Candidate]:
    """The model's least-squares starts on ``problem``, searched: what a plain solve would refine."""
    sub = _Run.begin(problem, dataclasses.replace(run.params, robust=None))
    init = sub.model.initial_starts(problem, sub.norm, sub.screen_data, sub.params)
    return _search(sub, init, sub.params.search.enabled)[0]


def _noise_level(run: _Run, fit: _Fit) -> _Noise:
    """Stage 5: the sigma in use (given, or from the residuals of the fitted ranges with N - dof)."""
    problem = run.problem
    if problem.sigma_m is not None:
        return _Noise(float(np.mean(problem.sigma_m)), False, 1.0)
    if run.params.robust is not None and not fit.refit:
        return _Noise(fit.robust_scale_m, True, 1.0)  # the robust graph already carries the scale
    residuals = _residuals(problem, fit.best)
    redundancy = fit.problem.num_measurements - run.params.dof
    sigma = float(np.sqrt(np.sum(residuals[fit.mask] ** 2) / redundancy)) if redundancy > 0 else None
    return _Noise(sigma, True, None if sigma is None else sigma**2)


def _consistency(run: _Run, fit: _Fit, noise: _Noise, residuals: np.ndarray) -> FitTest | None:
    """Stage 6: are the fitted ranges possible at all (triangle inequality), and do their residuals
    fit the given sigma (chi-square)? Bad data are named as such, not as geometry."""
    robust = run.params.robust is not None
    run.findings.extend(consistency_findings(fit.problem, robust))
    sigma = run.problem.sigma_m
    if sigma is None or (robust and not fit.refit) or noise.sigma_m is None:
        return None
    test = fit_test(residuals[fit.mask], sigma[fit.mask], run.params.dof, two_sided=not fit.refit)
    if test is not None and test.rejected:
        run.findings.append(fit_finding(test, noise.sigma_m, robust))
    return test


def _outlier_flags(run: _Run, fit: _Fit, noise: _Noise, residuals: np.ndarray) -> tuple[bool, ...] | None:
    if run.params.robust is None:
        return None
    if fit.refit:
        return tuple(bool(x) for x in ~fit.mask)
    sigma_ref = run.problem.sigma_m if run.problem.sigma_known else (noise.sigma_m if noise.sigma_m is not None else fit.robust_scale_m)
    return tuple(bool(x) for x in is_outlier(residuals, run.params.outlier_sigma * np.asarray(sigma_ref), run.params.one_sided))


def _observability(run: _Run, fit: _Fit, inliers: np.ndarray | None) -> Observability:
    """Stage 7: what the geometry determines at the estimate."""
    best = fit.best
    observability = assess(run.problem, best.world_R_local, best.world_t_local, run.model, run.calibration, inliers, scale=best.scale)
    run.findings.extend(observability.findings)
    return observability


def _alternatives(run: _Run, fit: _Fit) -> list[Alternative]:
    """Stage 8: the other minima the likelihood-ratio test cannot reject."""
    problem, params = run.problem, run.params
    unit_weights = not problem.sigma_known and (params.robust is None or fit.refit)  # costs in m^2: the F form
    close_ones = []
    for other in fit.minima[1:]:
        close, p_value = likelihood_ratio_close(fit.best.final_cost, other.final_cost, fit.problem.num_measurements, unit_weights,
                                                params.search.confidence, params.dof)
        if close:
            close_ones.append((other, p_value))
    alternatives = describe_alternatives(problem, fit.best, close_ones, run.calibration)
    if alternatives:
        run.findings.append(Finding(Code.OTHER_MINIMA, f"{len(alternatives)} other solution(s) fit statistically as well (likelihood-ratio p = "
                                    + ", ".join(f"{a.p_value:.2f}" for a in alternatives) + "); see alternatives"))
    return alternatives


def _partial(run: _Run, fit: _Fit, noise: _Noise, observability: Observability) -> PartialEstimate | None:
    """Stage 9 when the geometry leaves some unknowns free: the others, with their uncertainty."""
    problem = run.problem
    sigma = float(problem.sigma_m.min()) if problem.sigma_m is not None else noise.sigma_m
    if not observability.determined or sigma is None:
        return None
    best = fit.best
    return partial_estimate(observability.fisher, run.model, run.calibration, best.world_R_local, best.world_t_local, (best.bias_m, best.scale),
                            run.model.normalization(problem), sigma, observability.determined, observability.undetermined)


def _uncertainty(run: _Run, fit: _Fit, noise: _Noise, observability: Observability) -> Covariances | None:
    """Stage 9: gtsam marginals at the estimate (none when the geometry does not determine it)."""
    t0 = time.perf_counter()
    covariances = None
    if not observability.observable:
        pass
    elif noise.variance_scale is None:
        run.findings.append(Finding(Code.NO_SIGMA_DOF, f"sigma unknown and N - {run.params.dof} = 0 degrees of freedom: no covariance; pass --sigma"))
    else:
        best = fit.best
        try:
            covariances = fit.graph.covariances(best.world_R_local, best.world_t_local, best.bias_m, noise.variance_scale, scale=best.scale)
        except RuntimeError as exc:  # gtsam: indeterminant linear system
            detail = (str(exc).strip().splitlines() or ["gtsam: indeterminant linear system"])[0]
            run.findings.append(Finding(Code.SINGULAR_INFORMATION, f"the information matrix is numerically singular ({detail}); "
                                        f"the geometry barely determines the {run.params.dof} unknowns"))
    if covariances is not None and run.model.ins_attitude == "yaw":
        run.findings.extend(_yaw_findings(run, fit, noise, covariances.pose))
    if covariances is not None:
        run.findings.extend(_near_line_findings(run, observability, covariances.pose))
    run.timings["marginals"] = time.perf_counter() - t0
    return covariances


def _yaw_findings(run: _Run, fit: _Fit, noise: _Noise, pose_covariance: np.ndarray) -> list[Finding]:
    """ROTATION_UNDETERMINED when a yaw model's yaw is not determined although the information is
    not singular to round-off (an agent that moves a few millimetres: a still robot's yaw 1-sigma
    17,310 deg): its linearised ROTATION_LEVEL interval spans the whole circle, and so does its
    likelihood-ratio one (the profile cost over the circle rises by less than chi2_1(ROTATION_LEVEL);
    a weak but bounded yaw, 1-sigma 60-140 deg at 20 dB and N = 12, is the region's to describe).
    (6 DOF: its three angles' weakness is the region's to describe; not checked here.)"""
    from scipy import stats
    from scipy.special import ndtri

    sigma_deg = float(np.degrees(np.sqrt(max(float(pose_covariance[2, 2]), 0.0))))  # rotation about the shared vertical
    if float(ndtri(0.5 + ROTATION_LEVEL / 2.0)) * sigma_deg < 180.0 or noise.sigma_m is None:
        return []
    best, problem = fit.best, fit.problem
    sigma = problem.sigma_m if problem.sigma_m is not None else noise.sigma_m
    rise = yaw_profile_rise(problem, best.world_R_local, best.world_t_local, run.model, sigma, best.bias_m, best.scale)
    threshold = float(stats.chi2.ppf(ROTATION_LEVEL, 1))
    if rise >= threshold:
        return []
    spread = float(np.sqrt(np.mean(np.sum((problem.local_position_m - problem.local_position_m.mean(axis=0)) ** 2, axis=1))))
    return [Finding(Code.ROTATION_UNDETERMINED, f"the yaw is not determined: every yaw on the circle fits within chi-square {rise:.3g} of the best "
                    f"(the {ROTATION_LEVEL:.1%} threshold is {threshold:.3g}; linearised 1-sigma {sigma_deg:.3g} deg): the INS track spreads "
                    f"{spread:.3g} m against ranges of {float(np.mean(problem.range_m)):.3g} m; move the agent further, or turn, while ranging")]


def _near_line_findings(run: _Run, observability: Observability, pose_covariance: np.ndarray) -> list[Finding]:
    """NEAR_LINE when a trajectory is nearly straight (its second principal spread below
    NEAR_SHAPE_TOL of its first, but not exactly a line) and the rotation is weak (linearised
    1-sigma about its weakest axis beyond NEAR_LINE_ANGLE_DEG): the likelihood along the rotation
    about the line is then far from Gaussian with near-equal minima that neither the search nor the
    region's walks are sure to find (1 m of jitter on 800 m at sigma 1 m, N = 25: `ok` 12-30 deg and
    76-270 m off, the region holding none of the true waypoints), so the pose is not claimed unique."""
    shapes = {"reference": observability.ref_shape, "agent": observability.agent_shape}
    lines = [name for name, shape in shapes.items() if shape == "line"]
    if not lines:  # (exact lines are unobservable: no covariance, not reached)
        return []
    sigma_deg = float(np.degrees(np.sqrt(max(float(np.linalg.eigvalsh(pose_covariance[:3, :3])[-1]), 0.0))))
    if sigma_deg <= NEAR_LINE_ANGLE_DEG:
        return []
    return [Finding(Code.NEAR_LINE, f"the {' and the '.join(lines)} trajector{'ies are' if len(lines) > 1 else 'y is'} nearly straight and the "
                    f"rotation is weakly determined (1-sigma {sigma_deg:.3g} deg about its weakest axis): the likelihood about the line has "
                    "near-equal minima far apart, so neither this solution nor its region can be taken as unique; fly a turn")]


def _region(run: _Run, fit: _Fit, observability: Observability) -> Region | None:
    """Stage 10: the likelihood-ratio 95 % region of the pose and of every waypoint, explored from
    every minimum the search and the refinement found (:mod:`fglocal.pipeline.regions`); a finding
    when it is not the Gaussian ellipsoid."""
    settings, params = run.params.region, run.params
    if settings is None or not observability.observable or has(run.findings, Code.INCONSISTENT_RANGES, Code.ROTATION_UNDETERMINED):
        return None
    if params.robust is not None and not fit.refit:
        return None  # a robust cost has no likelihood-ratio threshold; the refit on the inliers has
    if fit.problem.sigma_m is None and fit.problem.num_measurements <= params.dof:
        return None  # no residual degrees of freedom: no F threshold
    t0 = time.perf_counter()
    if fit.problem.num_measurements > REGION_MAX_ROWS:
        settings = dataclasses.replace(settings, method="gaussian")
    seeds = list(fit.minima) + (list(run.unpolished) if fit.problem is run.problem else [])
    norm = run.norm if fit.problem is run.problem else None
    region = compute_region(fit.problem, run.model, seeds, settings, norm, run.calibration, run.problem.local_position_m)
    run.timings["region"] = time.perf_counter() - t0
    finding = non_gaussian_finding(region)
    if finding is not None:
        run.findings.append(finding)
    return region


def non_gaussian_finding(region: Region) -> Finding | None:
    """The ``non_gaussian`` finding when ``region`` is not the Gaussian ellipsoid (more than one
    minimum, a capped walk, an enclosing ellipsoid beyond the linearised one, or a median waypoint
    volume above NON_GAUSSIAN_VOLUME_RATIO x the Gaussian's); None when it is."""
    ratio = float(np.median(region.volume_ratios()))
    if region.gaussian_consistent and ratio <= NON_GAUSSIAN_VOLUME_RATIO:
        return None
    parts = len(region.minima)
    why = ([f"it spans {parts} minima"] if parts > 1 else []) + ([f"its median waypoint volume is {ratio:.1f}x the Gaussian ellipsoid's"] if ratio > 1.05 else []) \
        + (["some directions reach the exploration's caps"] if region.capped else [])
    return Finding(Code.NON_GAUSSIAN, f"the likelihood is not Gaussian here ({'; '.join(why) or 'its walks leave the linearised ellipsoid'}): "
                   "the covariance understates the uncertainty; quote region_95")


def _world_sigmas(run: _Run, fit: _Fit, covariances: Covariances | None) -> WorldSigmas | None:
    """World-axis sigmas of the best fit's pose and waypoints (computed once: the determination and the result read them)."""
    if covariances is None:
        return None
    best = fit.best
    pose = gtsam.Pose3(gtsam.Rot3(best.world_R_local), np.asarray(best.world_t_local, dtype=float))
    return world_sigmas(pose, covariances.pose, run.problem.local_position_m)


def _determination(run: _Run, sigmas: WorldSigmas | None, region: Region | None, observability: Observability) -> list[Finding]:
    """Stage 11: is the solution determined well enough to act on (and to the accuracy asked)?
    The region's half-widths, or the linearised ones without a region (:mod:`fglocal.pipeline.determination`)."""
    if not observability.observable or (region is None and sigmas is None) or has(run.findings, Code.INCONSISTENT_RANGES):
        return []
    return weak_findings(region, sigmas, run.problem, run.model.waypoint_dims, run.model.heights_known, run.params.accuracy_m)


# --- the pipeline ---------------------------------------------------------------------------------------


def solve_rigid(problem: RangeProblem, params: SolveParams = SolveParams(), initial=None) -> AgentResult:
    """Estimate a rigid ``world_T_local`` for one agent (stages 1-10), with its covariance,
    alternatives and diagnostics. Users call :func:`fglocal.solve_agent`, which is this, or the INS
    drift chain when ``params.ins_drift`` is set.

    Args:
        problem: the agent's measurements.
        params: the model, the options (robust, bias, scale), initializer, search, refiner and their settings
            (no ``ins_drift``: the chain is :func:`fglocal.drift.chain.solve_drift`).
        initial: a caller's own initial value (a ``gtsam.Pose3`` world_T_local, or an
            ``InitialEstimate``): refined without the search.

    Raises:
        ProblemError: too few measurements for the model, or a stationary trajectory (see :func:`check_solvable`).
        InputError: ``problem`` or ``initial`` is not of the expected type.
    """
    if not isinstance(problem, RangeProblem):
        raise InputError(f"solve_agent takes a RangeProblem (one agent's measurements), got {type(problem).__name__}; "
                         "build one with fglocal.RangeProblem(ref_position_m, local_position_m, range_m) or read a CSV")
    if not isinstance(params, SolveParams):
        raise InputError(f"params must be a fglocal.SolveParams, got {type(params).__name__}")
    if params.ins_drift is not None:
        raise InputError("solve_rigid fits one rigid frame; a drifting INS (params.ins_drift) is solved by fglocal.solve_agent")
    check_solvable(problem, params)
    run = _Run.begin(problem, params)
    try:
        init, robust_scale = _initialize(run, initial)
    except SolverError as exc:  # the initializer failed and the search, which could carry on, is off
        run.timings["total"] = time.perf_counter() - run.started
        return AgentResult.failed(problem.agent, str(exc), problem.num_measurements, timings_s=run.timings, model=run.model.name, dof=params.dof)
    searching = initial is None and params.robust is None and params.search.enabled
    if not searching and params.robust is None:  # the robust path's consensus is a search of its own
        why, fix = (("a caller's initial value", "solve without one") if initial is not None else ("--no-search", "drop --no-search"))
        checked = "" if run.model.heights_known else "; only the mirror of the solution was checked"
        run.findings.append(Finding(Code.SEARCH_OFF, f"no multi-hypothesis search ({why}): other minima were not looked for{checked}, so an "
                                    f"`ok` does not say that the solution is unique; {fix} to check"))
    candidates, num_starts = _search(run, init, searching)
    if params.robust is None:
        graph = _least_squares_graph(run, problem)
    else:
        sigma = problem.sigma_m if problem.sigma_known else robust_scale
        graph = AgentGraph(problem, run.model, sigma, robust=params.robust, robust_k=params.robust_k, calibration=run.calibration, frame=_frame(run, problem))
    wanted = params.search.polish if searching else None
    fit = _Fit(_refine(run, graph, candidates, wanted), graph, problem, np.ones(problem.num_measurements, bool), robust_scale_m=robust_scale)
    if params.robust is not None:
        fit = _reject_outliers(run, fit)
        num_starts = params.consensus.num_subsets(run.model)
    elif not searching:
        _check_mirror(run, fit)
    if not fit.best.converged:
        run.findings.append(Finding(Code.REFINEMENT_CAP, f"refinement {fit.best.stop_reason}"))
    noise = _noise_level(run, fit)
    residuals = _residuals(problem, fit.best)
    outliers = _outlier_flags(run, fit, noise, residuals)
    inliers = None if outliers is None else (fit.mask if fit.refit else ~np.array(outliers))
    test = _consistency(run, fit, noise, residuals)
    observability = _observability(run, fit, inliers)
    alternatives = _alternatives(run, fit)
    covariances = _uncertainty(run, fit, noise, observability)
    region = _region(run, fit, observability)
    sigmas = _world_sigmas(run, fit, covariances)
    run.findings.extend(_determination(run, sigmas, region, observability))
    partial = None if observability.observable else _partial(run, fit, noise, observability)
    status, reason = decide_status(run.findings)
    return _result(run, init=init, fit=fit, noise=noise, residuals=residuals, outliers=outliers, observability=observability, alternatives=alternatives,
                   covariances=covariances, status=status, reason=reason, num_starts=num_starts, test=test, region=region, partial=partial, sigmas=sigmas)


def _result(run: _Run, *, init, fit: _Fit, noise: _Noise, residuals, outliers, observability, alternatives, covariances, status, reason,
            num_starts: int, test: FitTest | None, region: Region | None, partial: PartialEstimate | None, sigmas: WorldSigmas | None) -> AgentResult:
    problem, params, best = run.problem, run.params, fit.best
    run.timings["total"] = time.perf_counter() - run.started
    return AgentResult.compose(
        problem.agent, status, reason, num_measurements=problem.num_measurements, model=run.model.name, dof=params.dof,
        pose=PosePart(best.world_R_local, np.asarray(best.world_t_local), problem.local_position_m),
        fit=FitPart(residuals, 1.0 if problem.sigma_m is None else problem.sigma_m, noise.sigma_m, noise.estimated, outliers, test),
        calibration=CalibrationPart(params.estimate_bias, best.bias_m, None if covariances is None else covariances.bias_var_m2,
                                    params.estimate_scale, best.scale, None if covariances is None else covariances.scale_var),
        uncertainty=UncertaintyPart(None if covariances is None else covariances.pose, None if covariances is None else covariances.model,
                                    sigmas, region, partial),
        diagnostics=DiagnosticsPart(tuple(run.findings), fisher=observability.fisher, initial=init.estimate, refinement=best,
                                    timings_s=dict(run.timings), alternatives=tuple(alternatives), observability=observability,
                                    num_starts=num_starts, num_minima=len(fit.minima), init_method=init.method, robust=params.robust,
                                    robust_k_sigma=params.robust_k_sigma))
