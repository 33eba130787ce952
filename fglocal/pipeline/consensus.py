"""Consensus initialization for robust estimation against NLOS outliers (RANSAC / MSAC style).

Non-line-of-sight ranges are too long by metres to hundreds of metres. Least squares follows
them; a robust refinement does not, *if it starts near the truth*. So: draw random subsets (seeded,
deterministic; their number and size are the model's, :attr:`fglocal.models.base.Model.consensus_subsets`),
solve each by the model's fast path (:meth:`fglocal.models.base.Model.subset_solutions`: for
6 DOF one batched LM over all subsets and ``starts`` random rotations with T given R; for 4 DOF the
exact lifted yaw search), and score every subset's solution on *all* ranges: sum min((r / sigma)^2,
tau^2) with tau = 3 when sigma is known (MSAC), the median of r^2 when it is not (LMedS). With a
range bias the residuals are scored after removing their median (the bias a hypothesis implies).

Subset size for 6 DOF: N // 3 clamped to [7, 10] (+1 with a bias), not the minimal 7: a 7-range
solution at 1 % range noise is dominated by the noise, so the score cannot tell a clean subset
from a contaminated one; 10 ranges are clean less often (C(24,10)/C(30,10) = 0.065 at 20 %
outliers, so 300 subsets miss every clean one with probability 2e-9) but each solution is far
more accurate (scripts/bench_outliers.py: within twice the oracle's error in 87.0 % of trials with
80 minimal subsets, 90.0 % with 300 of 10 ranges, both with a single hard rejection).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement import range_geometry, residuals
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import random_rotations
from fglocal.initialization.starts import Start, translation_given_rotation
from fglocal.models import Model, get_model
from fglocal.pipeline.search import screen

#: Normal-consistency factor of the median absolute deviation.
MAD_TO_SIGMA = 1.4826


@dataclasses.dataclass(frozen=True)
class ConsensusSettings:
    """Attributes:
        subsets: random subsets drawn; None: the model's default (300 for 6 DOF, all solved in one
            batch; 80 for 4 DOF, one exact yaw search each).
        subset_size: ranges per subset; None: the model's rule (see the module docstring).
        starts: random rotations (T given R) per subset for 6 DOF.
        iterations: batched LM iterations per subset.
        keep: best-scoring distinct hypotheses handed to the robust refinement.
        inlier_sigma: tau of the MSAC score, in sigma.
        seed: the draw is seeded, so the result is deterministic.
        score_rows: above this many ranges, hypotheses are scored on this many evenly spaced ones
            (memory and time stay bounded on huge problems).
    """

    subsets: int | None = None
    subset_size: int | None = None
    starts: int = 12
    iterations: int = 40
    keep: int = 3
    inlier_sigma: float = 3.0
    seed: int = 0
    score_rows: int = 8192

    def num_subsets(self, model) -> int:
        return self.subsets if self.subsets is not None else get_model(model).consensus_subsets

    def size(self, model, num_measurements: int, with_bias) -> int:
        """Ranges per subset: the setting, else the model's rule; never fewer than the model's
        unique minimum (+1 per range calibration unknown: ``with_bias`` a bool or a
        :class:`fglocal.core.calibration.RangeCalibration`), never more than N."""
        model = get_model(model)
        extra = RangeCalibration.of(with_bias).count
        minimal = model.min_unique + extra
        if self.subset_size is not None:
            wanted = max(self.subset_size, minimal)
        elif model.consensus_subset_cap is None:
            wanted = minimal
        else:
            wanted = min(max(num_measurements // 3, model.min_unique), model.consensus_subset_cap) + extra
        return min(wanted, num_measurements)


def screened_subset_solutions(model: Model, ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, settings: ConsensusSettings) -> tuple[np.ndarray, np.ndarray]:
    """Every model's solve of K subsets (normalised data (K, n, 3), (K, n, 3), (K, n)):
    ``settings.starts`` random rotations (projected onto the model) with T given R, screened
    together by the search's batched LM; the best per subset. Returns rotations (K, 3, 3), translations (K, 3)."""
    k, per = len(ranges), settings.starts
    starts, _ = model.project(random_rotations(np.random.default_rng(settings.seed + 1), per), np.zeros((per, 3)))
    rot = np.repeat(starts[None], k, axis=0).reshape(-1, 3, 3)
    t = np.concatenate([translation_given_rotation(ref[j], local[j], ranges[j], starts) for j in range(k)])
    rep = lambda a: np.repeat(a, per, axis=0)  # noqa: E731
    rot, t, _, cost, _ = screen(model, rot, t, None, rep(ref), rep(local), rep(ranges), np.ones(rep(ranges).shape), settings.iterations)
    best = np.argmin(cost.reshape(k, per), axis=1) + per * np.arange(k)
    return rot[best], t[best]


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """A consensus solution in world units, with its score on all ranges and its residual scale."""

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    bias_m: float
    score: float
    scale_m: float


