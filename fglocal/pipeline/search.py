"""The multi-start search: every start screened at once by a vectorised Levenberg-Marquardt in
numpy (any pose model, with the range calibration held at each start's value), the results clustered
into distinct minima, the best few polished by gtsam LM.

Screening runs in normalised coordinates on the model's parameters (:class:`fglocal.models.base.Model`:
its basis B at the identity) with a *pivoted* step: the agent's world trajectory rotates about the
reference's centroid (the normalised origin) by Exp(R B_omega d) and translates by B_t d, which
keeps every range nearly fixed along the long arc-shaped valleys of range-only costs. A start
leaves the batch once its cost stops decreasing (relative change below ``screen_rel_tol`` on
an accepted step) or its damping explodes, so converged starts cost nothing further. (Pruning
starts far above the best, merging starts that meet, and screening on a subset of the ranges were
measured too: no faster, and the subset lost the global minimum in up to 10 % of noisy N = 100
problems.) The adaptive search (issue 14) screens the primary starts first and the random ones
only when the primary ones leave doubt; the screened basins worth it are polished by gtsam LM.
``scripts/bench_pipeline.py`` measures each of these against the earlier settings, and the screen
against running gtsam LM from every start on the batch factor.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import numpy as np

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement import range_geometry
from fglocal.core.normalization import Normalization, NormalizedData
from fglocal.core.so3 import exp_map, geodesic_angle_rad, project_to_so3
from fglocal.initialization.starts import Start
from fglocal.models import Model
from fglocal.pipeline.screen_kernel import screen_kernel


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """Multi-start search settings.

    Attributes:
        enabled: False gives the paper's single SDP rounding + LM.
        random_starts: extra rotations from a fixed seed (T solved given R), 6 DOF.
        screen_iterations: vectorised LM iterations for screening.
        pivoted: the screen's step rotates the agent's world trajectory about the reference's
            centroid (see :func:`_pivoted_jacobian`); False: about the agent's own origin (the
            model's retraction, as before issue 14).
        nielsen_damping: the screen's damping follows the gain ratio (see :func:`screen`).
        compiled: the screen's loop in numba (:mod:`fglocal.pipeline.screen_kernel`); False: numpy.
        screen_rel_tol: the screen stops a start when an accepted step lowers its cost by less than
            this fraction (gtsam's polish then converges the survivors fully; 1e-10 until issue 14
            made the screen stop at the basin: an LM start can crawl along a flat valley for 100
            iterations at 1e-7 per step).
        polish: distinct screened minima refined (the best of them by gtsam LM).
        polish_engine: "compiled": the basins worth polishing are converged together by the compiled
            LM (:mod:`fglocal.pipeline.polish`), then gtsam LM refines the best from there (the
            reported maximum-likelihood step); "gtsam": gtsam LM from each basin (before issue
            14). Robust graphs and the gradient-flow refiner always use the latter.
        seed: seed of the random starts (the search is deterministic).
        confidence: level of the likelihood-ratio test that calls a minimum "statistically
            indistinguishable" from the best.
        distinct_rotation_rad, distinct_translation_rel: two minima closer than both (rotation
            angle; translation relative to the scene scale) are the same minimum.
        basin_rotation_rad, basin_translation_rel: the same for screened starts (not converged
            fully: see :func:`distinct_candidates`).
        polish_margin: polish only the screened basins whose cost is within this many times the
            likelihood-ratio threshold (99.9 %) of the best, until ``polish`` distinct minima are
            kept (at most 2 x ``polish`` gtsam runs); None: the best ``polish`` basins, all of them.
        adaptive: screen the primary starts first (the SDP's roundings, mirrors and sign flips)
            and stop there when the initializer is confident (a tight SDP on enough ranges) and at
            least ``agreement`` of them reach the best minimum; else screen every start.
        agreement: primary starts that must reach the best screened minimum to stop early.
        screen_rows: above this many ranges, starts are made and screened on this many evenly
            spaced ones (the polish uses all): memory and time of the search stay bounded (a
            2-million-row agent screens like a 1,024-row one), and at that size a subset holds far
            more information than the few unknowns need.
    """

    enabled: bool = True
    random_starts: int = 48
    screen_iterations: int = 100
    pivoted: bool = True
    nielsen_damping: bool = True
    compiled: bool = True
    screen_rel_tol: float = 1e-6
    polish: int = 4
    polish_engine: str = "compiled"
    seed: int = 0
    confidence: float = 0.95
    distinct_rotation_rad: float = 1e-3
    distinct_translation_rel: float = 1e-3
    basin_rotation_rad: float = 2e-2
    basin_translation_rel: float = 2e-2
    polish_margin: float | None = 4.0
    screen_rows: int = 1024
    adaptive: bool = True
    agreement: int = 2


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A screened minimum in world units: the best start that reached it and how many did
    (``bias_m`` [m] and ``scale`` [-]: the range calibration it was screened with, 0 when not estimated)."""

    name: str
    world_R_local: np.ndarray
    world_t_local: np.ndarray
    bias_m: float
    screen_cost: float
    count: int
    scale: float = 0.0


def _costs(model: Model, rot, t, calib, ref, local, ranges, weights):
    diff, dist = range_geometry(rot, t, ref, local)
    residual = measurement.residuals(dist, calib[:, 0], calib[:, 1], ranges)
    return diff, dist, residual, measurement.whitened_cost(residual, weights)


def _pivoted_jacobian(a_omega, b_t, rot, t, local, diff, dist):
    """(K, N, dof) range Jacobian in pivoted coordinates: the world trajectory p = R l + t rotates
    about the origin (the reference's centroid in normalised coordinates) by Exp(R B_omega d) and
    translates by B_t d, so dr_k = u_k^T ((R B_omega d) x p_k + B_t d): rows (p x u)^T R B_omega + u^T B_t."""
    points = np.matmul(local if np.ndim(local) == 3 else local[None], rot.transpose(0, 2, 1)) + t[:, None, :]
    return measurement.pose_rows(points, measurement.unit_vectors(diff, dist), np.matmul(rot, a_omega), b_t)


def _pivoted_retract(model: Model, a_omega, b_t, rot, t, delta):
    """R' = W R, t' = W t + B_t d with W = Exp(R B_omega d) (a rotation about the reference's centroid)."""
    w = exp_map(np.einsum("kij,jd,kd->ki", rot, a_omega, delta))
    return model.project(np.matmul(w, rot), np.einsum("kij,kj->ki", w, t) + delta @ b_t.T)


class Screened(NamedTuple):
    """What :func:`screen` returns per start: the pose, the calibration values (normalised units),
    the cost sum w r^2 and the LM iterations taken."""

    rotations: np.ndarray
    translations: np.ndarray
    calibration: np.ndarray
    costs: np.ndarray
    iterations: np.ndarray


def screen(model: Model, rotations: np.ndarray, translations: np.ndarray, calibration_values: np.ndarray | None, ref, local, ranges, weights,
           iterations: int, free: RangeCalibration | bool = RangeCalibration(), pivoted: bool = True, rel_tol: float = 1e-10, nielsen: bool = True,
           compiled: bool = True) -> Screened:
    """Vectorised LM over a batch of starts (:class:`Screened`: each start's pose, calibration values, cost and iterations).

    ``ref``/``local`` (N, 3) and ``ranges``/``weights`` (N,) are shared by every start, or
    (K, N, 3) / (K, N) when each start has its own data (the robust consensus).
    ``calibration_values``: each start's (bias, scale) in normalised units, (K, 2) (None: 0; (K,):
    the biases alone), held fixed except the unknowns ``free`` names (a bool: the bias). Cost =
    sum w r^2 in the inputs' units.
    ``pivoted``: steps rotate the agent's world trajectory about the origin (the reference's centroid
    in normalised coordinates) instead of about the agent's own origin (see :func:`_pivoted_jacobian`).
    ``nielsen``: damping from the gain ratio (Nielsen 1999); False: x10 on a rejected step, /10 on an
    accepted one (before issue 14; 23 % more iterations on 80 seeded problems). ``compiled``: each
    start's loop in numba (:mod:`fglocal.pipeline.screen_kernel`; the pivoted Nielsen screen only).
    """
    rot = np.array(rotations, dtype=float)
    t = np.array(translations, dtype=float)
    free = RangeCalibration.of(free)
    calib = np.zeros((len(rot), 2))
    if calibration_values is not None:
        values = np.array(calibration_values, dtype=float)
        calib[:, :values.shape[1] if values.ndim == 2 else 1] = values.reshape(len(rot), -1)
    free_columns = [j for j, on in enumerate((free.bias, free.scale)) if on]
    per_start = np.ndim(ranges) == 2
    if compiled and pivoted and nielsen and len(rot) and screen_kernel.ready():  # ready: once compiling pays (fglocal.core.compiled)
        basis = model.basis(np.eye(3))
        shared = (lambda a: np.ascontiguousarray(a, dtype=float)) if per_start else (lambda a: np.ascontiguousarray(np.asarray(a, dtype=float)[None]))
        rot, t, calib, cost, taken = screen_kernel(rot, t, np.ascontiguousarray(calib), shared(ref), shared(local), shared(ranges), shared(weights),
                                            np.ascontiguousarray(basis[:3]), np.ascontiguousarray(basis[3:]), bool(free.bias), bool(free.scale),
                                            int(iterations), float(rel_tol))
        rot, t = model.project(project_to_so3(rot), t)
        return Screened(rot, t, calib, cost, taken)
    d = model.dof + free.count
    damping = np.full(len(rot), 1e-3)
    nu = np.full(len(rot), 2.0)
    diff, dist, residual, cost = _costs(model, rot, t, calib, ref, local, ranges, weights)
    active = np.arange(len(rot))
    taken = np.zeros(len(rot), np.int64)
    eye = np.eye(d)[None]
    basis = model.basis(np.eye(3))
    a_omega, b_t = basis[:3], basis[3:]
    for _ in range(iterations):
        if not len(active):
            break
        taken[active] += 1
        rows = active if per_start else slice(None)

        def pick(a, rows=rows):
            return a[rows] if per_start else a

        r_a, t_a, c_a = rot[active], t[active], calib[active]
        w = pick(weights) if per_start else weights
        if pivoted:
            jac = _pivoted_jacobian(a_omega, b_t, r_a, t_a, pick(local), diff[active], dist[active])
        else:
            jac = model.jacobian(r_a, pick(local), diff[active], dist[active])  # (K, N, dof)
        jac = measurement.jacobian(jac, dist[active], c_a[:, 1], free)  # (K, N, d): the pose's columns times 1 + k, then the calibration's
        jac_w = jac * (w[..., None] if per_start else w[None, :, None])
        hessian = np.matmul(jac_w.transpose(0, 2, 1), jac)
        gradient = np.einsum("kni,kn->ki", jac_w, residual[active])
        diag = np.diagonal(hessian, axis1=1, axis2=2)
        system = hessian + (damping[active][:, None] * diag + 1e-12)[:, :, None] * eye
        step = -np.linalg.solve(system, gradient[..., None])[..., 0]
        if pivoted:
            new_rot, new_t = _pivoted_retract(model, a_omega, b_t, r_a, t_a, step[:, :model.dof])
        else:
            new_rot, new_t = model.retract(r_a, t_a, step[:, :model.dof])
        new_c = c_a.copy()
        for j, column in enumerate(free_columns):
            new_c[:, column] += step[:, model.dof + j]
        new_diff, new_dist, new_residual, new_cost = _costs(model, new_rot, new_t, new_c, pick(ref), pick(local), pick(ranges), w)
        better = new_cost < cost[active]
        done = (better & (cost[active] - new_cost <= rel_tol * cost[active])) | (damping[active] >= 1e10)
        if nielsen:  # Nielsen's damping update from the gain ratio (fewer wasted iterations than x10 / 10)
            predicted = -(2.0 * np.einsum("ki,ki->k", gradient, step) + np.einsum("ki,kij,kj->k", step, hessian, step))
            rho = (cost[active] - new_cost) / np.maximum(predicted, 1e-300)
            factor = np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.clip(rho, 0, 1) - 1.0) ** 3)
            damping[active] = np.clip(np.where(better, damping[active] * factor, damping[active] * nu[active]), 1e-12, 1e12)
            nu[active] = np.where(better, 2.0, nu[active] * 2.0)
        idx = active[better]
        rot[idx], t[idx], calib[idx] = new_rot[better], new_t[better], new_c[better]
        diff[idx], dist[idx], residual[idx], cost[idx] = new_diff[better], new_dist[better], new_residual[better], new_cost[better]
        if not nielsen:
            damping[active] = np.clip(np.where(better, damping[active] / 10.0, damping[active] * 10.0), 1e-12, 1e12)
        active = active[~done]
    rot, t = model.project(project_to_so3(rot), t)
    return Screened(rot, t, calib, cost, taken)


