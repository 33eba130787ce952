"""The robust stage: m-estimator noise models, consensus starts, and the hard rejection that turns a
robust fit into a least-squares fit on the inliers.

1. **Starts** from the consensus of :mod:`fglocal.pipeline.consensus` (and, for nearly
   coplanar flight, the mirror of each consensus solution).
2. **Robust refinement**: gtsam LM with one range factor per measurement wrapped in
   ``noiseModel.Robust`` (Huber k = 1.345, Cauchy k = 2.385, Tukey k = 4.685, in units of sigma: the
   95 %-efficiency constants). Without a given sigma, the consensus's MAD scale is used, then
   re-estimated from the inliers of the first robust fit, and the minima refined again at that scale.
3. **Hard rejection, iterated** until the set of ranges stops changing: least squares on the ranges
   within ``outlier_sigma`` of the fit (sigma given, or re-estimated from the inliers each round),
   each round from every robust minimum *and* the model's least-squares starts on those ranges
   (a robust minimum can lie in the basin of a worse least-squares minimum), so the ranges
   flagged are exactly the ranges left out. One-sided by default: NLOS only lengthens a range.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from fglocal.core.options import RobustLoss
from fglocal.initialization.starts import Initialization, mirror_starts
from fglocal.pipeline.consensus import consensus, hypothesis_starts

#: m-estimator tuning constants in units of sigma (95 % asymptotic efficiency under Gaussian noise).
ESTIMATOR_K: dict[str, float] = {RobustLoss.HUBER: 1.345, RobustLoss.CAUCHY: 2.385, RobustLoss.TUKEY: 4.685}
#: Rounds of hard rejection and least-squares refit at most (in practice 1-3 settle the set).
REJECTION_ROUNDS = 5


def robust_noise_model(kind: RobustLoss | str, sigma_m: float, k_sigma: float | None = None) -> gtsam.noiseModel.Base:
    """1-dimensional ``noiseModel.Robust`` for one range: m-estimator ``kind`` at scale k sigma."""
    kind = RobustLoss.parse(kind, "robust estimator")
    k = ESTIMATOR_K[kind] if k_sigma is None else float(k_sigma)
    estimators = gtsam.noiseModel.mEstimator
    losses: dict[str, type] = {RobustLoss.HUBER: estimators.Huber, RobustLoss.CAUCHY: estimators.Cauchy, RobustLoss.TUKEY: estimators.Tukey}
    loss = losses[kind].Create(k)  # type: ignore[attr-defined]
    return gtsam.noiseModel.Robust.Create(loss, gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_m)))


def is_outlier(residuals_m: np.ndarray, limit_m, one_sided: bool) -> np.ndarray:
    """Residual = predicted - measured range: NLOS ranges come out too long, residual < -limit."""
    return residuals_m < -limit_m if one_sided else np.abs(residuals_m) > limit_m


@dataclasses.dataclass(frozen=True)
class RobustStarts:
    """The consensus's starts and the residual scale [m] it implies (used when sigma is unknown)."""

    initialization: Initialization
    scale_m: float


def robust_starts(problem, model, norm, data, params) -> RobustStarts:
    """Consensus solutions as starts (with their mirrors when both trajectories are nearly planar)."""
    from fglocal.pipeline.observability import is_nearly_flat

    hypotheses = consensus(problem, model, params.consensus, params.calibration)
    starts = hypothesis_starts(hypotheses, norm)
    if is_nearly_flat(problem):
        starts += mirror_starts(starts, data, model.project)
    return RobustStarts(Initialization(tuple(starts), "consensus"), hypotheses[0].scale_m)


def inlier_sigma(residuals_m: np.ndarray, mask: np.ndarray, dof: int) -> float:
    """sqrt(sum of the inliers' squared residuals / (inliers - dof)) [m]."""
    return float(np.sqrt(np.sum(residuals_m[mask] ** 2) / max(int(mask.sum()) - dof, 1)))