def consensus(problem: RangeProblem, model="6dof", settings: ConsensusSettings = ConsensusSettings(), with_bias=False) -> list[Hypothesis]:
    """The best ``settings.keep`` distinct consensus solutions, best score first (see the module docstring).

    ``with_bias``: a bool (the range bias) or a :class:`fglocal.core.calibration.RangeCalibration`;
    a range scale error is left to the robust refinement (each hypothesis has k = 0, and the
    median it removes absorbs a small scale as an offset)."""
    model = get_model(model)
    calibration = RangeCalibration.of(with_bias)
    norm = model.normalization(problem)
    data = norm.apply(problem)
    n = problem.num_measurements
    size = settings.size(model, n, calibration)
    rng = np.random.default_rng(settings.seed)
    subsets = np.array([rng.choice(n, size, replace=False) for _ in range(settings.num_subsets(model))])
    solved = model.subset_solutions(data.ref[subsets], data.local[subsets], data.ranges[subsets], settings, calibration.bias)
    rotations, translations = solved if solved is not None else screened_subset_solutions(model, data.ref[subsets], data.local[subsets], data.ranges[subsets], settings)
    # Residuals of every hypothesis on every range (an evenly spaced subset on huge problems), in metres.
    rows = np.unique(np.linspace(0, n - 1, min(n, settings.score_rows)).round().astype(int))
    world_t = np.array([norm.translation_from_normalized(r, t) for r, t in zip(rotations, translations)])
    _, dist = range_geometry(rotations, world_t, problem.ref_position_m[rows], problem.local_position_m[rows])
    residual = residuals(dist, 0.0, 0.0, problem.range_m[rows][None])
    bias = np.median(residual, axis=1) if calibration else np.zeros(len(residual))
    residual = residual - bias[:, None]
    if problem.sigma_m is not None:
        z2 = (residual / problem.sigma_m[rows][None]) ** 2
        score = np.sum(np.minimum(z2, settings.inlier_sigma**2), axis=1)
    else:
        score = np.median(residual**2, axis=1)
    order = np.argsort(score)
    kept: list[Hypothesis] = []
    for j in order:
        if any(np.linalg.norm(h.world_t_local - world_t[j]) < 1e-3 * norm.scale_m for h in kept):
            continue
        scale = MAD_TO_SIGMA * float(np.median(np.abs(residual[j]))) * (1.0 + 5.0 / max(n - size, 1))
        kept.append(Hypothesis(rotations[j], world_t[j], float(-bias[j]), float(score[j]), max(scale, 1e-9)))
        if len(kept) == settings.keep:
            break
    return kept


def hypothesis_starts(hypotheses: list[Hypothesis], norm) -> list[Start]:
    """The consensus solutions as starts in normalised coordinates."""
    return [Start(f"consensus_{k}", h.world_R_local, norm.translation_to_normalized(h.world_R_local, h.world_t_local), h.bias_m / norm.scale_m)
            for k, h in enumerate(hypotheses)]
