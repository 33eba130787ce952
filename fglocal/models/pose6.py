"""The full 6-DOF model: world_R_local any rotation, world_t_local any translation (the paper's problem).

Parameters: gtsam's ``Pose3`` tangent [omega, v] (rotation [rad] about local axes, then the
translation step in local axes: T' = T + R v), so the basis is B(R) = diag(I, R) and the model's
covariance *is* gtsam's 6x6 marginal. Starts: the paper's SDP relaxation (Sec. III-A/B) and the
multi-hypothesis starts of :mod:`fglocal.initialization.starts`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import gtsam
import numpy as np

from fglocal.core.findings import Code, Finding
from fglocal.core.measurement import pose3_rows, unit_vectors
from fglocal.core.problem import MIN_SOLVABLE_MEASUREMENTS, MIN_UNIQUE_MEASUREMENTS
from fglocal.core.so3 import exp_map
from fglocal.errors import ProblemError, SolverError
from fglocal.initialization.starts import Initialization, Start, pose6_starts, translation_given_rotation
from fglocal.models.base import Model

#: Two line directions closer than this angle [deg] are parallel.
PARALLEL_DEG = 2.0
#: The adaptive search trusts the SDP's own starts (and skips the random rotations when they
#: agree) only when the relaxation is this close to rank 1 (lambda_1 / lambda_2) ...
ADAPTIVE_TIGHT_RATIO = 1e3
#: ... and there are at least this many ranges (at N = 7 a tight relaxation still misleads).
ADAPTIVE_MIN_MEASUREMENTS = 8


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"


@dataclasses.dataclass(frozen=True)
class Pose6(Model):
    """Every rotation and translation: 6 unknowns (paper Sec. II)."""

    name: ClassVar[str] = "6dof"
    ins_attitude: ClassVar[str] = "quaternion"
    factor_columns: ClassVar[tuple[int, ...]] = (0, 1, 2, 3, 4, 5)  # [l x R^T u, R^T u, u] -> jacobian
    title: ClassVar[str] = "full pose"
    dof: ClassVar[int] = 6
    parameter_names: ClassVar[tuple[str, ...]] = ("omega_x", "omega_y", "omega_z", "v_x", "v_y", "v_z")
    unknowns: ClassVar[str] = "R and T"
    min_solvable: ClassVar[int] = MIN_SOLVABLE_MEASUREMENTS
    min_unique: ClassVar[int] = MIN_UNIQUE_MEASUREMENTS
    consensus_subsets: ClassVar[int] = 300
    consensus_subset_cap: ClassVar[int | None] = 10

    def basis(self, rotation: np.ndarray) -> np.ndarray:
        rotation = np.asarray(rotation)
        out = np.zeros(rotation.shape[:-2] + (6, 6))
        out[..., :3, :3] = np.eye(3)
        out[..., 3:, 3:] = rotation
        return out

    def project(self, rotation, translation):
        return rotation, translation

    def retract(self, rotation, translation, delta):
        """R Exp(omega), T + R v (gtsam's Pose3 retraction to first order, exactly as the screening always did)."""
        return np.matmul(rotation, exp_map(delta[:, :3])), translation + np.einsum("kij,kj->ki", rotation, delta[:, 3:])

    def jacobian(self, rotation, local, diff, dist):
        """[(l x R^T u)^T, (R^T u)^T]: the full Jacobian times diag(I, R) written out."""
        return pose3_rows(rotation, local, unit_vectors(diff, dist))

    def to_value(self, rotation, translation):
        return gtsam.Pose3(gtsam.Rot3(rotation), np.asarray(translation, dtype=float))

    def from_values(self, values, key):
        pose = values.atPose3(key)
        return pose.rotation().matrix(), np.asarray(pose.translation())

    @property
    def uses_lifted_system(self) -> bool:
        return True

    def initial_starts(self, problem, norm, data, params) -> Initialization:
        """The SDP (or linear) estimate and, with the search on, every multi-hypothesis start."""
        from fglocal.initialization.sdp import InitialEstimate, linear_initialize, sdp_initialize

        findings: list[Finding] = []
        try:
            if params.init == "linear":
                estimate = linear_initialize(problem, norm)
            else:
                try:
                    estimate = sdp_initialize(problem, params.sdp, norm, warn=False)
                except SolverError as exc:
                    if params.init == "auto" and problem.num_measurements >= 16:
                        findings.append(Finding(Code.SDP_FAILED, f"{exc}; fell back to the linear initializer"))
                        estimate = linear_initialize(problem, norm)
                    else:
                        raise
                if estimate.sdp is not None and estimate.sdp.status != "optimal":
                    findings.append(Finding(Code.SDP_NOT_OPTIMAL, f"agent {problem.agent!r}: SDP status {estimate.sdp.status}; the initial value may be poor"))
        except (SolverError, ProblemError) as exc:
            if not params.search.enabled:
                raise SolverError(str(exc)) from None
            rotation = np.eye(3)  # a neutral seed: the multi-start search carries the solution
            t_n = translation_given_rotation(data.ref, data.local, data.ranges, rotation)
            estimate = InitialEstimate(rotation, norm.translation_from_normalized(rotation, t_n), "search_only")
            findings.append(Finding(Code.SDP_FAILED, f"{exc}; continued from the multi-start search alone"))
        timings = {"procrustes": estimate.procrustes_s}
        if estimate.sdp is not None:
            timings.update(sdp_compile=estimate.sdp.compile_s, sdp_solve=estimate.sdp.solve_s)
        if params.search.enabled:
            starts = pose6_starts(estimate, params.search.random_starts, params.search.seed, norm, data)
        else:
            starts = [Start(estimate.method, estimate.world_R_local, norm.translation_to_normalized(estimate.world_R_local, estimate.world_t_local))]
        sdp = estimate.sdp
        confident = (sdp is not None and sdp.status == "optimal" and sdp.eigenvalue_ratio >= ADAPTIVE_TIGHT_RATIO
                     and problem.num_measurements >= ADAPTIVE_MIN_MEASUREMENTS)
        return Initialization(tuple(starts), estimate.method, estimate, tuple(findings), timings, confident)

    def line_findings(self, problem, rotation, shapes, fisher_full_rank):
        if shapes.ref_exact == "line" and shapes.agent_exact == "line":
            d_ref, d_agent = shapes.ref_direction, rotation @ shapes.agent_direction
            angle = np.degrees(np.arccos(min(1.0, abs(float(d_ref @ d_agent)))))
            if angle < PARALLEL_DEG:
                return [Finding(Code.PARALLEL_LINES, f"both agents flew straight parallel lines (direction {_fmt(d_ref)}): rotation about the "
                                "common direction is not determined; fly a turn")]
            return [Finding(Code.BOTH_LINES, "both agents flew straight lines: rotation about each line is not determined; fly a turn")]
        if shapes.agent_exact == "line":
            return [Finding(Code.AGENT_LINE, "the agent flew a straight line: rotation of its frame about that line is not determined; fly a turn")]
        if shapes.ref_exact == "line":
            return [Finding(Code.REFERENCE_LINE, "the reference flew a straight line: rotating the agent about that line keeps every range; "
                            "the reference must turn")]
        return []
