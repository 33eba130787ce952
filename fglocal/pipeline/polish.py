"""The compiled polish (issue 14): every screened basin converged at once, on the batch factor's cost.

Cost (paper eq. MLE, the cost of :func:`fglocal.factors.model.model_range_factor`):
0.5 sum(((1 + k) |R l + T - x| + b - d)^2 / sigma^2), sigma = 1 m when unknown, over the model's
parameters and the free range calibration. The step is the search's screen
(:func:`fglocal.pipeline.search.screen`: compiled, Nielsen damping, pivoted about the reference's
centroid) run to a tight tolerance, in the coordinates of a :class:`Normalization`, from every start
in one batch. The pipeline polishes its screened basins here and then runs gtsam's LM from the best
of them (the maximum-likelihood step, whose answer is reported), which starts at its minimum; the
tracker's cheap step is this polish from its tracked minima.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.normalization import Normalization
from fglocal.models import Model
from fglocal.pipeline.search import screen

#: The pipeline's polish stops a basin when an accepted step lowers its cost by less than this fraction.
POLISH_REL_TOL = 1e-12


@dataclasses.dataclass(frozen=True)
class Polished:
    """K polished minima: world_R_local (K, 3, 3), world_t_local [m] (K, 3), range bias [m] and scale
    error [-] (K,), cost 0.5 sum((r / sigma)^2) (K,) and the LM iterations each took (K,)."""

    rotations: np.ndarray
    translations: np.ndarray
    biases_m: np.ndarray
    scales: np.ndarray
    costs: np.ndarray
    iterations: np.ndarray


def polish(model: Model, calibration: RangeCalibration, norm: Normalization, rotations, translations_m, biases_m, scales, ref: np.ndarray,
           local: np.ndarray, ranges: np.ndarray, sigma_m: np.ndarray | None, iterations: int, rel_tol: float = POLISH_REL_TOL) -> Polished:
    """LM from every start (world_R_local, world_t_local [m], bias [m], scale [-]) on the ranges
    (world and INS points [m]; ``sigma_m`` (N,) or None for unit weights), ``calibration`` free."""
    scale_m = norm.scale_m
    rotations = np.asarray(rotations, dtype=float)
    translations = np.array([norm.translation_to_normalized(r, t) for r, t in zip(rotations, np.asarray(translations_m, dtype=float))])
    values = np.column_stack([np.asarray(biases_m, dtype=float) / scale_m, np.asarray(scales, dtype=float)])
    weights = np.ones(len(ranges)) if sigma_m is None else (scale_m / np.broadcast_to(sigma_m, np.shape(ranges))) ** 2  # sum (r / sigma)^2
    rot, t_n, calib, cost, taken = screen(model, rotations, translations, values, norm.world(ref), norm.local(local), np.asarray(ranges) / scale_m,
                                          weights, iterations, calibration, rel_tol=rel_tol)
    chi2 = cost * (scale_m**2 if sigma_m is None else 1.0)  # unit weights: the screen's cost is in normalised units
    t_m = np.array([norm.translation_from_normalized(r, t) for r, t in zip(rot, t_n)])
    return Polished(rot, t_m, calib[:, 0] * scale_m, calib[:, 1].copy(), 0.5 * chi2, taken)
