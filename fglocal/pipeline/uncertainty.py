"""Uncertainty of the refined transform: the noise level when it is not given, world-axis sigmas and
per-waypoint covariances, and the Fisher information that says whether the geometry determines
every unknown of the model.

All pose covariances are gtsam's: in the tangent space at the estimate, rotation first,
``world_T_local * Exp([omega, v])`` with omega [rad] and v [m] in the *local* frame. Anything in
world axes is transformed explicitly here and named ``*_world``. The marginals themselves come
from the agent's graph (:meth:`fglocal.pipeline.refine.AgentGraph.covariances`).
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import skew
from fglocal.models import Model, get_model
from fglocal.models.base import range_geometry

#: A Fisher information whose smallest singular value is below this fraction of its largest
#: (in normalised units: rotation [rad], translation [scene size]) is treated as singular.
RANK_RELATIVE_TOL = 1e-9


def estimate_sigma_m(residuals_m: np.ndarray, dof: int = 6) -> float | None:
    """Unbiased range-noise estimate sqrt(SSR / (N - dof)) [m]; None when N <= dof (no redundancy)."""
    redundancy = len(residuals_m) - dof
    if redundancy <= 0:
        return None
    return float(np.sqrt(np.sum(np.asarray(residuals_m) ** 2) / redundancy))


def point_covariances_world(world_T_local: gtsam.Pose3, local_points_m: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world-axis covariance of each ``world_T_local.transformFrom(local_point)``.

    First order: p = R l + T, dp/dxi = R [-[l]_x, I] (gtsam's transformFrom Jacobian).
    """
    rot = world_T_local.rotation().matrix()
    points = np.asarray(local_points_m, dtype=float)
    out = np.empty((len(points), 3, 3))
    for lo in range(0, len(points), 65536):  # bounded memory on huge problems
        chunk = points[lo:lo + 65536]
        jac = np.zeros((len(chunk), 3, 6))
        jac[:, :, :3] = -np.einsum("ij,njk->nik", rot, skew(chunk))
        jac[:, :, 3:] = rot
        out[lo:lo + len(chunk)] = np.einsum("nij,jk,nlk->nil", jac, covariance, jac)
    return out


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
    """The Fisher information J^T W J of the model's unknowns at the estimate.

    Computed in normalised units (:class:`fglocal.core.normalization.Normalization`: rotation
    [rad], translation [scene size]) so that its conditioning is a property of the geometry, not of
    the units.

    Attributes:
        singular_values: descending, of J^T W J (W = relative weights (sigma_min / sigma)^2).
        rank: numerical rank (relative tolerance RANK_RELATIVE_TOL).
        condition: largest / smallest singular value (inf when singular).
        weakest_direction: unit vector over the model's parameters (+ the bias) of least information.
    """

    singular_values: np.ndarray
    rank: int
    condition: float
    weakest_direction: np.ndarray


def fisher_information(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray, model: str | Model = "6dof",
                       with_bias: bool = False, mask=None) -> FisherInformation:
    """Fisher information of the model's unknowns (pose [+ bias]) for ``problem``'s geometry at the
    estimate; ``mask`` keeps only the selected ranges (robust inliers)."""
    model = get_model(model)
    norm = model.normalization(problem)
    data = norm.apply(problem)
    rotation = np.asarray(world_R_local, dtype=float)
    t_n = norm.translation_to_normalized(rotation, world_t_local)
    diff, dist = range_geometry(rotation, t_n, data.ref, data.local)
    jac = model.jacobian(rotation, data.local, diff, dist)
    if with_bias:
        jac = np.hstack([jac, np.ones((len(jac), 1))])
    jac = jac * np.sqrt(data.weights)[:, None]
    if mask is not None:
        jac = jac[np.asarray(mask, bool)]
    u, s, _ = np.linalg.svd(jac.T @ jac)
    rank = int(np.sum(s > RANK_RELATIVE_TOL * s[0])) if s[0] > 0 else 0
    condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return FisherInformation(s, rank, condition, u[:, -1])
