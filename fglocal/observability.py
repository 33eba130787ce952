"""What the geometry determines, measured before a solution is trusted.

* the Fisher information of the six pose parameters at the estimate (its rank and conditioning,
  in centred and scaled units; :func:`fglocal.uncertainty.fisher_information`);
* the rank of the paper's P = [A b]^T [A b] (Sec. III-A) on normalised coordinates;
* the count of measurements against the 7 that generic uniqueness needs (paper Sec. II-B);
* the shape of each trajectory (point, line, plane, volume) and whether the reference and the
  agent's recovered world trajectory share a plane (then a mirror solution exists);

and each finding explained in a sentence that says what to fly differently.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from fglocal.initialization import lifted_system
from fglocal.normalization import Normalization
from fglocal.problem import MIN_UNIQUE_MEASUREMENTS, RangeProblem
from fglocal.uncertainty import POSE_DOF, FisherInformation, fisher_information

#: A trajectory whose second (third) principal spread is below this fraction of its first is
#: treated as a straight line (a plane) exactly: the pose is then not determined.
EXACT_SHAPE_TOL = 1e-6
#: ... and below this fraction as *nearly* a line or a plane (weakly determined, mirror-prone).
NEAR_SHAPE_TOL = 0.02
#: Two line directions closer than this angle [deg] are parallel.
PARALLEL_DEG = 2.0


def _principal(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centred = points - points.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    s = np.concatenate([s, np.zeros(3 - len(s))]) / np.sqrt(len(points))
    return s, vt


def shape_of(points: np.ndarray, tol: float) -> str:
    """"point", "line", "plane" or "volume" by the principal spreads of ``points``."""
    s, _ = _principal(points)
    if s[0] <= 1e-12:
        return "point"
    if s[1] <= tol * s[0]:
        return "line"
    if s[2] <= tol * s[0]:
        return "plane"
    return "volume"


@dataclasses.dataclass(frozen=True)
class Observability:
    """Attributes:
        fisher: Fisher information at the estimate (rank, condition, weakest direction).
        p_rank: numerical rank of the paper's P = [A b]^T [A b] (at most 17; 16 without noise).
        a_rank: numerical rank of the lifted A (at most 16); below min(N, 16) the lifted system
            is degenerate (e.g. a flat reference trajectory).
        num_measurements: N; ``min_unique`` is the 7 that generic uniqueness needs.
        ref_shape, agent_shape: "line", "plane", "volume" (near tolerance NEAR_SHAPE_TOL).
        spreads_m: principal RMS spreads [m] of the reference, the agent's INS trajectory and the
            two together in world coordinates.
        nearly_coplanar: each trajectory lies close to a plane (the paper's "nearly coplanar"):
            reflecting the agent about the reference's plane then keeps the ranges, a mirror.
        observable: all six degrees of freedom are determined.
        reasons: one sentence per finding, with what to fly differently.
    """

    fisher: FisherInformation
    p_rank: int
    a_rank: int
    num_measurements: int
    min_unique: int
    ref_shape: str
    agent_shape: str
    spreads_m: dict
    nearly_coplanar: bool
    observable: bool
    reasons: tuple[str, ...]


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"


def assess(problem: RangeProblem, world_T_local: gtsam.Pose3) -> Observability:
    """Observability of ``problem`` at the estimate ``world_T_local``."""
    fisher = fisher_information(problem, world_T_local)
    norm = Normalization.for_problem(problem)
    a, b = lifted_system(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m)
    def rank(m):
        sv = np.linalg.svd(m, compute_uv=False)
        return int(np.sum(sv > 1e-9 * sv[0]))

    p_rank = rank(np.hstack([a, b[:, None]]))  # P = [A b]^T [A b] has the rank of [A b]
    a_rank = rank(a)

    rot = world_T_local.rotation().matrix()
    agent_world = problem.local_position_m @ rot.T + world_T_local.translation()
    ref_s, ref_v = _principal(problem.ref_position_m)
    agent_s, agent_v = _principal(problem.local_position_m)
    joint_s, _ = _principal(np.vstack([problem.ref_position_m, agent_world]))
    ref_exact, agent_exact = shape_of(problem.ref_position_m, EXACT_SHAPE_TOL), shape_of(problem.local_position_m, EXACT_SHAPE_TOL)
    ref_shape, agent_shape = shape_of(problem.ref_position_m, NEAR_SHAPE_TOL), shape_of(problem.local_position_m, NEAR_SHAPE_TOL)
    # Reflecting the agent's world points about the reference's plane keeps every range when the
    # reference is planar; it maps to a proper rotation when the agent's own points are planar too.
    nearly_coplanar = ref_shape in ("plane", "line") and agent_shape in ("plane", "line")

    reasons: list[str] = []
    observable = fisher.rank == POSE_DOF
    n = problem.num_measurements
    if n < MIN_UNIQUE_MEASUREMENTS:
        reasons.append(f"only {n} measurements: up to 40 transforms fit them exactly (paper Sec. II-B); a {MIN_UNIQUE_MEASUREMENTS}th range disambiguates")
    if ref_exact == "line" and agent_exact == "line":
        d_ref, d_agent = ref_v[0], rot @ agent_v[0]
        angle = np.degrees(np.arccos(min(1.0, abs(float(d_ref @ d_agent)))))
        if angle < PARALLEL_DEG:
            reasons.append(f"both agents flew straight parallel lines (direction {_fmt(d_ref)}): rotation about the common direction is not determined; fly a turn")
        else:
            reasons.append("both agents flew straight lines: rotation about each line is not determined; fly a turn")
        observable = False
    elif agent_exact == "line":
        reasons.append("the agent flew a straight line: rotation of its frame about that line is not determined; fly a turn")
        observable = False
    elif ref_exact == "line":
        reasons.append("the reference flew a straight line: rotating the agent about that line keeps every range; the reference must turn")
        observable = False
    elif fisher.rank < POSE_DOF:
        reasons.append(f"the geometry determines only {fisher.rank} of the 6 degrees of freedom (weakest direction [omega, v] = {_fmt(fisher.weakest_direction)}); change the flight pattern")
    if nearly_coplanar and observable:
        reasons.append(
            f"the trajectories are nearly coplanar (out-of-plane spread {ref_s[2]:.1f} m for the reference and {agent_s[2]:.1f} m for "
            f"the agent, against {ref_s[0]:.0f} m and {agent_s[0]:.0f} m in plane): reflecting the agent about the reference's plane "
            "keeps every range nearly unchanged, so the height is weakly determined and a mirror solution fits almost as well; "
            "vary the altitude of either agent")
    if a_rank < min(16, n) and observable:
        reasons.append(f"the lifted system A has rank {a_rank} of {min(16, n)} (paper's P: rank {p_rank}): "
                       "the SDP start is unreliable and the multi-start search carries the solution")
    spreads = {"reference": ref_s.tolist(), "agent": agent_s.tolist(), "joint": joint_s.tolist()}
    return Observability(fisher, p_rank, a_rank, n, MIN_UNIQUE_MEASUREMENTS, ref_shape, agent_shape, spreads, bool(nearly_coplanar), bool(observable), tuple(reasons))
