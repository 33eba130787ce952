"""Field realities: the gravity-aligned 4-DOF model, robust estimation and a range bias, in one solver.

:func:`solve_agent_field` is :func:`fglocal.solver.solve_agent` with three options
(:class:`FieldParams`): ``model`` "6dof" | "4dof" (:mod:`fglocal.gravity`), ``robust`` None |
"huber" | "cauchy" | "tukey" (:mod:`fglocal.robust`), ``estimate_bias`` (one constant range offset
per agent, d = |R l + T - x| + b + noise, estimated jointly). With the defaults it is not used:
the CLI keeps calling :func:`fglocal.solver.solve_agent`, unchanged.

Pipeline per agent: starting values (6 DOF least squares: the SDP + multi-hypothesis search of
:mod:`fglocal.solver`; 4 DOF: the exact lifted yaw search and the mirror of every start; robust:
the consensus of :mod:`fglocal.robust`, then an iterated least-squares refit on the inliers),
then gtsam LM of every start on the model's graph (in
centred coordinates, as :class:`fglocal.refinement.AgentGraph`), distinct minima, the
likelihood-ratio test for alternatives with the model's degrees of freedom, gtsam marginals, and
the observability verdict on the model's own Fisher information.

Covariance reported: always gtsam's 6x6 right-tangent covariance of world_T_local
([omega rad, v m], local axes). For 4 DOF the roll and pitch rows and columns are zero (see
:func:`fglocal.gravity.covariance_yaw_to_pose`) and ``yaw_sigma_deg`` is reported beside it. The
bias variance comes from the same joint marginal.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import gtsam
import numpy as np

from fglocal.errors import ProblemError, SolverError
from fglocal.factors import range_errors_and_jacobian
from fglocal.field_factors import MODELS, batch_field_range_factor, range_factors
from fglocal.gravity import (
    MIN_SOLVABLE_MEASUREMENTS_4DOF, MIN_UNIQUE_MEASUREMENTS_4DOF, YAW_DOF, covariance_yaw_to_pose, drz,
    lifted_yaw_minima, rz, sdp_yaw, translation_given_yaw, wrap_angle, yaw_errors_and_jacobian, yaw_of,
)
from fglocal.hypotheses import likelihood_ratio_close, mirror_of, plane_reflection, same_minimum, search_minima
from fglocal.keys import bias_key, pose_key
from fglocal.normalization import Normalization
from fglocal.observability import NEAR_SHAPE_TOL, Observability, assess, shape_of
from fglocal.problem import MIN_SOLVABLE_MEASUREMENTS, MIN_UNIQUE_MEASUREMENTS, RangeProblem, StarProblem
from fglocal.refinement import AgentGraph, Refinement, RefineSettings, lm_params, residuals_m
from fglocal.result import AgentResult, StarResult, Status
from fglocal.robust import ESTIMATOR_K, ESTIMATORS, ConsensusSettings, consensus, robust_noise_model
from fglocal.solver import SolveParams, _alternative, _initialize, _search_only_start, ambiguity_verdict, check_trajectories_move
from fglocal.uncertainty import RANK_RELATIVE_TOL, FisherInformation, world_sigmas


@dataclasses.dataclass(frozen=True)
class FieldParams:
    """How to solve each agent under field conditions.

    Attributes:
        model: "6dof" (full pose) or "4dof" (gravity-aligned: yaw and T only).
        robust: None (least squares) or the m-estimator "huber", "cauchy", "tukey".
        robust_k: the m-estimator's scale in units of sigma (None: the 95 %-efficiency constant,
            :data:`fglocal.robust.ESTIMATOR_K`).
        estimate_bias: estimate one constant range offset b [m] per agent jointly.
        outlier_sigma: a range whose residual exceeds this many sigma is flagged an outlier.
        one_sided: NLOS only lengthens a range, so only ranges *longer* than the fit by more than
            ``outlier_sigma`` are outliers (a short range is noise or a wrong fit, and is kept).
            Measured by ``scripts/bench_outliers.py`` against the two-sided test; False for two-sided.
        refit_inliers: after the robust fit, refit by least squares on the ranges not flagged
            (hard rejection, iterated until the set stops changing, each round from the robust
            minima and the model's least-squares starts; the reported estimate and covariance are
            that fit's, and the ranges flagged are exactly those left out).
        yaw_ring: 4 DOF: yaws spread evenly over the circle (T given each) started besides the
            lifted minima and the SDP rounding.
        consensus: settings of the robust consensus initializer.
        base: the 6-DOF least-squares machinery (initializer, search, LM settings).
    """

    model: str = "6dof"
    robust: str | None = None
    robust_k: float | None = None
    estimate_bias: bool = False
    outlier_sigma: float = 3.0
    one_sided: bool = True
    refit_inliers: bool = True
    yaw_ring: int = 16
    consensus: ConsensusSettings = ConsensusSettings()
    base: SolveParams = SolveParams()

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ProblemError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.robust is not None and self.robust not in ESTIMATORS:
            raise ProblemError(f"robust must be one of {', '.join(ESTIMATORS)} (or None), got {self.robust!r}")
        if self.robust_k is not None and not self.robust_k > 0:
            raise ProblemError(f"robust_k must be a positive number of sigmas, got {self.robust_k!r}")

    @property
    def dof(self) -> int:
        """Unknowns per agent: 6 or 4, plus one for the bias."""
        return (6 if self.model == "6dof" else YAW_DOF) + int(self.estimate_bias)

    @property
    def is_default(self) -> bool:
        return self.model == "6dof" and self.robust is None and not self.estimate_bias


def minimum_measurements(params: FieldParams) -> tuple[int, int]:
    """(fewest solvable, fewest unique) measurements for the model: 6/7 for 6 DOF, 4/5 for 4 DOF, +1 with a bias."""
    if params.model == "4dof":
        solvable, unique = MIN_SOLVABLE_MEASUREMENTS_4DOF, MIN_UNIQUE_MEASUREMENTS_4DOF
    else:
        solvable, unique = MIN_SOLVABLE_MEASUREMENTS, MIN_UNIQUE_MEASUREMENTS
    return solvable + int(params.estimate_bias), unique + int(params.estimate_bias)


def check_solvable_field(problem: RangeProblem, params: FieldParams) -> None:
    """:func:`fglocal.solver.check_solvable` with the model's own measurement count."""
    solvable, unique = minimum_measurements(params)
    n = problem.num_measurements
    if n < solvable:
        what = "yaw and T" if params.model == "4dof" else "R and T"
        bias = " and the range bias" if params.estimate_bias else ""
        raise ProblemError(f"agent {problem.agent!r}: {n} measurements cannot determine the {params.dof} unknowns of {what}{bias} "
                           f"(--model {params.model}); give at least {unique} ({solvable} can be solved but stay ambiguous)")
    check_trajectories_move(problem, "pose")


class FieldGraph:
    """One agent's graph for the field models, in centred coordinates.

    Variables: ``pose_key`` holds the centred ``Pose3`` (6 DOF) or the centred 4-vector
    [psi, T'] (4 DOF) with T' = R c_local + T - c_world; ``bias_key`` a 1-vector b [m].
    """

    def __init__(self, problem: RangeProblem, model: str, sigma_m, robust: str | None = None, robust_k: float | None = None,
                 estimate_bias: bool = False, weights=None):
        self.problem, self.model, self.estimate_bias = problem, model, estimate_bias
        self.key, self.bias_key = pose_key(0), bias_key(0) if estimate_bias else None
        self.world_centre = problem.ref_position_m.mean(axis=0)
        self.local_centre = problem.local_position_m.mean(axis=0)
        ref = problem.ref_position_m - self.world_centre
        local = problem.local_position_m - self.local_centre
        self.graph = gtsam.NonlinearFactorGraph()
        if robust is None:
            self.graph.add(batch_field_range_factor(model, self.key, ref, local, problem.range_m, sigma_m, self.bias_key))
        else:
            sigma = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, dtype=float), (problem.num_measurements,))
            noises = [robust_noise_model(robust, s, robust_k) for s in sigma]
            for factor in range_factors(model, self.key, ref, local, problem.range_m, noises, self.bias_key):
                self.graph.add(factor)
        self._agent_graph = AgentGraph(self.graph, self.key, self.world_centre, self.local_centre)

    def values(self, world_R_local, world_t_local, bias_m: float = 0.0) -> gtsam.Values:
        values = gtsam.Values()
        if self.model == "6dof":
            values.insert(self.key, self._agent_graph.centred_pose(world_R_local, world_t_local))
        else:
            psi = yaw_of(world_R_local)
            t_c = rz(psi) @ self.local_centre + np.asarray(world_t_local) - self.world_centre
            values.insert(self.key, np.concatenate([[psi], t_c]))
        if self.estimate_bias:
            values.insert(self.bias_key, np.array([float(bias_m)]))
        return values

    def unpack(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray, float]:
        """(world_R_local, world_t_local [m], bias [m]) of ``values``."""
        bias = float(values.atVector(self.bias_key)[0]) if self.estimate_bias else 0.0
        if self.model == "6dof":
            world = self._agent_graph.world_pose(values.atPose3(self.key))
            return world.rotation().matrix(), world.translation(), bias
        v = values.atVector(self.key)
        rot = rz(wrap_angle(v[0]))
        return rot, v[1:4] + self.world_centre - rot @ self.local_centre, bias

    def optimize(self, world_R_local, world_t_local, bias_m: float, settings: RefineSettings) -> tuple[Refinement, float]:
        """gtsam LM from the given start; returns the refinement record and the bias [m]."""
        start = time.perf_counter()
        values = self.values(world_R_local, world_t_local, bias_m)
        initial_cost = self.graph.error(values)
        optimizer = gtsam.LevenbergMarquardtOptimizer(self.graph, values, lm_params(settings))
        result = optimizer.optimize()
        iterations = optimizer.iterations()
        rot, trans, bias = self.unpack(result)
        converged = iterations < settings.max_iterations
        reason = (f"cost change fell below tolerance after {iterations} iterations" if converged
                  else f"stopped at the iteration cap ({settings.max_iterations}); the estimate may not be a minimum")
        record = Refinement(rot, trans, f"lm_{self.model}", iterations, initial_cost, self.graph.error(result), converged, reason, time.perf_counter() - start)
        return record, bias

    def covariances(self, world_R_local, world_t_local, bias_m: float, variance_scale: float = 1.0):
        """(6x6 right-tangent covariance of world_T_local, model covariance, bias variance [m^2] or None).

        The model covariance is 6x6 as the first for 6 DOF, and 4x4 over [psi rad, T m (world)]
        for 4 DOF. Raises RuntimeError from gtsam when the information matrix is singular.
        """
        values = self.values(world_R_local, world_t_local, bias_m)
        marginals = gtsam.Marginals(self.graph, values)
        keys = [self.key] + ([self.bias_key] if self.estimate_bias else [])
        joint = marginals.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix() * variance_scale
        d = 6 if self.model == "6dof" else 4
        pose_block = joint[:d, :d]
        bias_var = float(joint[d, d]) if self.estimate_bias else None
        if self.model == "6dof":
            cov6 = self._agent_graph.covariance_to_world(pose_block)
            return cov6, cov6, bias_var
        # [psi, T'] -> [psi, T]: T = T' + c_w - Rz(psi) c_l, so dT = dT' - (dRz c_l) dpsi.
        psi = yaw_of(world_R_local)
        jac = np.eye(4)
        jac[1:, 0] = -drz(psi) @ self.local_centre
        cov4 = jac @ pose_block @ jac.T
        return covariance_yaw_to_pose(world_R_local, cov4), cov4, bias_var


