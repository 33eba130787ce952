"""Robust estimation against NLOS outliers: m-estimator noise models and a consensus initializer.

Non-line-of-sight ranges are too long by metres to hundreds of metres. Least squares follows
them; a robust refinement does not, *if it starts near the truth*. So:

1. **Consensus initialization** (RANSAC / MSAC style, seeded and deterministic): draw
   random subsets (6 DOF: 300 of N // 3 ranges clamped to [7, 10]; 4 DOF: 80 of the minimal 5,
   see :class:`ConsensusSettings`), solve each by the fast path of :mod:`fglocal.hypotheses` (all subsets and
   ``starts`` random rotations with T given R screened together by one batched
   Levenberg-Marquardt; for 4 DOF the exact lifted yaw search of :mod:`fglocal.gravity`), and
   score every subset's solution on *all* ranges: sum min((r / sigma)^2, tau^2) with tau = 3
   when sigma is known (MSAC), the median of r^2 when it is not (LMedS). With a range bias the
   residuals are scored after removing their median (the bias a hypothesis implies).
   With 20 % outliers at N = 30 a 10-subset is clean with probability C(24,10)/C(30,10) = 0.065,
   so 300 subsets miss every clean one with probability 2e-9.
2. **Robust refinement**: gtsam LM with one range factor per measurement wrapped in
   ``noiseModel.Robust`` (Huber k = 1.345, Cauchy k = 2.385, Tukey k = 4.685, in units of sigma:
   the 95 %-efficiency constants), from the best few consensus solutions.
3. **Outlier flags**: a range is flagged when its final residual exceeds ``outlier_sigma`` (3)
   sigma.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from fglocal.errors import InputError
from fglocal.gravity import lifted_yaw_minima, rz_batch
from fglocal.hypotheses import _expmap_batch, project_to_so3_batch, random_rotations, translation_given_rotation
from fglocal.normalization import Normalization
from fglocal.problem import RangeProblem

#: m-estimator tuning constants in units of sigma (95 % asymptotic efficiency under Gaussian noise).
ESTIMATOR_K = {"huber": 1.345, "cauchy": 2.385, "tukey": 4.685}
ESTIMATORS = tuple(ESTIMATOR_K)
#: Normal-consistency factor of the median absolute deviation.
MAD_TO_SIGMA = 1.4826


def robust_noise_model(kind: str, sigma_m: float, k_sigma: float | None = None) -> gtsam.noiseModel.Base:
    """1-dimensional ``noiseModel.Robust`` for one range: m-estimator ``kind`` at scale k sigma."""
    if kind not in ESTIMATOR_K:
        raise InputError(f"robust estimator must be one of {', '.join(ESTIMATORS)}, got {kind!r}")
    k = ESTIMATOR_K[kind] if k_sigma is None else float(k_sigma)
    factory = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
               "tukey": gtsam.noiseModel.mEstimator.Tukey}[kind]
    return gtsam.noiseModel.Robust.Create(factory.Create(k), gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_m)))


@dataclasses.dataclass(frozen=True)
class ConsensusSettings:
    """Attributes:
        subsets: random subsets drawn; None: 300 for 6 DOF (all solved in one batch), 80 for
            4 DOF (one exact yaw search per subset).
        subset_size: ranges per subset; None: N // 3 clamped to [7, 10] for 6 DOF, the minimal 5
            for 4 DOF (one more with a bias). A 7-range solution at 1 % range noise is dominated by
            the noise, so the score cannot tell a clean subset from a contaminated one; 10 ranges
            are clean less often (C(24,10)/C(30,10) = 0.065 at 20 % outliers, so 300 subsets miss
            every clean one with probability 2e-9) but each solution is far more accurate.
            Measured (scripts/bench_outliers.py, N = 30, 20 % outliers): within twice the oracle's
            error in 87.0 % of trials with 80 minimal subsets, 90.0 % with 300 of 10 ranges (both
            with a single hard rejection).
        starts: random rotations (T given R) per subset for 6 DOF.
        iterations: batched LM iterations per subset.
        keep: best-scoring distinct hypotheses handed to the robust refinement.
        inlier_sigma: tau of the MSAC score, in sigma.
        seed: the draw is seeded, so the result is deterministic.
    """

    subsets: int | None = None
    subset_size: int | None = None
    starts: int = 12
    iterations: int = 40
    keep: int = 3
    inlier_sigma: float = 3.0
    seed: int = 0

    def num_subsets(self, model: str) -> int:
        return self.subsets if self.subsets is not None else (80 if model == "4dof" else 300)

    def size(self, model: str, num_measurements: int, with_bias: bool) -> int:
        minimal = (5 if model == "4dof" else 7) + int(with_bias)
        if self.subset_size is not None:
            wanted = max(self.subset_size, minimal)
        else:
            wanted = minimal if model == "4dof" else min(max(num_measurements // 3, 7), 10) + int(with_bias)
        return min(wanted, num_measurements)


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """A consensus solution in world units, with its score on all ranges and its residual scale."""

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    bias_m: float
    score: float
    scale_m: float


def _screen_batched(rot, t, ref, local, ranges, iterations: int):
    """Levenberg-Marquardt over a batch whose elements each carry their own data (K, n, .)."""
    damping = np.full(len(rot), 1e-3)

    def evaluate(r, tt):
        diff = np.einsum("kij,knj->kni", r, local) + tt[:, None, :] - ref
        dist = np.linalg.norm(diff, axis=2)
        res = dist - ranges
        return diff, dist, res, np.sum(res**2, axis=1)

    diff, dist, res, cost = evaluate(rot, t)
    for _ in range(iterations):
        unit = diff / np.maximum(dist, 1e-15)[..., None]
        unit_local = np.einsum("kni,kij->knj", unit, rot)
        jac = np.concatenate([np.cross(local, unit_local), unit_local], axis=2)
        hessian = np.einsum("kni,knj->kij", jac, jac)
        gradient = np.einsum("kni,kn->ki", jac, res)
        diag = np.einsum("kii->ki", hessian)
        system = hessian + (damping[:, None] * diag + 1e-12)[:, :, None] * np.eye(6)[None]
        step = -np.linalg.solve(system, gradient[..., None])[..., 0]
        new_rot = rot @ _expmap_batch(step[:, :3])
        new_t = t + np.einsum("kij,kj->ki", rot, step[:, 3:])
        n_diff, n_dist, n_res, n_cost = evaluate(new_rot, new_t)
        better = n_cost < cost
        rot[better], t[better] = new_rot[better], new_t[better]
        diff[better], dist[better], res[better], cost[better] = n_diff[better], n_dist[better], n_res[better], n_cost[better]
        damping = np.clip(np.where(better, damping / 10.0, damping * 10.0), 1e-12, 1e12)
    return project_to_so3_batch(rot), t, cost


def _subset_solutions(model: str, ref, local, ranges, subsets: np.ndarray, settings: ConsensusSettings, with_bias: bool):
    """(rotations (M, 3, 3), normalised translations (M, 3)) solving each subset."""
    sub_ref, sub_local, sub_range = ref[subsets], local[subsets], ranges[subsets]
    k = len(subsets)
    if model == "4dof":
        rotations, translations = [], []
        for j in range(k):  # the exact lifted yaw search; its two best minima per subset
            for psi, t_n, _, _ in lifted_yaw_minima(sub_ref[j], sub_local[j], sub_range[j], with_bias=with_bias, grid=360)[:2]:
                rotations.append(rz_batch(np.array([psi]))[0])
                translations.append(t_n)
        return np.array(rotations), np.array(translations)
    rng = np.random.default_rng(settings.seed + 1)
    starts = random_rotations(rng, settings.starts)
    rot = np.repeat(starts[None], k, axis=0).reshape(-1, 3, 3)
    t = np.concatenate([translation_given_rotation(sub_ref[j], sub_local[j], sub_range[j], starts) for j in range(k)])
    rep = lambda a: np.repeat(a, settings.starts, axis=0)  # noqa: E731
    rot, t, cost = _screen_batched(rot, t, rep(sub_ref), rep(sub_local), rep(sub_range), settings.iterations)
    best = np.argmin(cost.reshape(k, settings.starts), axis=1) + settings.starts * np.arange(k)
    return rot[best], t[best]


def consensus(problem: RangeProblem, model: str = "6dof", settings: ConsensusSettings = ConsensusSettings(), with_bias: bool = False) -> list[Hypothesis]:
    """The best ``settings.keep`` distinct consensus solutions, best score first (see the module docstring)."""
    norm = Normalization.for_problem(problem)
    ref, local, ranges = norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m
    n = problem.num_measurements
    size = settings.size(model, n, with_bias)
    rng = np.random.default_rng(settings.seed)
    subsets = np.array([rng.choice(n, size, replace=False) for _ in range(settings.num_subsets(model))])
    rotations, translations = _subset_solutions(model, ref, local, ranges, subsets, settings, with_bias)
    # Residuals of every hypothesis on every range, in metres.
    world_t = np.array([norm.translation_from_normalized(r, t) for r, t in zip(rotations, translations)])
    points = np.einsum("kij,nj->kni", rotations, problem.local_position_m) + world_t[:, None, :]
    residual = np.linalg.norm(points - problem.ref_position_m[None], axis=2) - problem.range_m[None]
    bias = np.median(residual, axis=1) if with_bias else np.zeros(len(residual))
    residual = residual - bias[:, None]
    if problem.sigma_known:
        z2 = (residual / problem.sigma_m[None]) ** 2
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
