"""Results: what a solve found, how sure it is, and how it got there. Every field is documented.

One result type, :class:`AgentResult`, for every model and option, and one builder,
:meth:`AgentResult.compose`, that every solver calls (one agent, the drift chain, networks,
planning) with the result's parts: the pose (:class:`PosePart`), the fit to the ranges
(:class:`FitPart`), the range calibration (:class:`CalibrationPart`), the uncertainty and region
(:class:`UncertaintyPart`) and the diagnostics (:class:`DiagnosticsPart`), plus the drift or
planning extras. The builder holds the one rule of what a result may report: no numbers the
geometry does not fix (status ``unobservable``), nor a fit to ranges no transform can explain
(finding ``inconsistent_ranges``). :meth:`AgentResult.failed` builds the results that carry no pose.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping

import gtsam
import numpy as np

from fglocal.core.findings import Code, Effect, Finding, has
from fglocal.core.so3 import rotate_rows
from fglocal.initialization.sdp import InitialEstimate
from fglocal.pipeline.ambiguity import Alternative
from fglocal.pipeline.consistency import FitTest
from fglocal.pipeline.drift_summary import DriftSummary
from fglocal.pipeline.observability import Observability
from fglocal.pipeline.refine import Refinement
from fglocal.pipeline.regions import Region
from fglocal.pipeline.uncertainty import FisherInformation, PartialEstimate, WorldSigmas, world_sigmas


class Status(str, enum.Enum):
    """Verdict on one agent's estimate."""

    OK = "ok"  #: unique and determined: the 95 % region is small (and within the accuracy required)
    AMBIGUOUS = "ambiguous"  #: another solution fits as well (e.g. only six measurements)
    WEAK = "weak"  #: one solution, not determined well enough to act on: its 95 % region is large (or beyond the accuracy required)
    UNOBSERVABLE = "unobservable"  #: some degrees of freedom are not determined by the geometry
    INCONSISTENT = "inconsistent"  #: the data do not fit the model as stated (sigma too small, outliers, impossible ranges)
    FAILED = "failed"  #: no estimate could be computed (see ``status_reason``)
    BUFFERING = "buffering"  #: (RangeTracker only) too few ranges so far to attempt a solve; no pose yet


@dataclasses.dataclass(frozen=True)
class Prediction:
    """What ``fglocal plan`` adds: the transform assumed and the per-waypoint information.

    Attributes:
        assumed_R_local, assumed_t_local: the transform the ranges were predicted with.
        assumed_yaw_pitch_roll_deg: the same rotation as given on the command line [deg].
        rms_waypoint_sigma_m: RMS over waypoints of the predicted 1-sigma world position [m], or None.
        waypoint_information: per waypoint {"index", "t", "leverage", "information_share",
            "rms_waypoint_sigma_if_dropped_m"}.
        most_informative_waypoints: indices of the five largest leverages.
        region_95: the predicted 95 % region size from noisy draws solved by the pipeline
            ({"trials", "solved", "with_region", "waypoint_half_width_m": {"median", "p90"},
            "non_gaussian_fraction", "ambiguous_fraction"}), or None.
    """

    assumed_R_local: np.ndarray
    assumed_t_local: np.ndarray
    assumed_yaw_pitch_roll_deg: tuple[float, float, float]
    rms_waypoint_sigma_m: float | None = None
    waypoint_information: tuple[dict, ...] = ()
    most_informative_waypoints: tuple[int, ...] = ()
    region_95: dict | None = None


@dataclasses.dataclass(frozen=True)
class PosePart:
    """The pose a solver found: ``world_R_local``, ``world_t_local`` and the INS points it maps.

    Attributes:
        world_R_local, world_t_local: the estimate (p_world = R p_local + T).
        local_points_m: (N, 3) the agent's INS points; the waypoints are R l + T.
        waypoints_world_m: (N, 3) each range's own world position when it is not R l + T (the drift
            chain), else None.
    """

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    local_points_m: np.ndarray
    waypoints_world_m: np.ndarray | None = None

    @property
    def waypoints(self) -> np.ndarray:
        if self.waypoints_world_m is not None:
            return self.waypoints_world_m
        return rotate_rows(self.world_R_local, self.local_points_m) + np.asarray(self.world_t_local, dtype=float)