def field_fisher(problem: RangeProblem, model: str, world_R_local, world_t_local, estimate_bias: bool, mask=None) -> FisherInformation:
    """Fisher information of the model's unknowns (pose [+ bias]) in centred, scaled units.

    Like :func:`fglocal.uncertainty.fisher_information` (6 DOF) but for 4 DOF ([psi, T]) too and
    with the bias column (de/db = 1); ``mask`` keeps only the selected ranges (robust inliers).
    """
    keep = np.ones(problem.num_measurements, bool) if mask is None else np.asarray(mask, bool)
    local_c, world_c = problem.local_position_m.mean(axis=0), problem.ref_position_m.mean(axis=0)
    scale = max(float(np.mean(problem.range_m)), 1e-9)
    ref = (problem.ref_position_m - world_c) / scale
    local = (problem.local_position_m - local_c) / scale
    t_c = (world_R_local @ local_c + np.asarray(world_t_local) - world_c) / scale
    if model == "6dof":
        _, jac = range_errors_and_jacobian(gtsam.Pose3(gtsam.Rot3(world_R_local), t_c), ref, local, problem.range_m / scale)
    else:
        _, jac = yaw_errors_and_jacobian(np.concatenate([[yaw_of(world_R_local)], t_c]), ref, local, problem.range_m / scale)
    if estimate_bias:
        jac = np.hstack([jac, np.ones((len(jac), 1))])
    if problem.sigma_m is not None:
        jac = jac / (problem.sigma_m / problem.sigma_m.min())[:, None]
    jac = jac[keep]
    info = jac.T @ jac
    u, s, _ = np.linalg.svd(info)
    rank = int(np.sum(s > RANK_RELATIVE_TOL * s[0])) if s[0] > 0 else 0
    condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return FisherInformation(s, rank, condition, u[:, -1])


