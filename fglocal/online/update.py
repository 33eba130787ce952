"""The tracker's cheap step: Levenberg-Marquardt on one agent's batch range cost, warm-started.

The cost is the batch factor's (:func:`fglocal.factors.model.model_range_factor`, paper eq. MLE):
0.5 sum(((1 + k) |R l + T - x| + b - d)^2 / sigma^2) over the model's parameters and the range
calibration's. The step is the pipeline's compiled polish (:func:`fglocal.pipeline.polish.polish`: the search's
screen, *pivoted*: the agent's trajectory rotates about the reference's centroid, which follows the
arc-shaped valleys of range-only costs; the plain parameterisation about the agent's own origin
crawled along them at 1e-2 of cost per iteration) on the coordinates of the last full solve's
:class:`fglocal.core.normalization.Normalization`, from every tracked minimum at once.

A single-variable graph's gtsam marginal is (J^T W J)^-1 at the estimate, so the covariance is
computed here from the model's Jacobian on centred coordinates and mapped to gtsam's 6x6
right-tangent covariance of world_T_local exactly as ``AgentGraph.covariances`` does.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement import range_geometry
from fglocal.core.normalization import Normalization
from fglocal.models import Model
from fglocal.pipeline.polish import polish

#: The screen stops a minimum when an accepted step lowers its cost by less than this fraction.
REL_TOL = 1e-9
#: Above this condition number of J^T W J the cheap step reports no covariance (the next full solve decides).
MAX_CONDITION = 1e14


@dataclasses.dataclass
class Minimum:
    """One tracked minimum: world_R_local, world_t_local [m], range bias [m] and scale error [-], and
    its cost 0.5 sum((r / sigma)^2) (unit sigma when unknown) on the ranges it was last fitted to."""

    rotation: np.ndarray
    translation: np.ndarray
    bias_m: float = 0.0
    scale: float = 0.0
    cost: float = float("nan")


def refine_minima(model: Model, calibration: RangeCalibration, norm: Normalization, minima: list[Minimum], ref: np.ndarray, local: np.ndarray,
                  ranges: np.ndarray, sigma_m: np.ndarray | None, iterations: int) -> list[Minimum]:
    """LM from every minimum on the ranges (world and INS coordinates [m]; ``sigma_m`` (N,) or None for unit weights)."""
    out = polish(model, calibration, norm, [m.rotation for m in minima], [m.translation for m in minima], [m.bias_m for m in minima],
                 [m.scale for m in minima], ref, local, ranges, sigma_m, iterations, REL_TOL)
    return [Minimum(out.rotations[k], out.translations[k], float(out.biases_m[k]), float(out.scales[k]), float(out.costs[k]))
            for k in range(len(minima))]


def joint_covariance(model: Model, calibration: RangeCalibration, norm: Normalization, best: Minimum, ref: np.ndarray, local: np.ndarray,
                     sigma_m: np.ndarray | None, variance_scale: float) -> np.ndarray | None:
    """variance_scale (J^T W J)^-1 of the model's unknowns and the range calibration's (bias,
    scale) at ``best``, on centred coordinates (world points minus ``world_centre_m``, INS points
    minus ``local_centre_m``); None when singular."""
    local_c = local - norm.local_centre_m
    translation_c = best.rotation @ norm.local_centre_m + best.translation - norm.world_centre_m
    diff, dist = range_geometry(best.rotation, translation_c, ref - norm.world_centre_m, local_c)
    jac = measurement.jacobian(model.jacobian(best.rotation, local_c, diff, dist), dist, best.scale, calibration)
    if sigma_m is not None:
        jac = jac / sigma_m[:, None]
    information = jac.T @ jac
    if not np.all(np.isfinite(information)) or np.linalg.cond(information) > MAX_CONDITION:
        return None
    return np.linalg.inv(information) * variance_scale


def pose_covariance(model: Model, norm: Normalization, best: Minimum, joint: np.ndarray | None) -> np.ndarray | None:
    """gtsam's 6x6 right-tangent marginal of world_T_local from the centred ``joint`` covariance,
    mapped to world_T_local by the model (as ``AgentGraph.covariances``); None without a joint."""
    if joint is None:
        return None
    d = model.dof
    transform = model.world_parameter_map(best.rotation, norm.local_centre_m)
    return model.pose_covariance(best.rotation, transform @ joint[:d, :d] @ transform.T)


def range_prediction_variance(model: Model, calibration: RangeCalibration, norm: Normalization, best: Minimum, joint: np.ndarray,
                              ref_new: np.ndarray, local_new: np.ndarray) -> float:
    """The variance of the predicted range to (ref_new, local_new) at ``best`` [m^2]: j^T C j with C
    the centred ``joint`` covariance of the model's unknowns and the range calibration's
    (:func:`joint_covariance`) and j the new range's row (the model's basis times the calibration's
    columns, :mod:`fglocal.core.measurement`) in the same coordinates."""
    local_c = (local_new - norm.local_centre_m)[None]
    translation_c = best.rotation @ norm.local_centre_m + best.translation - norm.world_centre_m
    diff, dist = range_geometry(best.rotation, translation_c, (ref_new - norm.world_centre_m)[None], local_c)
    row = measurement.jacobian(model.jacobian(best.rotation, local_c, diff, dist), dist, best.scale, calibration)[0]
    return float(row @ joint @ row)
