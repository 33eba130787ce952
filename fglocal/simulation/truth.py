"""A solve against its ground truth (``fglocal solve --truth FILE``): errors, NEES, region coverage.

Per agent, from a :class:`fglocal.io.truth_files.AgentTruthRecord`:

* the waypoint errors |p_hat_k - p_k| (recovered world positions against the true ones; 2-D when the
  truth has no height): RMS and max [m];
* with a true pose: the rotation error (geodesic angle) [deg] and the translation error [m], and the
  pose NEES xi^T C^-1 xi with xi = Log(world_T_local_hat^-1 world_T_local_true) in gtsam's right
  tangent ([omega rad, v m], the covariance's own; :func:`fglocal.simulation.crlb.nees`), on the
  rank of C (6 for 6 DOF, fewer for the constrained models: the pseudo-inverse on its range); an
  honest covariance gives NEES ~ chi-square(rank), mean rank;
* the share of the true waypoints inside their 95 % likelihood-ratio region
  (:meth:`fglocal.pipeline.regions.Region.contains_waypoints`; about 0.95 when the region is honest,
  over many draws).
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.errors import InputError
from fglocal.io.truth_files import AgentTruthRecord
from fglocal.pipeline.result import AgentResult
from fglocal.simulation.crlb import nees, pose_error_xi
from fglocal.simulation.sweep import waypoint_coverage

#: Truth and measurement times further apart than this [s] are different rows.
TIME_MATCH_S = 1e-3


@dataclasses.dataclass(frozen=True)
class TruthComparison:
    """One agent's estimate against its truth; a field is None when the truth or the result lacks it.

    Attributes:
        waypoint_dims: 3, or 2 when the truth has no height (horizontal errors).
        waypoint_error_rms_m, waypoint_error_max_m: RMS and max over the ranges of |p_hat_k - p_k| [m].
        rotation_error_deg: geodesic angle between the estimated and the true world_R_local [deg].
        translation_error_m: |T_hat - T| [m].
        pose_nees, pose_nees_dof: the pose NEES against the reported covariance and its dof (the
            covariance's rank).
        region_share: share of the true waypoints inside their 95 % region.
        gaussian_share: share inside the 95 % ellipsoids of the gtsam marginal (3-D truth only), for comparison.
        region_level: the region's level (0.95).
        notes: why a figure is missing.
    """

    waypoint_dims: int
    waypoint_error_rms_m: float | None = None
    waypoint_error_max_m: float | None = None
    rotation_error_deg: float | None = None
    translation_error_m: float | None = None
    pose_nees: float | None = None
    pose_nees_dof: int | None = None
    region_share: float | None = None
    region_level: float | None = None
    gaussian_share: float | None = None
    notes: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {f.name: (list(getattr(self, f.name)) if f.name == "notes" else getattr(self, f.name)) for f in dataclasses.fields(self)}

    def summary(self) -> str:
        """One line for the solve summary."""
        parts = []
        if self.waypoint_error_rms_m is not None:
            parts.append(f"waypoint error RMS {self.waypoint_error_rms_m:.3g} m, max {self.waypoint_error_max_m:.3g} m"
                         + (" (horizontal)" if self.waypoint_dims == 2 else ""))
        if self.rotation_error_deg is not None:
            parts.append(f"rotation {self.rotation_error_deg:.3g} deg, translation {self.translation_error_m:.3g} m")
        if self.pose_nees is not None:
            parts.append(f"pose NEES {self.pose_nees:.3g} ({self.pose_nees_dof} dof)")
        if self.region_share is not None:
            parts.append(f"{100 * self.region_share:.1f} % of the true waypoints inside the {100 * (self.region_level or 0.95):g} % region"
                         + ("" if self.gaussian_share is None else f" ({100 * self.gaussian_share:.1f} % inside the Gaussian 95 % ellipsoids)"))
        text = "; ".join(parts) or "nothing to compare"
        return f"  truth: {text}" + (f" ({'; '.join(self.notes)})" if self.notes else "")


def pose_nees(estimate: gtsam.Pose3, truth: gtsam.Pose3, covariance: np.ndarray) -> tuple[float, int]:
    """(NEES, dof) of ``truth`` = ``estimate`` * Exp(xi) against ``covariance`` (6x6, right tangent at the estimate)."""
    xi = pose_error_xi(estimate.rotation().matrix(), estimate.translation(), truth.rotation().matrix(), truth.translation())
    cov = np.asarray(covariance, dtype=float)
    d = 1.0 / np.sqrt(np.maximum(np.diagonal(cov), 1e-300))  # scaled units: rad and m blocks differ by orders
    scaled = cov * d[:, None] * d[None, :]
    rank = int(np.linalg.matrix_rank(scaled, tol=1e-9 * max(float(np.linalg.norm(scaled, 2)), 1e-300), hermitian=True))
    if rank == 6:
        return nees(xi, cov), 6
    e = xi * d  # the constrained models: on the covariance's range (their fixed unknowns are exact in the truth)
    return float(e @ np.linalg.pinv(scaled, rcond=1e-9, hermitian=True) @ e), rank


def check_truth(truth: AgentTruthRecord, problem: RangeProblem) -> None:
    """One line when ``truth`` is not that of ``problem`` (another count of rows, other times)."""
    positions, n = truth.world_position_m, problem.num_measurements
    if positions is not None and len(positions) != n:
        raise InputError(f"--truth: agent {problem.agent!r} has {n} ranges but its truth {len(positions)} positions; "
                         "give the truth of this measurement file (one row per range, in its order)")
    if positions is not None and truth.time_s is not None and problem.time_s is not None:
        worst = float(np.max(np.abs(truth.time_s - problem.time_s)))
        if worst > TIME_MATCH_S:
            raise InputError(f"--truth: agent {problem.agent!r}: the truth's times differ from the ranges' by up to {worst:.3g} s; "
                             "give the truth of this measurement file")


def compare_to_truth(result: AgentResult, truth: AgentTruthRecord, problem: RangeProblem) -> TruthComparison:
    """``result`` of ``problem`` against ``truth`` (see the module docstring)."""
    check_truth(truth, problem)
    notes: list[str] = []
    positions = truth.world_position_m
    dims = 3 if positions is None else positions.shape[1]
    fields: dict = {}
    estimated = result.waypoints_world_m
    if positions is not None and estimated is not None:
        error = np.linalg.norm(np.asarray(estimated)[:, :dims] - positions, axis=1)
        fields.update(waypoint_error_rms_m=float(np.sqrt(np.mean(error**2))), waypoint_error_max_m=float(error.max()))
    elif positions is not None:
        notes.append(f"no recovered positions ({result.status.value})")
    pose = result.world_T_local
    if truth.world_R_local is not None and truth.world_t_local is not None and pose is not None:
        true_pose = gtsam.Pose3(gtsam.Rot3(truth.world_R_local), np.asarray(truth.world_t_local, dtype=float))
        fields.update(rotation_error_deg=float(np.degrees(geodesic_angle_rad(np.asarray(result.world_R_local), truth.world_R_local))),
                      translation_error_m=float(np.linalg.norm(np.asarray(result.world_t_local) - truth.world_t_local)))
        if result.covariance is not None:
            value, dof = pose_nees(pose, true_pose, result.covariance)
            fields.update(pose_nees=value, pose_nees_dof=dof)
        else:
            notes.append("no covariance: no NEES")
    elif truth.world_R_local is None:
        notes.append("the truth has no pose: positions only")
    if dims == 3 and estimated is not None and positions is not None:  # the sweep's own measure: region and Gaussian shares
        fields["region_share"], fields["gaussian_share"] = waypoint_coverage(result, positions, problem.local_position_m)
    region = result.region
    if region is not None and positions is not None:
        fields["region_level"] = float(region.level)
        if dims == 2 and region.waypoint_dims == 2:  # a 2-D truth tests only the planar model's flat regions
            points = np.column_stack([positions, np.asarray(estimated)[:, 2]])  # the given heights: not tested
            fields["region_share"] = float(np.mean(region.contains_waypoints(points)))
        elif dims == 2:
            notes.append("a 3-D region and a truth without heights: no region share")
    elif positions is not None:
        notes.append("no 95 % region in the result (--no-region, no pose, or the region could not be computed)")
    return TruthComparison(dims, notes=tuple(notes), **fields)


def match_truths(truths: dict[str, AgentTruthRecord], problems: dict[str, RangeProblem]) -> dict[str, AgentTruthRecord]:
    """Each agent's truth (a truth CSV without agents is the only agent's), checked against its
    ranges before any solving; agents without a truth are left out."""
    if "" in truths:
        if len(problems) != 1:
            raise InputError(f"--truth: the truth CSV has no agent column but the input has {len(problems)} agents; add an agent column")
        truths = {next(iter(problems)): truths[""]}
    unknown = sorted(set(truths) - set(problems))
    if unknown and not set(truths) & set(problems):
        raise InputError(f"--truth: no agent of the input is in the truth (it has {', '.join(unknown)}); give the truth of this file")
    matched = {name: truths[name] for name in problems if name in truths}
    for name, truth in matched.items():
        check_truth(truth, problems[name])
    return matched


def compare_star(results: dict, truths: dict[str, AgentTruthRecord], problems: dict[str, RangeProblem]) -> dict[str, TruthComparison | None]:
    """Every agent of a star against its truth from :func:`match_truths` (None without one)."""
    return {name: (compare_to_truth(results[name], truths[name], problems[name]) if name in truths else None) for name in problems}