def field_observability(problem: RangeProblem, params: FieldParams, world_R_local, world_t_local, mask=None) -> Observability:
    """:func:`fglocal.observability.assess`, with the Fisher rank of the model's own unknowns.

    For 6 DOF without bias this is ``assess`` itself. Otherwise the shapes and the coplanarity
    finding are kept, and the verdict is the rank of the model's Fisher information: a
    gravity-aligned agent can be observable where a 6-DOF one is not (no rotation about a
    horizontal line is allowed), and a range bias adds one unknown that a geometry may not fix.
    """
    pose = gtsam.Pose3(gtsam.Rot3(world_R_local), np.asarray(world_t_local, dtype=float))
    base = assess(problem, pose)
    if params.model == "6dof" and not params.estimate_bias and mask is None:
        return base
    fisher = field_fisher(problem, params.model, world_R_local, world_t_local, params.estimate_bias, mask)
    observable = fisher.rank == params.dof
    if params.model == "6dof":
        observable = observable and base.observable
    names = ("[omega, v]" if params.model == "6dof" else "[yaw, tx, ty, tz]") + (" + bias" if params.estimate_bias else "")
    _, unique = minimum_measurements(params)
    reasons = []
    n = problem.num_measurements
    if n < unique:
        reasons.append(f"only {n} measurements: finitely many transforms fit them exactly; a {unique}th range disambiguates")
    keep_words = ("coplanar", "straight") if params.model == "4dof" else ("coplanar", "straight", "determines only", "lifted system")
    reasons += [r for r in base.reasons if any(w in r for w in keep_words) and not r.startswith("only ")]
    if fisher.rank < params.dof:
        weakest = "[" + ", ".join(f"{x:.2f}" for x in fisher.weakest_direction) + "]"
        reasons.append(f"the geometry determines only {fisher.rank} of the {params.dof} unknowns (weakest direction {names} = {weakest}); "
                       "change the flight pattern" + ("; a range bias needs ranges of varied length" if params.estimate_bias else ""))
    if params.model == "4dof":  # the 6-DOF sentences about lines speak of rotations a 4-DOF frame cannot make
        lines = [r for r in reasons if "straight" in r]
        reasons = [r for r in reasons if "straight" not in r]
        if lines and not observable:
            reasons.insert(0, "the trajectories are straight lines: the ranges see only the lines' relative placement, which leaves "
                              "the offset across them undetermined even with roll and pitch known; fly a turn or change altitude")
    return dataclasses.replace(base, fisher=fisher, observable=bool(observable), min_unique=unique, reasons=tuple(reasons))


