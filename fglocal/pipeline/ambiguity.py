"""Ambiguity: which other local minima fit statistically as well as the best, and what they are.

Another minimum is reported when the likelihood-ratio test cannot reject it as the truth
(:func:`likelihood_ratio_close`); each is described in plain language (a mirror about the
reference's plane, or another minimum with its rotation and translation differences).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import geodesic_angle_rad, rotate_rows
from fglocal.initialization.starts import plane_reflection
from fglocal.pipeline.refine import Refinement, residuals_m


@dataclasses.dataclass(frozen=True)
class Alternative:
    """Another local minimum that fits statistically as well as the best.

    Attributes:
        world_R_local, world_t_local: its transform (T [m]).
        residual_rms_m: RMS of its residuals [m] (with its own range bias and scale).
        cost: 0.5 * sum((residual / sigma)^2), as ``AgentResult.cost``.
        p_value: of the likelihood-ratio test "this minimum is the truth" (large = cannot reject).
        mean_altitude_m: mean world z of the agent under this solution [m].
        note: what distinguishes it, in plain language.
        range_bias_m: its range bias [m], or None without a bias.
        range_scale: its range scale error k [-], or None without a scale.
    """

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    residual_rms_m: float
    cost: float
    p_value: float
    mean_altitude_m: float
    note: str
    range_bias_m: float | None = None
    range_scale: float | None = None

    @property
    def world_T_local(self):
        import gtsam

        return gtsam.Pose3(gtsam.Rot3(self.world_R_local), np.asarray(self.world_t_local, dtype=float))


def likelihood_ratio_close(cost_best: float, cost_other: float, num_measurements: int, sigma_estimated: bool, confidence: float, dof: int = 6) -> tuple[bool, float]:
    """Is another minimum statistically indistinguishable from the best? Returns (close, p-value).

    ``cost`` = 0.5 sum((r / sigma)^2). If the other minimum were the truth, the likelihood ratio
    2 (cost_other - cost_best) would be chi-square with ``dof`` dof (Wilks; 6 for a pose, 4 for a
    gravity-aligned one, 3 for a planar one, one more per range calibration unknown); with sigma estimated from the best fit's
    residuals, (delta SSR / dof) / (SSR_best / (N - dof)) is F(dof, N - dof). "Close" means the
    test cannot reject it at ``confidence``.
    """
    from scipy import special  # the survival functions scipy.stats.f / chi2 call, without their per-call overhead

    delta = max(2.0 * (cost_other - cost_best), 0.0)
    residual_dof = num_measurements - dof
    if residual_dof <= 0:
        return True, 1.0
    if sigma_estimated:
        statistic = (delta / dof) / max(2.0 * cost_best / residual_dof, 1e-300)
        p_value = float(special.fdtrc(dof, residual_dof, statistic))
    else:
        p_value = float(special.chdtrc(dof, delta))
    return p_value > 1.0 - confidence, p_value


def describe_alternatives(problem: RangeProblem, best: Refinement, others: list[tuple[Refinement, float]], calibration=False) -> list[Alternative]:
    """Describe each (other minimum, its p-value) against ``best`` in plain language (residuals with
    each one's own bias and scale; ``calibration`` a :class:`fglocal.core.calibration.RangeCalibration`,
    or a bool for the bias)."""
    if not others:
        return []
    calibration = RangeCalibration.of(calibration)
    best_world = rotate_rows(best.world_R_local, problem.local_position_m) + best.world_t_local
    householder, offset = plane_reflection(problem.ref_position_m)
    mirrored = best_world @ householder.T + offset
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d**2, axis=1))))  # noqa: E731
    best_rms = float(np.sqrt(np.mean(residuals_m(problem, best.world_R_local, best.world_t_local, best.bias_m, best.scale) ** 2)))
    best_altitude = float(best_world[:, 2].mean())
    out = []
    for other, p_value in others:
        other_world = rotate_rows(other.world_R_local, problem.local_position_m) + other.world_t_local
        residual_rms = float(np.sqrt(np.mean(residuals_m(problem, other.world_R_local, other.world_t_local, other.bias_m, other.scale) ** 2)))
        altitude = float(other_world[:, 2].mean())
        fit = f"residual RMS {residual_rms:.2f} m against {best_rms:.2f} m"
        if calibration.bias:
            fit += f"; range bias {other.bias_m:.1f} m against {best.bias_m:.1f} m"
        if calibration.scale:
            fit += f"; range scale error {other.scale:.4f} against {best.scale:.4f}"
        if rms(mirrored - other_world) < 0.25 * rms(best_world - other_world):
            note = (f"mirror solution: the agent reflected about the reference trajectory's plane; mean altitude {altitude:.0f} m "
                    f"against {best_altitude:.0f} m; {fit}")
        else:
            note = (f"another local minimum: rotation differs by {np.degrees(geodesic_angle_rad(best.world_R_local, other.world_R_local)):.1f} deg, "
                    f"translation by {np.linalg.norm(other.world_t_local - best.world_t_local):.0f} m, mean altitude {altitude:.0f} m against "
                    f"{best_altitude:.0f} m; {fit}")
        out.append(Alternative(other.world_R_local, np.asarray(other.world_t_local), residual_rms, float(other.final_cost), p_value, altitude, note,
                               other.bias_m if calibration.bias else None, other.scale if calibration.scale else None))
    return out