@dataclasses.dataclass(frozen=True)
class FitPart:
    """The ranges against the estimate.

    Attributes:
        residuals_m: (N,) residuals [m] (zeros for a plan's noise-free prediction).
        cost_sigma_m: the sigma of the reported cost 0.5 sum (r / sigma)^2: the sigma given (scalar or
            (N,)), or 1 when it is estimated.
        sigma_m, sigma_estimated: the range sigma used (its per-row mean) and whether it was estimated.
        outliers: per range, True when judged an outlier (robust only), else None.
        test: the chi-square goodness-of-fit test, or None.
    """

    residuals_m: np.ndarray
    cost_sigma_m: np.ndarray | float
    sigma_m: float | None
    sigma_estimated: bool
    outliers: tuple[bool, ...] | None = None
    test: FitTest | None = None


@dataclasses.dataclass(frozen=True)
class CalibrationPart:
    """The range calibration d = (1 + k) |R l + T - x| + b: which unknowns were free, their values and variances."""

    estimate_bias: bool = False
    bias_m: float | None = None
    bias_variance_m2: float | None = None
    estimate_scale: bool = False
    scale: float | None = None
    scale_variance: float | None = None

    @staticmethod
    def sigma(variance: float | None) -> float | None:
        return None if variance is None else float(np.sqrt(max(variance, 0.0)))


@dataclasses.dataclass(frozen=True)
class UncertaintyPart:
    """How sure: the marginal covariances, world-axis sigmas (computed from the pose covariance when
    not given), the 95 % region and, when only some unknowns are determined, the partial estimate."""

    covariance: np.ndarray | None = None
    model_covariance: np.ndarray | None = None
    world_sigmas: WorldSigmas | None = None
    region: Region | None = None
    partial: PartialEstimate | None = None


@dataclasses.dataclass(frozen=True)
class DiagnosticsPart:
    """How the solver got there: its stages' records, findings and notes."""

    findings: tuple[Finding, ...] = ()
    notes: tuple[str, ...] = ()
    fisher: FisherInformation | None = None
    initial: InitialEstimate | None = None
    refinement: Refinement | None = None
    timings_s: Mapping[str, float] = dataclasses.field(default_factory=dict)
    alternatives: tuple[Alternative, ...] = ()
    observability: Observability | None = None
    num_starts: int = 1
    num_minima: int = 1
    init_method: str | None = None
    robust: str | None = None
    robust_k_sigma: float | None = None


