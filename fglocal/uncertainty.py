"""Uncertainty of the refined transform: gtsam marginals, the noise level when it is not given,
world-axis sigmas and per-waypoint covariances, and the Fisher information that says whether the
geometry determines all six degrees of freedom.

All pose covariances are gtsam's: in the tangent space at the estimate, rotation first,
``world_T_local * Exp([omega, v])`` with omega [rad] and v [m] in the *local* frame. Anything in
world axes is transformed explicitly here and named ``*_world``.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from fglocal.factors import range_errors_and_jacobian
from fglocal.problem import RangeProblem
from fglocal.refinement import AgentGraph
from fglocal.so3 import skew

#: Degrees of freedom of world_T_local.
POSE_DOF = 6
#: A Fisher information whose smallest singular value is below this fraction of its largest
#: (in centred, scaled units: rotation [rad], translation [scene size]) is treated as singular.
RANK_RELATIVE_TOL = 1e-9


def estimate_sigma_m(residuals_m: np.ndarray) -> float | None:
    """Unbiased range-noise estimate sqrt(SSR / (N - 6)) [m]; None when N <= 6 (no redundancy)."""
    dof = len(residuals_m) - POSE_DOF
    if dof <= 0:
        return None
    return float(np.sqrt(np.sum(residuals_m**2) / dof))


def pose_covariance(agent_graph: AgentGraph, centred_pose: gtsam.Pose3, variance_scale: float = 1.0) -> np.ndarray:
    """6x6 marginal covariance of ``world_T_local`` (right tangent, [rot rad, trans m]).

    ``variance_scale`` multiplies gtsam's marginal: sigma_hat^2 when the graph used unit weights.
    Raises RuntimeError from gtsam when the information matrix is singular.
    """
    marginals = gtsam.Marginals(agent_graph.graph, agent_graph.values(centred_pose))
    centred_cov = marginals.marginalCovariance(agent_graph.key) * variance_scale
    return agent_graph.covariance_to_world(centred_cov)


def point_covariances_world(world_T_local: gtsam.Pose3, local_points_m: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world-axis covariance of each ``world_T_local.transformFrom(local_point)``.

    First order: p = R l + T, dp/dxi = R [-[l]_x, I] (gtsam's transformFrom Jacobian).
    """
    rot = world_T_local.rotation().matrix()
    points = np.asarray(local_points_m, dtype=float)
    jac = np.zeros((len(points), 3, 6))
    jac[:, :, :3] = -np.einsum("ij,njk->nik", rot, np.stack([skew(p) for p in points]))
    jac[:, :, 3:] = rot
    return np.einsum("nij,jk,nlk->nil", jac, covariance, jac)


@dataclasses.dataclass(frozen=True)
class WorldSigmas:
    """1-sigma uncertainties in world axes.

    Attributes:
        translation_sigma_m: (3,) 1-sigma of T along world x, y, z [m].
        rotation_sigma_deg: (3,) 1-sigma of the rotation about world x, y, z [deg].
        waypoint_sigma_m: (N, 3) 1-sigma of each recovered world position along x, y, z [m].
        waypoint_covariance_m2: (N, 3, 3) covariance of each recovered world position [m^2].
    """

    translation_sigma_m: np.ndarray
    rotation_sigma_deg: np.ndarray
    waypoint_sigma_m: np.ndarray
    waypoint_covariance_m2: np.ndarray


def world_sigmas(world_T_local: gtsam.Pose3, covariance: np.ndarray, local_points_m: np.ndarray) -> WorldSigmas:
    """World-axis sigmas from the right-tangent covariance of ``world_T_local``."""
    rot = world_T_local.rotation().matrix()
    # T + R v: translation covariance R C_vv R^T; the rotation perturbation R omega likewise.
    cov_t = rot @ covariance[3:, 3:] @ rot.T
    cov_r = rot @ covariance[:3, :3] @ rot.T
    waypoints = point_covariances_world(world_T_local, local_points_m, covariance)
    diag = lambda c: np.sqrt(np.maximum(np.diagonal(c, axis1=-2, axis2=-1), 0.0))  # noqa: E731
    return WorldSigmas(diag(cov_t), np.degrees(diag(cov_r)), diag(waypoints), waypoints)


@dataclasses.dataclass(frozen=True)
class FisherInformation:
    """The Fisher information J^T W J of the six pose parameters at the estimate.

    Computed in centred, scaled units (rotation [rad], translation [scene size]) so that its
    conditioning is a property of the geometry, not of the units.

    Attributes:
        singular_values: descending, of J^T W J (W = 1 / sigma^2, or unit weights).
        rank: numerical rank (relative tolerance RANK_RELATIVE_TOL).
        condition: largest / smallest singular value (inf when singular).
        weakest_direction: unit 6-vector [omega, v] (local frame) of least information.
    """

    singular_values: np.ndarray
    rank: int
    condition: float
    weakest_direction: np.ndarray


def fisher_information(problem: RangeProblem, world_T_local: gtsam.Pose3) -> FisherInformation:
    """Fisher information of (R, T) for ``problem``'s geometry at ``world_T_local``."""
    local_c = problem.local_position_m.mean(axis=0)
    world_c = problem.ref_position_m.mean(axis=0)
    scale = max(float(np.mean(problem.range_m)), 1e-9)
    rot = world_T_local.rotation().matrix()
    centred = gtsam.Pose3(gtsam.Rot3(rot), (rot @ local_c + world_T_local.translation() - world_c) / scale)
    _, jac = range_errors_and_jacobian(centred, (problem.ref_position_m - world_c) / scale, (problem.local_position_m - local_c) / scale, problem.range_m / scale)
    if problem.sigma_m is not None:
        jac = jac / (problem.sigma_m / problem.sigma_m.min())[:, None]
    info = jac.T @ jac
    u, s, _ = np.linalg.svd(info)
    rank = int(np.sum(s > RANK_RELATIVE_TOL * s[0])) if s[0] > 0 else 0
    condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return FisherInformation(s, rank, condition, u[:, -1])