@dataclasses.dataclass(frozen=True)
class FieldAgentResult(AgentResult):
    """:class:`fglocal.result.AgentResult` plus what the field options add.

    Attributes (besides the base class's):
        model: "6dof" or "4dof".
        robust: the m-estimator used, or None.
        yaw_sigma_deg: 1-sigma of the yaw [deg] (4 DOF; None for 6 DOF).
        model_covariance: 4x4 covariance of [psi rad, T m (world axes)] for 4 DOF, else None.
        outliers: per measurement, True when judged an outlier (robust only, else None).
        robust_k_sigma: the m-estimator's scale in sigma.
        range_bias_m: the estimated range bias b [m] (d = |.| + b), or None.
        range_bias_sigma_m: its 1-sigma [m], or None.
        init_method: how the starts were made when not by the 6-DOF SDP ("consensus",
            "yaw_search": the exact lifted yaw search, the small SDP, a yaw ring and mirrors).
        extra: further report fields (e.g. planning's per-waypoint information).
    """

    model: str = "6dof"
    robust: str | None = None
    yaw_sigma_deg: float | None = None
    model_covariance: np.ndarray | None = None
    outliers: tuple[bool, ...] | None = None
    robust_k_sigma: float | None = None
    range_bias_m: float | None = None
    range_bias_sigma_m: float | None = None
    init_method: str | None = None
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def dof(self) -> int:
        """Unknowns of the model: 6 or 4, plus one with a range bias."""
        return (6 if self.model == "6dof" else YAW_DOF) + int(self.range_bias_m is not None or bool(self.extra.get("estimate_bias")))

    def report_fields(self) -> dict:
        """The JSON fields this result adds to :func:`fglocal.report.agent_report`."""
        out = {"model": self.model, "dof": self.dof}
        if self.init_method is not None and self.initial is None:
            out["initialization"] = {"method": self.init_method, "starts": self.num_starts}
        if self.model == "4dof":
            out["yaw_sigma_deg"] = self.yaw_sigma_deg
            out["yaw_covariance"] = self.model_covariance
        if self.robust is not None:
            out["robust"] = {"estimator": self.robust, "k_sigma": self.robust_k_sigma}
            out["outliers"] = list(self.outliers) if self.outliers is not None else None
            out["num_outliers"] = int(sum(self.outliers)) if self.outliers is not None else None
        if self.range_bias_m is not None or self.robust is not None or self.extra.get("estimate_bias"):
            out["range_bias_m"] = self.range_bias_m
            out["range_bias_sigma_m"] = self.range_bias_sigma_m
        out.update({k: v for k, v in self.extra.items() if k != "estimate_bias"})
        return out

    def summary_lines(self) -> list[str]:
        lines = [f"  model {self.model}" + (f", yaw 1-sigma {self.yaw_sigma_deg:.2f} deg" if self.yaw_sigma_deg is not None else "")
                 + (f", robust {self.robust} (k = {self.robust_k_sigma:g} sigma)" if self.robust else "")]
        if self.init_method is not None and self.initial is None and self.refinement is not None:
            lines.append(f"  initialization {self.init_method}: {self.num_starts} starts, {self.num_minima} distinct minima refined by {self.refinement.method}")
        if self.outliers is not None:
            flagged = [k for k, o in enumerate(self.outliers) if o]
            lines.append(f"  outliers: {len(flagged)} of {len(self.outliers)} ranges" + (f" (rows {', '.join(map(str, flagged))})" if flagged else ""))
        if self.range_bias_m is not None:
            sigma = f" +- {self.range_bias_sigma_m:.2f}" if self.range_bias_sigma_m is not None else ""
            lines.append(f"  range bias {self.range_bias_m:.2f}{sigma} m")
        return lines