def same_minimum(a_R, a_t, b_R, b_t, scale_m: float, settings: SearchSettings) -> bool:
    """Two poses closer than the settings' distinct thresholds (translation relative to ``scale_m``)."""
    return (geodesic_angle_rad(a_R, b_R) < settings.distinct_rotation_rad
            and float(np.linalg.norm(np.asarray(a_t) - b_t)) < settings.distinct_translation_rel * scale_m)


def distinct_candidates(starts: list[Start], rotations, translations_n, calibration_n, costs, norm: Normalization, settings: SearchSettings) -> list[Candidate]:
    """Cluster screened results into distinct basins, best first (world units; ``calibration_n``
    (K, 2) the (bias, scale) of each in normalised units). The screen stops a
    start at a relative cost change of ``screen_rel_tol``, which can leave starts of one basin spread
    along its flat valley, so basins are told apart at the looser ``basin_*`` thresholds (mirror and
    sign-flipped minima lie tens of degrees apart); the polished minima are merged at ``distinct_*``."""
    chord = 2.0 * np.sqrt(2.0) * np.sin(0.5 * settings.basin_rotation_rad)  # |R1 - R2|_F at that angle (geodesic_angle_rad)
    rotations, translations_n = np.asarray(rotations), np.asarray(translations_n)
    flat = rotations.reshape(len(rotations), 9)
    t2 = np.sum(translations_n**2, axis=1)
    # every pair at once: |Ri - Rj|_F^2 = |Ri|^2 + |Rj|^2 - 2 <Ri, Rj>, the same for the translations
    r2 = np.sum(flat**2, axis=1)
    close = ((r2[:, None] + r2[None] - 2.0 * flat @ flat.T < chord**2)
             & (t2[:, None] + t2[None] - 2.0 * translations_n @ translations_n.T < settings.basin_translation_rel**2))
    kept: list[int] = []
    counts: list[int] = []
    rows = close.tolist()  # Python lists: the greedy pass below is per start, on a few basins each
    for k in np.argsort(costs).tolist():
        row = rows[k]
        hit = next((position for position, j in enumerate(kept) if row[j]), None)  # the first kept basin start k lies in
        if hit is not None:
            counts[hit] += 1
            continue
        kept.append(k)
        counts.append(1)
    calibration_n = np.asarray(calibration_n, dtype=float).reshape(len(rotations), 2)
    return [Candidate(starts[k].name, rotations[k], norm.translation_from_normalized(rotations[k], translations_n[k]),
                      float(calibration_n[k, 0]) * norm.scale_m, float(costs[k]), count, float(calibration_n[k, 1])) for k, count in zip(kept, counts)]


