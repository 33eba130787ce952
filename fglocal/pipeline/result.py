"""Results: what a solve found, how sure it is, and how it got there. Every field is documented.

One result type, :class:`AgentResult`, for every model and option; :meth:`AgentResult.failed`
and :meth:`AgentResult.unlocalized` build the results that carry no pose.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping

import gtsam
import numpy as np

from fglocal.core.findings import Effect, Finding
from fglocal.initialization.sdp import InitialEstimate
from fglocal.pipeline.ambiguity import Alternative
from fglocal.pipeline.consistency import FitTest
from fglocal.pipeline.drift_summary import DriftSummary
from fglocal.pipeline.observability import Observability
from fglocal.pipeline.refine import Refinement
from fglocal.pipeline.regions import Region
from fglocal.pipeline.uncertainty import FisherInformation, PartialEstimate, WorldSigmas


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
    def failed(cls, agent: str, reason: str, num_measurements: int, *, timings_s=None, model: str = "6dof", dof: int = 6,
               status: Status = Status.FAILED, initial=None, findings: tuple[Finding, ...] = ()) -> AgentResult:
        """A result without any estimate: ``status`` (failed, or unobservable when the data do not
        reach the agent) and the reason."""
        return cls(agent=agent, status=status, status_reason=reason, world_R_local=None, world_t_local=None, covariance=None,
                   sigma_m=None, sigma_estimated=False, residuals_m=None, residual_rms_m=None, cost=None,
                   num_measurements=num_measurements, initial=initial, timings_s=dict(timings_s or {}),
                   warnings=(reason,) if status == Status.FAILED else (), model=model, dof=dof, findings=findings)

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