def _yaw_starts(problem: RangeProblem, params: FieldParams, norm: Normalization, weights) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """4-DOF starts: every minimum of the exact lifted yaw search, a coarse yaw ring, and the
    mirror (reflection about each trajectory's best-fit plane, projected onto a yaw) of each."""
    ref, local, ranges = norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m
    minima = lifted_yaw_minima(ref, local, ranges, weights, params.estimate_bias)
    starts = [(f"lifted_{k}", rz(psi), norm.translation_from_normalized(rz(psi), t_n), b * norm.scale_m) for k, (psi, t_n, b, _) in enumerate(minima[:6])]

    if not params.estimate_bias:  # the small SDP keeps S = |T|^2: a further, often better start
        psi_sdp, _ = sdp_yaw(ref, local, ranges, weights)
        if psi_sdp is not None:
            t_sdp, _, _ = translation_given_yaw(ref, local, ranges, np.array([psi_sdp]), weights)
            starts.append(("sdp", rz(psi_sdp), norm.translation_from_normalized(rz(psi_sdp), t_sdp[0]), 0.0))
    ring = np.linspace(-np.pi, np.pi, params.yaw_ring, endpoint=False)
    t_ring, b_ring, _ = translation_given_yaw(ref, local, ranges, ring, weights, params.estimate_bias)
    starts += [(f"yaw_ring_{k}", rz(p), norm.translation_from_normalized(rz(p), t), b * norm.scale_m) for k, (p, t, b) in enumerate(zip(ring, t_ring, b_ring))]
    world_plane, local_plane = plane_reflection(ref), plane_reflection(local)
    for name, rot, trans, b in list(starts[: len(minima[:6])]):
        m_rot, m_t = mirror_of(rot, norm.translation_to_normalized(rot, trans), world_plane, local_plane)
        psi = yaw_of(m_rot)
        starts.append((name + "+mirror", rz(psi), norm.translation_from_normalized(rz(psi), m_t), b))
    # A wrong yaw can put the lifted T many scene sizes away, where the cost is flat and LM stalls.
    return [st for st in starts if np.linalg.norm(norm.translation_to_normalized(st[1], st[2])) <= 10.0]


def _least_squares_starts(problem: RangeProblem, params: FieldParams, notes: list[str], timings: dict):
    """6-DOF starts: the SDP and multi-hypothesis search of the least-squares solver."""
    try:
        initial, init_notes = _initialize(problem, params.base)
        notes += init_notes
    except (SolverError, ProblemError) as exc:
        initial = _search_only_start(problem)
        notes.append(f"{exc}; continued from the multi-start search alone")
    if initial.sdp is not None:
        timings["sdp_compile"], timings["sdp_solve"] = initial.sdp.compile_s, initial.sdp.solve_s
    search = search_minima(problem, initial, params.base.hypotheses)
    timings["hypotheses"] = search.seconds
    return initial, [(s.name, s.world_R_local, s.world_t_local, 0.0) for s in search.minima[: params.base.hypotheses.polish]], search.num_starts


