"""Results: what a solve found, how sure it is, and how it got there. Every field is documented."""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping

import gtsam
import numpy as np

from fglocal.initialization import InitialEstimate
from fglocal.observability import Observability
from fglocal.refinement import Refinement
from fglocal.uncertainty import FisherInformation, WorldSigmas


class Status(str, enum.Enum):
    """Verdict on one agent's estimate."""

    OK = "ok"  #: unique and well determined
    AMBIGUOUS = "ambiguous"  #: another solution fits as well (e.g. only six measurements)
    UNOBSERVABLE = "unobservable"  #: some degrees of freedom are not determined by the geometry
    FAILED = "failed"  #: no estimate could be computed (see ``status_reason``)


@dataclasses.dataclass(frozen=True)
class Alternative:
    """Another local minimum that fits statistically as well as the best.

    Attributes:
        world_R_local, world_t_local: its transform (T [m]).
        residual_rms_m: RMS of its residuals [m].
        cost: 0.5 * sum((residual / sigma)^2), as ``AgentResult.cost``.
        p_value: of the likelihood-ratio test "this minimum is the truth" (large = cannot reject).
        mean_altitude_m: mean world z of the agent under this solution [m].
        note: what distinguishes it, in plain language.
    """

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    residual_rms_m: float
    cost: float
    p_value: float
    mean_altitude_m: float
    note: str


@dataclasses.dataclass(frozen=True)
class AgentResult:
    """One GPS-denied agent's estimate of ``world_T_local`` (p_world = R p_local + T).

    Attributes:
        agent: the agent's name.
        status: see :class:`Status`; ``status_reason`` says why in one sentence.
        status_reason: plain-language reason for the status ("" when ok).
        world_R_local: 3x3 rotation, or None when failed.
        world_t_local: translation [m], or None when failed.
        covariance: 6x6 gtsam marginal of world_T_local (right tangent, [omega rad, v m] in the
            local frame), or None when the geometry does not determine it.
        sigma_m: range noise standard deviation used [m] (the per-measurement mean when given per
            row), or None when it could not be estimated (N <= 6).
        sigma_estimated: True when ``sigma_m`` was estimated from the residuals (N - 6 dof).
        residuals_m: (N,) |R l + T - x| - d at the estimate [m].
        residual_rms_m: RMS of ``residuals_m`` [m].
        cost: 0.5 * sum((residual / sigma)^2) with the sigma in use (unit sigma if unknown).
        num_measurements: N.
        world_sigmas: 1-sigma per world axis for T, the rotation and each waypoint; or None.
        waypoints_world_m: (N, 3) the agent's recovered world positions R l_k + T [m].
        fisher: Fisher information at the estimate (rank, conditioning).
        initial: the initial estimate (SDP diagnostics inside).
        refinement: the refinement's record (iterations, costs, stop reason).
        timings_s: seconds per stage ("sdp_compile", "sdp_solve", "procrustes", "refine",
            "marginals", "total").
        warnings: sentences about anything not clean (solver statuses, caps reached).
        alternatives: other minima statistically indistinguishable from this one (then the status
            is ambiguous), best first.
        observability: what the geometry determines (Fisher rank, P rank, shapes, reasons).
        num_starts: starts screened by the multi-hypothesis search (1 without it).
        num_minima: distinct refined minima found.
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
    world_sigmas: WorldSigmas | None
    waypoints_world_m: np.ndarray | None
    fisher: FisherInformation | None
    initial: InitialEstimate | None
    refinement: Refinement | None
    timings_s: Mapping[str, float]
    warnings: tuple[str, ...] = ()
    alternatives: tuple[Alternative, ...] = ()
    observability: Observability | None = None
    num_starts: int = 1
    num_minima: int = 1

    @property
    def world_T_local(self) -> gtsam.Pose3 | None:
        if self.world_R_local is None:
            return None
        return gtsam.Pose3(gtsam.Rot3(self.world_R_local), self.world_t_local)


@dataclasses.dataclass(frozen=True)
class StarResult:
    """Results for every agent of a star problem, keyed by agent name (input order)."""

    agents: Mapping[str, AgentResult]
    source: str = ""
