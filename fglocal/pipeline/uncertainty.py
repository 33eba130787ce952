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

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.checks import as_array, require
from fglocal.core.measurement import range_geometry
from fglocal.core.normalization import Normalization
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import skew
from fglocal.models import Model, get_model

#: A Fisher information whose smallest singular value is below this fraction of its largest
#: (in normalised units: rotation [rad], translation [scene size]) is treated as singular.
RANK_RELATIVE_TOL = 1e-9
#: An unknown whose share of every undetermined direction (unit vectors in normalised units) is
#: below this is determined: it is reported, with its uncertainty, although others are not.
NULL_SHARE_TOL = 1e-3


def estimate_sigma_m(residuals_m: np.ndarray, dof: int = 6) -> float | None:
    """Unbiased range-noise estimate sqrt(SSR / (N - dof)) [m]; None when N <= dof (no redundancy)."""
    redundancy = len(residuals_m) - dof
    if redundancy <= 0:
        return None
    return float(np.sqrt(np.sum(np.asarray(residuals_m) ** 2) / redundancy))


def _pose_points_covariance(world_T_local, local_points_m, covariance, where: str):
    """The arguments of the world-axis maps, checked: a Pose3, (N, 3) points [m], gtsam's 6x6 covariance."""
    require(world_T_local, gtsam.Pose3, f"{where}: world_T_local", "a gtsam.Pose3")
    points = as_array(local_points_m, f"{where}: local_points_m", (None, 3), "points in the local frame [m]")
    return world_T_local, points, as_array(covariance, f"{where}: covariance", (6, 6), "gtsam's right-tangent covariance [omega, v]")


