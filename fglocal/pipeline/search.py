"""The multi-start search: every start screened at once by a vectorised Levenberg-Marquardt in
numpy (any pose model, optionally with the range bias as one more unknown), the results clustered
into distinct minima, the best few polished by gtsam LM.

Screening runs in normalised coordinates on the model's parameters (:class:`fglocal.models.base.Model`:
the step is the model's retraction, the Jacobian its basis times the range Jacobian). A start
leaves the batch once its cost stops decreasing (relative change below :data:`SCREEN_REL_TOL` on
an accepted step) or its damping explodes, so converged starts cost nothing further. (Pruning
starts far above the best, merging starts that meet, and screening on a subset of the ranges were
measured too: no faster, and the subset lost the global minimum in up to 10 % of noisy N = 100
problems.) ``scripts/bench_pipeline.py`` measures the screen against running gtsam LM from every
start on the batch factor.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from fglocal.core.normalization import Normalization, NormalizedData
from fglocal.core.so3 import geodesic_angle_rad, project_to_so3
from fglocal.initialization.starts import Start
from fglocal.models import Model
from fglocal.models.base import range_geometry

#: Screening stops a start when an accepted step lowers its cost by less than this fraction
#: (gtsam's polish then converges the survivors fully).
SCREEN_REL_TOL = 1e-10


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """Multi-start search settings.

    Attributes:
        enabled: False gives the paper's single SDP rounding + LM.
        random_starts: extra rotations from a fixed seed (T solved given R), 6 DOF.
        screen_iterations: vectorised LM iterations for screening.
        polish: distinct screened minima refined by gtsam LM.
        seed: seed of the random starts (the search is deterministic).
        confidence: level of the likelihood-ratio test that calls a minimum "statistically
            indistinguishable" from the best.
        distinct_rotation_rad, distinct_translation_rel: two minima closer than both (rotation
            angle; translation relative to the scene scale) are the same minimum.
        screen_rows: above this many ranges, starts are made and screened on this many evenly
            spaced ones (the polish uses all): memory and time of the search stay bounded (a
            2-million-row agent screens like a 1,024-row one), and at that size a subset holds far
            more information than the few unknowns need.
    """

    enabled: bool = True
    random_starts: int = 48
    screen_iterations: int = 100
    polish: int = 4
    seed: int = 0
    confidence: float = 0.95
    distinct_rotation_rad: float = 1e-3
    distinct_translation_rel: float = 1e-3
    screen_rows: int = 1024


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A screened minimum in world units: the best start that reached it and how many did."""

    name: str
    world_R_local: np.ndarray
    world_t_local: np.ndarray
    bias_m: float
    screen_cost: float
    count: int


def _costs(model: Model, rot, t, bias, ref, local, ranges, weights):
    diff, dist = range_geometry(rot, t, ref, local)
    residual = dist + bias[:, None] - ranges
    return diff, dist, residual, np.sum(residual * residual * weights, axis=-1)