def _model_starts(problem: RangeProblem, params: FieldParams) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """The least-squares starts of ``params.model`` on ``problem``: the yaw search (4 DOF) or the
    SDP and multi-hypothesis search (6 DOF)."""
    if params.model == "4dof":
        weights = None if problem.sigma_m is None else (problem.sigma_m.min() / problem.sigma_m) ** 2
        return _yaw_starts(problem, params, Normalization.for_problem(problem), weights)
    return _least_squares_starts(problem, params, [], {})[1]


@dataclasses.dataclass
class _Minimum:
    refinement: Refinement
    bias_m: float

    @property
    def world_R_local(self):
        return self.refinement.world_R_local

    @property
    def world_t_local(self):
        return self.refinement.world_t_local

    @property
    def final_cost(self):
        return self.refinement.final_cost


def _refine_all(graph: FieldGraph, starts, settings: RefineSettings, scale_m: float, hyp) -> list[_Minimum]:
    kept: list[_Minimum] = []
    for _, rot, trans, bias in starts:
        record, b = graph.optimize(rot, trans, bias, settings)
        if not np.isfinite(record.final_cost):
            continue
        if not any(same_minimum(k.world_R_local, k.world_t_local, record.world_R_local, record.world_t_local, scale_m, hyp) for k in kept):
            kept.append(_Minimum(record, b))
        else:
            for k in kept:
                if same_minimum(k.world_R_local, k.world_t_local, record.world_R_local, record.world_t_local, scale_m, hyp) and record.final_cost < k.final_cost:
                    k.refinement, k.bias_m = record, b
    kept.sort(key=lambda m: m.final_cost)
    return kept


def _field_alternative(problem: RangeProblem, best: _Minimum, other: _Minimum, p_value: float):
    """:func:`fglocal.solver._alternative`, with each minimum's residuals taken with its own bias."""
    alternative = _alternative(problem, best.refinement, other.refinement, p_value)
    if best.bias_m == 0.0 and other.bias_m == 0.0:
        return alternative
    rms = lambda m: float(np.sqrt(np.mean((residuals_m(problem, m.world_R_local, m.world_t_local) + m.bias_m) ** 2)))  # noqa: E731
    note = alternative.note.rsplit("residual RMS ", 1)[0] + f"residual RMS {rms(other):.2f} m against {rms(best):.2f} m; range bias {other.bias_m:.1f} m against {best.bias_m:.1f} m"
    return dataclasses.replace(alternative, residual_rms_m=rms(other), note=note)


#: Rounds of hard rejection and least-squares refit at most (in practice 1-3 settle the set).
REJECTION_ROUNDS = 5


def _is_outlier(residuals_m: np.ndarray, limit_m, one_sided: bool) -> np.ndarray:
    """Residual = predicted - measured range: NLOS ranges come out too long, residual < -limit."""
    return residuals_m < -limit_m if one_sided else np.abs(residuals_m) > limit_m