def point_covariances_world(world_T_local: gtsam.Pose3, local_points_m: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world-axis covariance of each ``world_T_local.transformFrom(local_point)``.

    First order: p = R l + T, dp/dxi = R [-[l]_x, I] (gtsam's transformFrom Jacobian).
    """
    world_T_local, points, covariance = _pose_points_covariance(world_T_local, local_points_m, covariance, "point_covariances_world")
    rot = world_T_local.rotation().matrix()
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
    world_T_local, local_points_m, covariance = _pose_points_covariance(world_T_local, local_points_m, covariance, "world_sigmas")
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
        weakest_direction: unit vector over the model's parameters (+ the calibration unknowns) of
            least information.
        matrix: the information J^T W J itself (normalised units), or None.
        names: the unknowns in the order of its rows (the model's parameters, then "bias", "scale").
    """

    singular_values: np.ndarray
    rank: int
    condition: float
    weakest_direction: np.ndarray
    matrix: np.ndarray | None = None
    names: tuple[str, ...] = ()


def fisher_information(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray, model: str | Model = "6dof",
                       with_bias: RangeCalibration | bool = False, mask=None, *, scale: float = 0.0) -> FisherInformation:
    """Fisher information of the model's unknowns (pose [+ the range calibration: ``with_bias`` a
    :class:`fglocal.core.calibration.RangeCalibration` or a bool for the bias alone]) for
    ``problem``'s geometry at the estimate (range scale error ``scale``); ``mask`` keeps only the
    selected ranges (robust inliers)."""
    model = get_model(model)
    calibration = RangeCalibration.of(with_bias)
    norm = model.normalization(problem)
    data = norm.apply(problem)
    rotation = np.asarray(world_R_local, dtype=float)
    t_n = norm.translation_to_normalized(rotation, world_t_local)
    diff, dist = range_geometry(rotation, t_n, data.ref, data.local)
    jac = measurement.jacobian(model.jacobian(rotation, data.local, diff, dist), dist, scale, calibration)
    jac = jac * np.sqrt(data.weights)[:, None]
    if mask is not None:
        jac = jac[np.asarray(mask, bool)]
    information = jac.T @ jac
    u, s, _ = np.linalg.svd(information)
    rank = int(np.sum(s > RANK_RELATIVE_TOL * s[0])) if s[0] > 0 else 0
    condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return FisherInformation(s, rank, condition, u[:, -1], information, tuple(model.parameter_names) + calibration.names)


def _normalised_to_world(model: Model, calibration: RangeCalibration, rotation: np.ndarray, norm: Normalization) -> tuple[np.ndarray, np.ndarray]:
    """((d, d) A, (d,) units) with delta_world = A delta_normalised over the model's parameters and
    the calibration unknowns: a normalised step is ``units`` (one scene size s per translation
    parameter, 1 rad per rotation parameter, :meth:`RangeCalibration.unit_scales` per calibration
    unknown), then the centred pose's step is moved to world_T_local (:meth:`Model.world_parameter_map`)."""
    basis = model.basis(rotation)
    units = np.array([norm.scale_m if not np.any(basis[:3, j]) else 1.0 for j in range(model.dof)])
    units = np.concatenate([units, calibration.unit_scales(norm.scale_m)])
    to_world = np.eye(len(units))
    to_world[:model.dof, :model.dof] = model.world_parameter_map(rotation, norm.local_centre_m)
    return to_world @ np.diag(units), units


def undetermined_unknowns(fisher: FisherInformation, model: Model, calibration: RangeCalibration, rotation: np.ndarray,
                          norm: Normalization) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(determined, undetermined) unknown names when the information is singular.

    The undetermined directions are the null space of the information (normalised units), moved to
    world_T_local's parameters and rescaled to normalised units there; an unknown is determined
    when its share of every such direction is below :data:`NULL_SHARE_TOL` (e.g. t_z of a
    gravity-aligned frame whose INS track and reference lie in one horizontal plane).
    """
    names = fisher.names
    if fisher.matrix is None or fisher.rank >= len(names):
        return names, ()
    u, _, _ = np.linalg.svd(fisher.matrix)
    null = u[:, fisher.rank:]
    to_world, units = _normalised_to_world(model, calibration, rotation, norm)
    directions = (to_world @ null) / units[:, None]  # world steps, in normalised units
    share = np.max(np.abs(directions), axis=1) / max(float(np.max(np.abs(directions))), 1e-300)
    determined = tuple(name for name, x in zip(names, share) if x < NULL_SHARE_TOL)
    return determined, tuple(name for name in names if name not in determined)


@dataclasses.dataclass(frozen=True)
class PartialEstimate:
    """What the geometry determines when it does not determine every unknown.

    Attributes:
        parameters: the determined unknowns, in the model's order (then "bias", "scale").
        values: their values at the best fit (yaw [rad], t [m], bias [m], scale [-]); None for the
            6-DOF model's tangent parameters, which have no absolute value.
        sigmas: their 1-sigma [rad, m or -].
        covariance: their joint covariance (world_T_local's parameters, world axes for T).
        undetermined: the unknowns the geometry leaves free.
    """

    parameters: tuple[str, ...]
    values: tuple[float | None, ...]
    sigmas: np.ndarray
    covariance: np.ndarray
    undetermined: tuple[str, ...]


def partial_estimate(fisher: FisherInformation, model: Model, calibration: RangeCalibration, rotation: np.ndarray, translation: np.ndarray,
                     calibration_values: tuple[float, float], norm: Normalization, sigma_m: float,
                     determined: tuple[str, ...], undetermined: tuple[str, ...]) -> PartialEstimate | None:
    """The determined unknowns with sigma^2 times the pseudo-inverse of the information: for a
    function of the unknowns that the data determine (a row in the information's row space) any
    generalised inverse gives the same variance, and the Moore-Penrose one is the one to hand.
    ``sigma_m``: the noise of a range of relative weight 1 [m]."""
    if not determined or not undetermined or fisher.matrix is None:
        return None
    to_world, _ = _normalised_to_world(model, calibration, rotation, norm)
    # normalised ranges have noise sigma / s
    covariance = (sigma_m / norm.scale_m) ** 2 * to_world @ np.linalg.pinv(fisher.matrix, rcond=RANK_RELATIVE_TOL) @ to_world.T
    index = [fisher.names.index(name) for name in determined]
    covariance = covariance[np.ix_(index, index)]
    pose_values = model.parameter_values(rotation, translation)
    bias, scale = calibration_values
    all_values: list[float | None] = [None] * model.dof if pose_values is None else [float(v) for v in pose_values]
    all_values += [bias if name == "bias" else scale for name in calibration.names]
    return PartialEstimate(determined, tuple(all_values[i] for i in index), np.sqrt(np.maximum(np.diagonal(covariance), 0.0)),
                           covariance, undetermined)