@dataclasses.dataclass(frozen=True)
class SearchOutcome:
    """What the screening found.

    Attributes:
        candidates: distinct screened minima, best first.
        num_starts: starts screened.
        seconds: wall time of the screening and clustering.
        escalated: the adaptive search screened every start (False: the primary ones sufficed,
            or the search was not adaptive).
    """

    candidates: tuple[Candidate, ...]
    num_starts: int
    seconds: float
    escalated: bool = False


def search(model: Model, starts: list[Start], norm: Normalization, data: NormalizedData, settings: SearchSettings,
           calibration: RangeCalibration | bool = False, confident: bool = False, unambiguous=None) -> SearchOutcome:
    """Screen the starts and return the distinct minima.

    Adaptive (``settings.adaptive`` and ``confident``): the primary starts first; when at least
    ``settings.agreement`` of them reach the best minimum and ``unambiguous(candidates)`` holds (no
    other basin could fit as well: the caller's test), the others are skipped. Otherwise every start
    is screened (the result is then the same as a non-adaptive search). ``scripts/bench_global.py``
    measures the global-minimum rate.

    The range calibration (bias, scale; ``calibration``, or a bool for the bias alone) is held at
    each start's value while screening and freed in the polish: a weakly determined bias makes a
    flat valley along which screened starts stop at many nearly equal points, and those would crowd
    the other basins (the real flight's mirror) out of the polish.
    """
    start_time = time.perf_counter()
    calibration = RangeCalibration.of(calibration)
    primary = [s for s in starts if s.primary]
    first = primary if settings.adaptive and confident and primary and len(primary) < len(starts) else starts
    candidates, screened = _screen_starts(model, first, norm, data, settings, calibration)
    escalated = False
    if first is not starts and (candidates[0].count < settings.agreement or (unambiguous is not None and not unambiguous(candidates))):
        rest = [s for s in starts if not s.primary]
        more, more_screened = _screen_starts(model, rest, norm, data, settings, calibration)
        rot, t, b, cost = (np.concatenate([x, y]) for x, y in zip(screened, more_screened))
        candidates = distinct_candidates(first + rest, rot, t, b, cost, norm, settings)
        escalated = True
    return SearchOutcome(tuple(candidates), len(first) + (len(starts) - len(first)) * escalated, time.perf_counter() - start_time,
                         escalated or first is starts)


def _screen_starts(model: Model, starts: list[Start], norm: Normalization, data: NormalizedData, settings: SearchSettings,
                   calibration: RangeCalibration):
    """(distinct candidates, (rotations, translations, calibration values, costs) of every start) of one screen."""
    rotations = np.stack([s.rotation for s in starts])
    translations = np.stack([s.translation_n for s in starts])
    values = np.array([[s.bias_n if calibration.bias else 0.0, s.scale if calibration.scale else 0.0] for s in starts])
    rot, t, calib, cost, _ = screen(model, rotations, translations, values, data.ref, data.local, data.ranges, data.weights, settings.screen_iterations,
                                 pivoted=settings.pivoted, rel_tol=settings.screen_rel_tol, nielsen=settings.nielsen_damping, compiled=settings.compiled)
    return distinct_candidates(starts, rot, t, calib, cost, norm, settings), (rot, t, calib, cost)
