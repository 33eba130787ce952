"""What the geometry determines, measured before a solution is trusted.

* the Fisher information of the model's unknowns at the estimate (its rank and conditioning,
  in normalised units; :func:`fglocal.pipeline.uncertainty.fisher_information`);
* the rank of the paper's P = [A b]^T [A b] (Sec. III-A) on normalised coordinates;
* the count of measurements against the model's generic minimum (7 for 6 DOF, paper Sec. II-B);
* the shape of each trajectory (point, line, plane, volume) and whether the reference and the
  agent's recovered world trajectory share a plane (then a mirror solution exists);

and each finding as a :class:`fglocal.core.findings.Finding`: a code that decides the status and a
sentence that says what to fly differently.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.findings import Code, Effect, Finding
from fglocal.core.normalization import Normalization
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import rotate_rows
from fglocal.initialization.sdp import lifted_blocks
from fglocal.models import Model, get_model
from fglocal.pipeline.uncertainty import FisherInformation, fisher_information, undetermined_unknowns

#: A trajectory whose second (third) principal spread is below this fraction of its first is
#: treated as a straight line (a plane) exactly: the pose is then not determined.
EXACT_SHAPE_TOL = 1e-6
#: ... and below this fraction as *nearly* a line or a plane (weakly determined, mirror-prone).
NEAR_SHAPE_TOL = 0.02


def _principal(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centred = points - points.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    s = np.concatenate([s, np.zeros(3 - len(s))]) / np.sqrt(len(points))
    return s, vt


def shape_of(points: np.ndarray, tol: float) -> str:
    """"point", "line", "plane" or "volume" by the principal spreads of ``points``."""
    return _shape(_principal(points)[0], tol)


def _shape(s: np.ndarray, tol: float) -> str:
    """The shape of principal spreads ``s`` (descending)."""
    if s[0] <= 1e-12:
        return "point"
    if s[1] <= tol * s[0]:
        return "line"
    if s[2] <= tol * s[0]:
        return "plane"
    return "volume"


def is_nearly_flat(problem: RangeProblem) -> bool:
    """Both trajectories lie close to a plane (or a line): a mirror solution nearly fits."""
    return all(shape_of(p, NEAR_SHAPE_TOL) in ("plane", "line") for p in (problem.ref_position_m, problem.local_position_m))


@dataclasses.dataclass(frozen=True)
class TrajectoryShapes:
    """Exact and near shapes of both trajectories and their principal directions."""

    ref_exact: str
    agent_exact: str
    ref_shape: str
    agent_shape: str
    ref_direction: np.ndarray
    agent_direction: np.ndarray
    ref_spreads_m: np.ndarray
    agent_spreads_m: np.ndarray


def trajectory_shapes(problem: RangeProblem) -> TrajectoryShapes:
    ref_s, ref_v = _principal(problem.ref_position_m)
    agent_s, agent_v = _principal(problem.local_position_m)
    return TrajectoryShapes(_shape(ref_s, EXACT_SHAPE_TOL), _shape(agent_s, EXACT_SHAPE_TOL), _shape(ref_s, NEAR_SHAPE_TOL), _shape(agent_s, NEAR_SHAPE_TOL),
                            ref_v[0], agent_v[0], ref_s, agent_s)


@dataclasses.dataclass(frozen=True)
class Observability:
    """Attributes:
        fisher: Fisher information of the model's unknowns at the estimate (rank, condition, weakest direction).
        p_rank: numerical rank of the paper's P = [A b]^T [A b] (at most 17; 16 without noise).
        a_rank: numerical rank of the lifted A (at most 16); below min(N, 16) the lifted system
            is degenerate (e.g. a flat reference trajectory).
        num_measurements: N; ``min_unique`` is the count that generic uniqueness needs (7 for 6 DOF).
        ref_shape, agent_shape: "line", "plane", "volume" (near tolerance NEAR_SHAPE_TOL).
        spreads_m: principal RMS spreads [m] of the reference, the agent's INS trajectory and the
            two together in world coordinates.
        nearly_coplanar: each trajectory lies close to a plane (the paper's "nearly coplanar"):
            reflecting the agent about the reference's plane then keeps the ranges, a mirror.
        observable: every unknown of the model is determined.
        findings: what the geometry shows, each with a code and a sentence.
        determined, undetermined: with a singular information, the unknowns the geometry does and
            does not determine (:func:`fglocal.pipeline.uncertainty.undetermined_unknowns`); when
            the split is clean the determined ones are reported under ``partial``; () otherwise.
        exactly_planar: both trajectories lie exactly in a plane (or on a line).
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
    findings: tuple[Finding, ...]
    determined: tuple[str, ...] = ()
    undetermined: tuple[str, ...] = ()
    exactly_planar: bool = False

    @property
    def reasons(self) -> tuple[str, ...]:
        """The findings' sentences (the JSON report's ``observability.reasons``)."""
        return tuple(f.message for f in self.findings)


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"


def _rank(sv: np.ndarray) -> int:
    return int(np.sum(sv > 1e-9 * sv[0])) if sv[0] > 0 else 0


def lifted_singular_values(problem: RangeProblem, norm: Normalization) -> tuple[np.ndarray, np.ndarray]:
    """Singular values of [A b] and of A (paper eq. short z2, unweighted, normalised units): of the
    one chunk, or of an R factor accumulated chunk by chunk (it has the matrix's singular values, and
    its first 16 columns those of A), so a million-row problem needs no N x 17 SVD."""
    blocks = iter(lifted_blocks(problem, norm, weighted=False))
    r = next(blocks)
    for m in blocks:  # more than one chunk: reduce to the R factor as it goes
        r = np.asarray(np.linalg.qr(np.vstack([r, m]), mode="r"))
    return np.linalg.svd(r, compute_uv=False), np.linalg.svd(r[:, :16], compute_uv=False)


def _names(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def assess(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray, model: str | Model = "6dof",
           with_bias: RangeCalibration | bool = False, mask=None, *, scale: float = 0.0) -> Observability:
    """Observability of ``problem`` under ``model`` at the estimate (``with_bias``: the range
    calibration estimated, or a bool for the bias alone; ``scale`` its scale error; ``mask``: the ranges used)."""
    model = get_model(model)
    calibration = RangeCalibration.of(with_bias)
    rotation = np.asarray(world_R_local, dtype=float)
    fisher = fisher_information(problem, rotation, world_t_local, model, calibration, mask, scale=scale)
    dof = model.dof + calibration.count
    sv_ab, sv_a = lifted_singular_values(problem, Normalization.for_problem(problem))
    p_rank, a_rank = _rank(sv_ab), _rank(sv_a)  # P = [A b]^T [A b] has the rank of [A b]

    shapes = trajectory_shapes(problem)
    agent_world = rotate_rows(rotation, problem.local_position_m) + np.asarray(world_t_local)
    joint_s, _ = _principal(np.vstack([problem.ref_position_m, agent_world]))
    # Reflecting the agent's world points about the reference's plane keeps every range when the
    # reference is planar; it maps to a proper rotation when the agent's own points are planar too.
    nearly_coplanar = shapes.ref_shape in ("plane", "line") and shapes.agent_shape in ("plane", "line")
    exactly_planar = shapes.ref_exact in ("plane", "line") and shapes.agent_exact in ("plane", "line")

    findings: list[Finding] = []
    n = problem.num_measurements
    unique = model.min_unique + calibration.count
    if n < unique:
        findings.append(Finding(Code.TOO_FEW_FOR_UNIQUE, f"only {n} measurements: finitely many transforms fit them exactly "
                                f"({'up to 40, ' if model.uses_lifted_system else ''}paper Sec. II-B); a {unique}th range disambiguates"))
    findings += model.line_findings(problem, rotation, shapes, fisher.rank == dof)
    blocked = any(f.effect == Effect.UNOBSERVABLE for f in findings)
    determined: tuple[str, ...] = ()
    undetermined: tuple[str, ...] = ()
    if fisher.rank < dof:
        norm = model.normalization(problem)
        determined, undetermined = undetermined_unknowns(fisher, model, calibration, rotation, norm)
        if not determined:
            undetermined = ()  # no clean split: every unknown takes part in the free direction
    if fisher.rank < dof and not blocked:
        calibration_free = not determined or any(name in undetermined for name in calibration.names)
        hint = f"; {calibration.describe()} needs ranges of varied length" if calibration and calibration_free else ""
        if determined:
            findings.append(Finding(Code.RANK_DEFICIENT, f"the geometry determines only {fisher.rank} of the {dof} unknowns: "
                                    f"{_names(undetermined)} {'is' if len(undetermined) == 1 else 'are'} not determined "
                                    f"({_names(determined)} are, reported under partial); change the flight pattern{hint}"))
        else:
            names = "[" + ", ".join(fisher.names) + "]"
            findings.append(Finding(Code.RANK_DEFICIENT, f"the geometry determines only {fisher.rank} of the {dof} unknowns (weakest direction "
                                    f"{names} = {_fmt(fisher.weakest_direction)}); change the flight pattern{hint}"))
    observable = not any(f.effect == Effect.UNOBSERVABLE for f in findings)
    if exactly_planar and not model.heights_known and "line" not in (shapes.ref_exact, shapes.agent_exact):  # lines: their own findings
        findings.append(Finding(Code.PLANAR_DATA,
            f"both trajectories lie exactly in a plane (out-of-plane spread {shapes.ref_spreads_m[2]:.2g} m for the reference and "
            f"{shapes.agent_spreads_m[2]:.2g} m for the agent): the ranges cannot tell the agent from its mirror image about that plane"
            + (", and the height offset has no gradient when both planes are the same" if model.ins_attitude == "yaw" else "")  # a yaw model with free heights
            + "; if the heights are known in both frames (a ground robot ranging to beacons, z as given), solve with --model planar"))
    elif nearly_coplanar and observable and not model.heights_known:
        findings.append(Finding(Code.NEARLY_COPLANAR,
            f"the trajectories are nearly coplanar (out-of-plane spread {shapes.ref_spreads_m[2]:.1f} m for the reference and "
            f"{shapes.agent_spreads_m[2]:.1f} m for the agent, against {shapes.ref_spreads_m[0]:.0f} m and {shapes.agent_spreads_m[0]:.0f} m "
            "in plane): reflecting the agent about the reference's plane keeps every range nearly unchanged, so the height is weakly "
            "determined and a mirror solution fits almost as well; vary the altitude of either agent"))
    if model.uses_lifted_system and a_rank < min(16, n) and observable:
        findings.append(Finding(Code.LIFTED_RANK_DEFICIENT, f"the lifted system A has rank {a_rank} of {min(16, n)} (paper's P: rank {p_rank}): "
                                "the SDP start is unreliable and the multi-start search carries the solution"))
    spreads = {"reference": shapes.ref_spreads_m.tolist(), "agent": shapes.agent_spreads_m.tolist(), "joint": joint_s.tolist()}
    return Observability(fisher, p_rank, a_rank, n, unique, shapes.ref_shape, shapes.agent_shape, spreads, bool(nearly_coplanar),
                         bool(observable), tuple(findings), determined, undetermined, bool(exactly_planar))


def yaw_profile_rise(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray, model: Model, sigma_m,
                     bias_m: float = 0.0, scale: float = 0.0, grid: int = 72, iterations: int = 30, rows: int = 2048) -> float:
    """How far the yaw's profile cost rises over the whole circle, in chi-square units: the largest
    over ``grid`` yaws psi of min_T sum(r / sigma)^2 minus its value at the estimate, T (horizontal
    only for a model with heights known) re-fitted for each psi by damped Gauss-Newton from the
    estimate's T moved so that the agent's centroid stays put (the range calibration held at the
    estimate's). An inexact inner fit only raises the profile, so a small rise is conclusive: no
    yaw on the circle fits worse than the likelihood-ratio threshold, the yaw is not determined.
    At most ``rows`` evenly spaced ranges are used (a bound on the work of a huge agent)."""
    from fglocal.core.so3 import rz, rz_batch, yaw_of

    n = problem.num_measurements
    keep = np.unique(np.linspace(0, n - 1, min(rows, n)).round().astype(int))
    ref, local, d = problem.ref_position_m[keep], problem.local_position_m[keep], problem.range_m[keep]
    sigma = np.broadcast_to(np.asarray(sigma_m, dtype=float), (n,))[keep]
    centre = ref.mean(axis=0)
    ref = ref - centre
    dims = 2 if model.heights_known else 3
    psi0 = float(yaw_of(world_R_local))
    psi = psi0 + np.linspace(0.0, 2.0 * np.pi, grid, endpoint=False)
    rot = rz_batch(psi)
    c_l = local.mean(axis=0)
    t = (np.asarray(world_t_local, float) - centre + rz(psi0) @ c_l)[None] - np.einsum("kij,j->ki", rot, c_l)
    rotated = np.einsum("kij,nj->kni", rot, local)

    def cost_and_jacobian(t):
        diff = rotated + (t[:, None, :] - ref[None])
        dist = np.sqrt(np.sum(diff**2, axis=2))
        r = measurement.residuals(dist, bias_m, scale, d[None]) / sigma[None]
        # d r / d t (the yaw held): the pose rows with A = 0, B_t = the free translation axes
        jac = measurement.jacobian(measurement.unit_vectors(diff, dist)[..., :dims], dist, scale, RangeCalibration()) / sigma[None, :, None]
        return np.sum(r**2, axis=1), r, jac

    cost, r, jac = cost_and_jacobian(t)
    damping = np.full(grid, 1e-3)
    for _ in range(iterations):
        normal = np.einsum("kni,knj->kij", jac, jac)
        lifted = normal + damping[:, None, None] * np.diagonal(normal, axis1=1, axis2=2)[:, None, :] * np.eye(dims)[None]
        step = np.zeros_like(t)
        step[:, :dims] = -np.linalg.solve(lifted + 1e-12 * np.eye(dims)[None], np.einsum("kni,kn->ki", jac, r)[..., None])[..., 0]
        new_cost, new_r, new_jac = cost_and_jacobian(t + step)
        better = new_cost < cost
        t = np.where(better[:, None], t + step, t)
        cost, r, jac = np.where(better, new_cost, cost), np.where(better[:, None], new_r, r), np.where(better[:, None, None], new_jac, jac)
        damping = np.where(better, damping / 10.0, damping * 10.0)
    return float(np.max(cost) - cost[0])