@dataclasses.dataclass(frozen=True)
class AgentResult:
    """One GPS-denied agent's estimate of ``world_T_local`` (p_world = R p_local + T).

    Attributes:
        agent: the agent's name.
        status: see :class:`Status`; ``status_reason`` says why in one sentence.
        status_reason: plain-language reason for the status ("" when ok).
        world_R_local: 3x3 rotation, or None when no pose is determined (see ``best_fit``).
        world_t_local: translation [m], or None when no pose is determined.
        covariance: 6x6 gtsam marginal of world_T_local (right tangent, [omega rad, v m] in the
            local frame), or None when the geometry does not determine it.
        sigma_m: range noise standard deviation used [m] (the per-measurement mean when given per
            row), or None when it could not be estimated (N <= dof).
        sigma_estimated: True when ``sigma_m`` was estimated from the residuals (N - dof).
        residuals_m: (N,) |R l + T - x| + b - d at the estimate [m].
        residual_rms_m: RMS of ``residuals_m`` [m].
        cost: 0.5 * sum((residual / sigma)^2) with the sigma given (unit sigma if unknown).
        num_measurements: N.
        world_sigmas: 1-sigma per world axis for T, the rotation and each waypoint; or None.
        waypoints_world_m: (N, 3) the agent's recovered world positions R l_k + T [m] (with
            ``--ins-drift`` each one's own position on the drift chain).
        fisher: Fisher information of the model's unknowns at the estimate.
        initial: the 6-DOF SDP or linear estimate (its diagnostics inside), or None.
        refinement: the best fit's refinement record (iterations, costs, stop reason); it holds the
            best-fit pose even when the status withholds it (``best_fit``).
        timings_s: seconds per stage ("sdp_compile", "sdp_solve", "procrustes", "initialization",
            "hypotheses", "refine", "marginals", "total").
        warnings: sentences about anything not clean (solver statuses, caps reached).
        alternatives: other minima statistically indistinguishable from this one (then the status
            is ambiguous), best first.
        observability: what the geometry determines (Fisher rank, P rank, shapes, findings).
        num_starts: starts the search began from (1 without it).
        num_minima: distinct refined minima found.
        model: the pose model's name ("6dof", "4dof", "planar").
        dof: unknowns: the model's, plus one per range calibration unknown (bias, scale).
        model_covariance: covariance of the model's own parameters at world_T_local (for 4 DOF the
            4x4 over [psi rad, T m (world axes)]), or None.
        init_method: how the starts were made ("sdp", "linear", "yaw_search", "consensus", "given", ...).
        findings: every finding of every stage, as (code, message).
        robust: the m-estimator used, or None.
        robust_k_sigma: its scale in units of sigma, or None.
        outliers: per measurement, True when judged an outlier (robust only, else None).
        estimate_bias: a range bias was estimated.
        range_bias_m, range_bias_sigma_m: the bias b [m] (d = (1 + k) |.| + b) and its 1-sigma, or None.
        estimate_scale: a range scale error was estimated.
        range_scale, range_scale_sigma: the scale error k [-] (d = (1 + k) |.| + b) and its 1-sigma, or None.
        partial: when the geometry determines only some unknowns (status unobservable), those
            unknowns with their uncertainty and the names of the others; else None.
        drift: with ``--ins-drift``, the chain's summary (:class:`fglocal.pipeline.drift_summary.DriftSummary`);
            ``world_R_local``/``world_t_local``/``covariance`` are then the frame at the first
            waypoint, and ``waypoints_world_m``/``world_sigmas`` each range's own position on the chain.
        prediction: what ``fglocal plan`` assumed and predicts (planning only), or None.
        fit: the chi-square goodness-of-fit test of the residuals against the given sigma (None
            when sigma is estimated, or without redundancy).
        region: the likelihood-ratio region (95 %) of the pose and of every waypoint
            (:class:`fglocal.pipeline.regions.Region`), honest where the Gaussian is not; None when
            not computed (no pose determined, or ``SolveParams.region=None``).
    """

    agent: str
    status: Status
    status_reason: str
    world_R_local: np.ndarray | None
    world_t_local: np.ndarray | None
    covariance: np.ndarray | None
    sigma_m: float | None
    sigma_estimated: bool
    residuals_m: np.ndarray | None
    residual_rms_m: float | None
    cost: float | None
    num_measurements: int
    world_sigmas: WorldSigmas | None = None
    waypoints_world_m: np.ndarray | None = None
    fisher: FisherInformation | None = None
    initial: InitialEstimate | None = None
    refinement: Refinement | None = None
    timings_s: Mapping[str, float] = dataclasses.field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    alternatives: tuple[Alternative, ...] = ()
    observability: Observability | None = None
    num_starts: int = 1
    num_minima: int = 1
    model: str = "6dof"
    dof: int = 6
    model_covariance: np.ndarray | None = None
    init_method: str | None = None
    findings: tuple[Finding, ...] = ()
    robust: str | None = None
    robust_k_sigma: float | None = None
    outliers: tuple[bool, ...] | None = None
    estimate_bias: bool = False
    range_bias_m: float | None = None
    range_bias_sigma_m: float | None = None
    prediction: Prediction | None = None
    fit: FitTest | None = None
    region: Region | None = None
    estimate_scale: bool = False
    range_scale: float | None = None
    range_scale_sigma: float | None = None
    partial: PartialEstimate | None = None
    drift: DriftSummary | None = None

    @classmethod
    def compose(cls, agent: str, status: Status, reason: str, *, num_measurements: int, model: str, dof: int,
                pose: PosePart | None = None, fit: FitPart | None = None, calibration: CalibrationPart = CalibrationPart(),
                uncertainty: UncertaintyPart = UncertaintyPart(), diagnostics: DiagnosticsPart = DiagnosticsPart(),
                drift: DriftSummary | None = None, prediction: Prediction | None = None) -> AgentResult:
        """The one builder of every result. The pose, its uncertainty, region, alternatives and
        calibration values are withheld when the geometry does not fix them (``unobservable``) or no
        transform explains the ranges (``inconsistent_ranges``); the partial estimate is withheld
        only in the second case. ``warnings`` are the notes and the findings whose effect is a warning."""
        findings = diagnostics.findings
        inconsistent = has(list(findings), Code.INCONSISTENT_RANGES)
        determined = pose is not None and status != Status.UNOBSERVABLE and not inconsistent
        keep = (lambda value: value if determined else None)  # noqa: E731
        covariance = keep(uncertainty.covariance)
        sigmas = keep(uncertainty.world_sigmas)
        if sigmas is None and covariance is not None and pose is not None and pose.waypoints_world_m is None:
            sigmas = world_sigmas(gtsam.Pose3(gtsam.Rot3(pose.world_R_local), np.asarray(pose.world_t_local, dtype=float)), covariance,
                                  pose.local_points_m)
        residuals = None if fit is None else np.asarray(fit.residuals_m, dtype=float)
        cal = calibration
        return cls(
            agent=agent, status=status, status_reason=reason,
            world_R_local=keep(None if pose is None else pose.world_R_local),
            world_t_local=keep(None if pose is None else np.asarray(pose.world_t_local, dtype=float)),
            covariance=covariance, sigma_m=None if fit is None else fit.sigma_m, sigma_estimated=fit is not None and fit.sigma_estimated,
            residuals_m=residuals, residual_rms_m=None if residuals is None else float(np.sqrt(np.mean(residuals**2))),
            cost=None if fit is None else 0.5 * float(np.sum((np.asarray(fit.residuals_m, dtype=float) / fit.cost_sigma_m) ** 2)),
            num_measurements=num_measurements, world_sigmas=sigmas, waypoints_world_m=keep(None if pose is None else pose.waypoints),
            fisher=diagnostics.fisher, initial=diagnostics.initial, refinement=diagnostics.refinement, timings_s=dict(diagnostics.timings_s),
            warnings=tuple(diagnostics.notes) + tuple(f.message for f in findings if f.effect == Effect.WARNING),
            alternatives=tuple(diagnostics.alternatives) if determined else (), observability=diagnostics.observability,
            num_starts=diagnostics.num_starts, num_minima=diagnostics.num_minima, model=model, dof=dof,
            model_covariance=keep(uncertainty.model_covariance), init_method=diagnostics.init_method, findings=tuple(findings),
            robust=diagnostics.robust, robust_k_sigma=diagnostics.robust_k_sigma, outliers=None if fit is None else fit.outliers,
            estimate_bias=cal.estimate_bias, range_bias_m=keep(cal.bias_m if cal.estimate_bias else None),
            range_bias_sigma_m=keep(cal.sigma(cal.bias_variance_m2)), prediction=prediction, fit=None if fit is None else fit.test,
            region=keep(uncertainty.region), estimate_scale=cal.estimate_scale, range_scale=keep(cal.scale if cal.estimate_scale else None),
            range_scale_sigma=keep(cal.sigma(cal.scale_variance)), partial=None if inconsistent else uncertainty.partial, drift=drift)

    @classmethod
    def failed(cls, agent: str, reason: str, num_measurements: int, *, timings_s=None, model: str = "6dof", dof: int = 6,
               status: Status = Status.FAILED, initial=None, findings: tuple[Finding, ...] = ()) -> AgentResult:
        """A result without any estimate: ``status`` (failed, or unobservable when the data do not
        reach the agent) and the reason."""
        notes = (reason,) if status == Status.FAILED else ()
        return cls.compose(agent, status, reason, num_measurements=num_measurements, model=model, dof=dof,
                           diagnostics=DiagnosticsPart(findings=findings, notes=notes, initial=initial, timings_s=dict(timings_s or {})))

    @property
    def world_T_local(self) -> gtsam.Pose3 | None:
        """The estimate as a ``gtsam.Pose3``; None when the status withholds it."""
        if self.world_R_local is None:
            return None
        return gtsam.Pose3(gtsam.Rot3(self.world_R_local), np.asarray(self.world_t_local, dtype=float))

    @property
    def best_fit(self) -> Refinement | None:
        """The least-cost fit found, even when the status withholds the pose (unobservable):
        ``best_fit.world_T_local`` is a ``gtsam.Pose3`` of it. None when nothing was fitted."""
        return self.refinement

    @property
    def best_fit_world_T_local(self) -> gtsam.Pose3 | None:
        """The least-cost fit as a ``gtsam.Pose3`` even when the status withholds the pose
        (``world_T_local`` is None when unobservable): a value to insert into ``gtsam.Values`` as a
        starting point, not an estimate the data determine. None when nothing was fitted."""
        return None if self.refinement is None else self.refinement.world_T_local

    @property
    def yaw_sigma_deg(self) -> float | None:
        """1-sigma of the yaw [deg] for a model with a yaw parameter (4 DOF), else None."""
        from fglocal.models import get_model

        names = get_model(self.model).parameter_names
        if "yaw" not in names or self.model_covariance is None:
            return None
        k = names.index("yaw")
        return float(np.degrees(np.sqrt(max(self.model_covariance[k, k], 0.0))))

    @property
    def num_outliers(self) -> int | None:
        return None if self.outliers is None else int(sum(self.outliers))

    def findings_with(self, effect: Effect) -> list[Finding]:
        return [f for f in self.findings if f.effect == effect]


@dataclasses.dataclass(frozen=True)
class StarResult:
    """Results for every agent of a star problem, keyed by agent name (input order)."""

    agents: Mapping[str, AgentResult]
    source: str = ""