def solve_agent_field(problem: RangeProblem, params: FieldParams = FieldParams()) -> FieldAgentResult:
    """Estimate one agent's transform under ``params`` (4 DOF, robust, bias), with covariance,
    alternatives, outlier flags and the bias.

    Raises:
        ProblemError: too few measurements for the model, or a stationary trajectory.
    """
    check_solvable_field(problem, params)
    start_time = time.perf_counter()
    timings: dict[str, float] = {}
    notes: list[str] = []
    n = problem.num_measurements
    norm = Normalization.for_problem(problem)
    scale_m = float(np.mean(problem.range_m))
    hyp = params.base.hypotheses
    k_sigma = None if params.robust is None else (params.robust_k or ESTIMATOR_K[params.robust])
    weights = None if problem.sigma_m is None else (problem.sigma_m.min() / problem.sigma_m) ** 2

    # 1. Starting values.
    t0 = time.perf_counter()
    initial, num_starts = None, 0
    robust_scale = None
    if params.robust is not None:
        hypotheses = consensus(problem, params.model, params.consensus, params.estimate_bias)
        starts = [(f"consensus_{k}", h.world_R_local, h.world_t_local, h.bias_m) for k, h in enumerate(hypotheses)]
        robust_scale = hypotheses[0].scale_m
        num_starts = params.consensus.num_subsets(params.model)
        w_plane, l_plane = plane_reflection(norm.world(problem.ref_position_m)), plane_reflection(norm.local(problem.local_position_m))
        flat = all(shape_of(p, NEAR_SHAPE_TOL) in ("plane", "line") for p in (problem.ref_position_m, problem.local_position_m))
        for name, rot, trans, b in (list(starts) if flat else []):  # nearly coplanar: the mirror of each consensus solution
            m_rot, m_t = mirror_of(rot, norm.translation_to_normalized(rot, trans), w_plane, l_plane)
            if params.model == "4dof":
                m_rot = rz(yaw_of(m_rot))
            starts.append((name + "+mirror", m_rot, norm.translation_from_normalized(m_rot, m_t), b))
    elif params.model == "4dof":
        starts = _yaw_starts(problem, params, norm, weights)
        num_starts = len(starts)
    else:
        initial, starts, num_starts = _least_squares_starts(problem, params, notes, timings)
    timings["initialization"] = time.perf_counter() - t0

    # 2. Refinement of every start on the model's graph.
    t0 = time.perf_counter()
    sigma_for_graph = problem.sigma_m if problem.sigma_known else (robust_scale if params.robust else None)
    graph = FieldGraph(problem, params.model, sigma_for_graph, params.robust, k_sigma, params.estimate_bias)
    minima = _refine_all(graph, starts, params.base.refine, scale_m, hyp)
    if not minima:
        raise SolverError(f"agent {problem.agent!r}: every refinement diverged; check the input")
    best = minima[0]
    if params.robust is not None and not problem.sigma_known:
        # Re-estimate sigma from the inliers of the first robust fit and refine again at that scale.
        r = residuals_m(problem, best.world_R_local, best.world_t_local) + best.bias_m
        inl = np.abs(r) <= params.outlier_sigma * robust_scale
        robust_scale = float(np.sqrt(np.sum(r[inl] ** 2) / max(inl.sum() - params.dof, 1)))
        graph = FieldGraph(problem, params.model, robust_scale, params.robust, k_sigma, params.estimate_bias)
        minima = _refine_all(graph, [("rescaled", m.world_R_local, m.world_t_local, m.bias_m) for m in minima], params.base.refine, scale_m, hyp)
        best = minima[0]
    fit_problem, fit_mask = problem, np.ones(n, bool)
    if params.robust is not None and params.refit_inliers:
        # Hard rejection, iterated until the set of ranges stops changing: least squares on the
        # ranges within outlier_sigma of the fit (sigma given, or re-estimated from the inliers of
        # the previous round), so the ranges flagged are exactly the ranges left out.
        scale = np.asarray(problem.sigma_m if problem.sigma_known else robust_scale)
        for _ in range(REJECTION_ROUNDS):
            r = residuals_m(problem, best.world_R_local, best.world_t_local) + best.bias_m
            mask = ~_is_outlier(r, params.outlier_sigma * scale, params.one_sided)
            if mask.sum() <= params.dof or (fit_problem is not problem and np.array_equal(mask, fit_mask)):
                break
            fit_mask, fit_problem = mask, problem.subset(mask)
            graph = FieldGraph(fit_problem, params.model, fit_problem.sigma_m, None, None, params.estimate_bias)
            # Every minimum is refit on the same ranges, so the alternatives' test compares like costs;
            # with them the least-squares starts on those ranges, because a robust minimum can lie in
            # the basin of a worse least-squares minimum.
            minima = _refine_all(graph, [("refit", m.world_R_local, m.world_t_local, m.bias_m) for m in minima] + _model_starts(fit_problem, params),
                                 params.base.refine, scale_m, hyp)
            best = minima[0]
            if not problem.sigma_known:
                r = residuals_m(problem, best.world_R_local, best.world_t_local) + best.bias_m
                scale = np.asarray(np.sqrt(np.sum(r[mask] ** 2) / max(mask.sum() - params.dof, 1)))
    timings["refine"] = time.perf_counter() - t0
    if not best.refinement.converged:
        notes.append(f"refinement {best.refinement.stop_reason}")

    # 3. Residuals, sigma, outliers.
    residuals = residuals_m(problem, best.world_R_local, best.world_t_local) + best.bias_m
    if problem.sigma_known:
        sigma, estimated, variance_scale = float(np.mean(problem.sigma_m)), False, 1.0
    elif params.robust is not None and fit_problem is problem:
        sigma, estimated, variance_scale = robust_scale, True, 1.0  # the robust graph already carries it
    else:  # from the residuals of the (inlier) least-squares fit, N_inliers - dof degrees of freedom
        dof_left = fit_problem.num_measurements - params.dof
        sigma = float(np.sqrt(np.sum(residuals[fit_mask] ** 2) / dof_left)) if dof_left > 0 else None
        estimated, variance_scale = True, (None if sigma is None else sigma**2)
    outliers = None
    if params.robust is not None:
        sigma_ref = problem.sigma_m if problem.sigma_known else (sigma if sigma is not None else robust_scale)
        flags = ~fit_mask if fit_problem is not problem else _is_outlier(residuals, params.outlier_sigma * np.asarray(sigma_ref), params.one_sided)
        outliers = tuple(bool(x) for x in flags)
    inlier = fit_mask if fit_problem is not problem else (np.ones(n, bool) if outliers is None else ~np.array(outliers))

    # 4. Observability, alternatives, status.
    observability = field_observability(problem, params, best.world_R_local, best.world_t_local, None if outliers is None else inlier)
    alternatives = []
    for other in minima[1:]:
        unit_weights = not problem.sigma_known and (params.robust is None or fit_problem is not problem)  # costs in m^2: F form
        close, p_value = likelihood_ratio_close(best.final_cost, other.final_cost, fit_problem.num_measurements, unit_weights, hyp.confidence, params.dof)
        if close:
            alternatives.append(_field_alternative(problem, best, other, p_value))
    _, unique = minimum_measurements(params)
    status, reason = ambiguity_verdict(alternatives, observability, n < unique)

    # 5. Covariance.
    t0 = time.perf_counter()
    covariance = model_cov = bias_var = None
    if not observability.observable:
        status, reason = Status.UNOBSERVABLE, "; ".join(observability.reasons) or "the geometry does not determine the pose"
    elif variance_scale is None:
        notes.append(f"sigma unknown and N - {params.dof} = 0 degrees of freedom: no covariance; pass --sigma")
    else:
        try:
            covariance, model_cov, bias_var = graph.covariances(best.world_R_local, best.world_t_local, best.bias_m, variance_scale)
        except RuntimeError as exc:
            detail = (str(exc).strip().splitlines() or ["gtsam: indeterminant linear system"])[0]
            status, reason = Status.UNOBSERVABLE, f"the information matrix is numerically singular ({detail}); the geometry barely determines the {params.dof} unknowns"
    timings["marginals"] = time.perf_counter() - t0

    cost = 0.5 * float(np.sum((residuals / (problem.sigma_m if problem.sigma_known else 1.0)) ** 2))
    determined = status != Status.UNOBSERVABLE
    pose = gtsam.Pose3(gtsam.Rot3(best.world_R_local), np.asarray(best.world_t_local, dtype=float))
    sigmas = world_sigmas(pose, covariance, problem.local_position_m) if covariance is not None and determined else None
    waypoints = problem.local_position_m @ best.world_R_local.T + best.world_t_local
    yaw_sigma = None
    if params.model == "4dof" and model_cov is not None and determined:
        yaw_sigma = float(np.degrees(np.sqrt(max(model_cov[0, 0], 0.0))))
    timings["total"] = time.perf_counter() - start_time
    return FieldAgentResult(
        agent=problem.agent, status=status, status_reason=reason,
        world_R_local=best.world_R_local if determined else None,
        world_t_local=np.asarray(best.world_t_local) if determined else None,
        covariance=covariance if determined else None, sigma_m=sigma, sigma_estimated=estimated, residuals_m=residuals,
        residual_rms_m=float(np.sqrt(np.mean(residuals**2))), cost=cost, num_measurements=n, world_sigmas=sigmas,
        waypoints_world_m=waypoints if determined else None, fisher=observability.fisher, initial=initial,
        refinement=best.refinement, timings_s=timings, warnings=tuple(notes),
        alternatives=tuple(alternatives) if determined else (), observability=observability,
        num_starts=num_starts, num_minima=len(minima),
        model=params.model, robust=params.robust, yaw_sigma_deg=yaw_sigma,
        model_covariance=model_cov if (params.model == "4dof" and determined) else None,
        outliers=outliers, robust_k_sigma=k_sigma,
        init_method="consensus" if params.robust is not None else ("yaw_search" if params.model == "4dof" else None),
        range_bias_m=best.bias_m if (params.estimate_bias and determined) else None,
        range_bias_sigma_m=(float(np.sqrt(max(bias_var, 0.0))) if bias_var is not None and determined else None),
    )


def solve_field(star: StarProblem, params: FieldParams = FieldParams()) -> StarResult:
    """:func:`solve_agent_field` for every agent of a star problem."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return StarResult({name: solve_agent_field(problem, params) for name, problem in star.agents.items()}, star.source)