def screen(model: Model, rotations: np.ndarray, translations: np.ndarray, biases: np.ndarray | None, ref, local, ranges, weights,
           iterations: int, free_bias: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised LM over a batch of starts; returns (rotations, translations, biases, costs).

    ``ref``/``local`` (N, 3) and ``ranges``/``weights`` (N,) are shared by every start, or
    (K, N, 3) / (K, N) when each start has its own data (the robust consensus). ``biases``: each
    start's range bias (None: 0), held fixed unless ``free_bias``. Cost = sum w r^2 in the inputs' units.
    """
    rot = np.array(rotations, dtype=float)
    t = np.array(translations, dtype=float)
    with_bias = free_bias
    b = np.zeros(len(rot)) if biases is None else np.array(biases, dtype=float)
    per_start = np.ndim(ranges) == 2
    d = model.dof + int(with_bias)
    damping = np.full(len(rot), 1e-3)
    diff, dist, residual, cost = _costs(model, rot, t, b, ref, local, ranges, weights)
    active = np.arange(len(rot))
    eye = np.eye(d)[None]
    for _ in range(iterations):
        if not len(active):
            break
        rows = active if per_start else slice(None)

        def pick(a, rows=rows):
            return a[rows] if per_start else a

        r_a, t_a, b_a = rot[active], t[active], b[active]
        w = pick(weights) if per_start else weights
        jac = model.jacobian(r_a, pick(local), diff[active], dist[active])  # (K, N, dof)
        if with_bias:
            jac = np.concatenate([jac, np.ones(jac.shape[:2] + (1,))], axis=2)
        jac_w = jac * (w[..., None] if per_start else w[None, :, None])
        hessian = np.matmul(jac_w.transpose(0, 2, 1), jac)
        gradient = np.einsum("kni,kn->ki", jac_w, residual[active])
        diag = np.diagonal(hessian, axis1=1, axis2=2)
        system = hessian + (damping[active][:, None] * diag + 1e-12)[:, :, None] * eye
        step = -np.linalg.solve(system, gradient[..., None])[..., 0]
        new_rot, new_t = model.retract(r_a, t_a, step[:, :model.dof])
        new_b = b_a + step[:, model.dof] if with_bias else b_a
        new_diff, new_dist, new_residual, new_cost = _costs(model, new_rot, new_t, new_b, pick(ref), pick(local), pick(ranges), w)
        better = new_cost < cost[active]
        done = (better & (cost[active] - new_cost <= SCREEN_REL_TOL * cost[active])) | (damping[active] >= 1e10)
        idx = active[better]
        rot[idx], t[idx], b[idx] = new_rot[better], new_t[better], new_b[better]
        diff[idx], dist[idx], residual[idx], cost[idx] = new_diff[better], new_dist[better], new_residual[better], new_cost[better]
        damping[active] = np.clip(np.where(better, damping[active] / 10.0, damping[active] * 10.0), 1e-12, 1e12)
        active = active[~done]
    rot, t = model.project(project_to_so3(rot), t)
    return rot, t, b, cost


def same_minimum(a_R, a_t, b_R, b_t, scale_m: float, settings: SearchSettings) -> bool:
    """Two poses closer than the settings' distinct thresholds (translation relative to ``scale_m``)."""
    return (geodesic_angle_rad(a_R, b_R) < settings.distinct_rotation_rad
            and float(np.linalg.norm(np.asarray(a_t) - b_t)) < settings.distinct_translation_rel * scale_m)


def distinct_candidates(starts: list[Start], rotations, translations_n, biases_n, costs, norm: Normalization, settings: SearchSettings) -> list[Candidate]:
    """Cluster screened results into distinct minima, best first (world units)."""
    order = np.argsort(costs)
    kept: list[list] = []  # [name, rotation, t_n, bias_n, cost, count]
    for k in order:
        for m in kept:
            if same_minimum(m[1], m[2], rotations[k], translations_n[k], 1.0, settings):
                m[5] += 1
                break
        else:
            kept.append([starts[k].name, rotations[k], translations_n[k], float(biases_n[k]), float(costs[k]), 1])
    return [Candidate(name, rot, norm.translation_from_normalized(rot, t_n), b_n * norm.scale_m, cost, count)
            for name, rot, t_n, b_n, cost, count in kept]


@dataclasses.dataclass(frozen=True)
class SearchOutcome:
    """What the screening found.

    Attributes:
        candidates: distinct screened minima, best first.
        num_starts: starts screened.
        seconds: wall time of the screening and clustering.
    """

    candidates: tuple[Candidate, ...]
    num_starts: int
    seconds: float


def search(model: Model, starts: list[Start], norm: Normalization, data: NormalizedData, settings: SearchSettings, with_bias: bool) -> SearchOutcome:
    """Screen every start together and return the distinct minima.

    A range bias is held at each start's value while screening and freed in the polish: a weakly
    determined bias makes a flat valley along which screened starts stop at many nearly equal
    points, and those would crowd the other basins (the real flight's mirror) out of the polish.
    """
    start_time = time.perf_counter()
    rotations = np.stack([s.rotation for s in starts])
    translations = np.stack([s.translation_n for s in starts])
    biases = np.array([s.bias_n for s in starts]) if with_bias else None
    rot, t, b, cost = screen(model, rotations, translations, biases, data.ref, data.local, data.ranges, data.weights, settings.screen_iterations)
    candidates = distinct_candidates(starts, rot, t, b, cost, norm, settings)
    return SearchOutcome(tuple(candidates), len(starts), time.perf_counter() - start_time)
