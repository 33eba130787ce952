"""Honest 95 % regions where the Gaussian fails: the likelihood-ratio region of the pose and the
profile likelihood-ratio region of every waypoint, explored by profile walks (issue 11).

Any pose model (:mod:`fglocal.models`): a d-dimensional step through the model's constant 6 x d
basis B = [B_omega; B_t] (``Model.basis`` at the identity): the pose (R, t) moves to

    R' = R Exp(B_omega delta),   t' = t + B_t delta        (the library's convention)

and waypoint k sits at p_k = R l_k + t. The same B serves the 6-DOF pose (B = I), the
gravity-aligned yaw model (R = Rz(psi): omega only about local z, 4 unknowns) and the planar
model (psi, tx, ty). Internally the exploration uses *pivoted* coordinates with the same basis:

    R' = R Exp(B_omega delta),  t' = c + R' R^T (t - c) + B_t delta,
    i.e.  p'_k = W (p_k - c) + c + B_t delta,  W = Exp(R B_omega delta)  (a world rotation)

which rotate the agent's whole world trajectory about the pivot c (the reference's centroid)
before translating it. Rotating about the reference keeps every range nearly fixed, so the long
curved valley of a range-only likelihood (an arc about the reference) is nearly straight in
these coordinates. (Both parameterisations describe the same set of poses; only the paths
explored differ.)

The region is the likelihood-ratio (LR) region
    pose region      {pose : 2 (cost(pose) - cost_min) <= chi2_d(level)}
    waypoint k       {x : min_{pose: p_k(pose) = x} 2 (cost - cost_min) <= chi2_q(level)}
the second being the *profile* LR region of p_k (q = 3 for a 3-D waypoint), which is the
projection onto p_k of the pose sublevel set at threshold chi2_q. With sigma estimated the F
forms are used: SSR - SSR_min <= q F(q, N - d; level) SSR_min / (N - d).

Exploration (method "profile_rays"): from every retained minimum (every supplied minimum whose
own LR statistic is below the threshold), M directions a in the whitened tangent space
(z = Lambda^1/2 V^T delta, H = V Lambda V^T the Gauss-Newton Hessian there) are followed by a
predictor-corrector *profile* walk: at level s of the linear functional a^T z the corrector
minimises the cost on the hyperplane a^T z = s (constrained Gauss-Newton, exact in delta), so a
walk follows the valley floor, however it curves, until the profile cost crosses the threshold;
the crossing is interpolated. A step that overshoots the budget left by more than 3 times (the
valley turned within the step) is halved and retried, up to 3 times per walk. In the quadratic
case each walk is the straight ray to the boundary of the Gaussian ellipsoid. Every point met
with statistic <= threshold is a sample of the region. Walks that reach a lower cost than the
supplied best signal a missed minimum: it is refined (LM), added, and the exploration restarts
with the new cost_min.

Branches (a chain of ellipsoids along a valley): a walk cannot follow a valley that turns away
from its direction a. When the region is not Gaussian (some chart's samples reach beyond 1.25 x
its linearised ellipsoids, or a walk was capped), new charts are started at low samples (statistic
<= half the threshold) lying far from every chart's base (>= 1 in units of that base's
linearised waypoint ellipsoids at its budget, RMS over waypoints; farthest first), each walked as a
secondary minimum is (the 2 d whitened axes and the aimed walks), from its own base and Hessian, with the
budget threshold - its statistic; one round, at most 6 charts. Each chart adds one part to every
waypoint's union, floored at its base's linearised ellipsoid with each axis shortened to what the
cost supports along it (``validate_floor``; a minimum's floor is kept whole).

Per waypoint and per chart (a retained minimum or a branch), one ellipsoid {x : (x - c)^T S^-1 (x - c) <= 1} is
fitted: centre = the waypoint under the chart's base, shape = the smaller (by volume) of
  * the linearised shape J_k H^-1 J_k^T scaled to enclose every sample (never below the
    budget itself: the Gaussian ellipsoid at the LR threshold is the floor), and
  * the samples' own second moment about the centre, scaled to enclose every sample;
so the union encloses every explored sample. Output representation:
  * pose region: ``samples_rotvec`` (M, 3) world-frame rotation vectors of R' (log of R'),
    ``samples_t`` (M, 3), ``samples_stat`` (M,), ``samples_minimum`` (M,) index of the minimum
    whose exploration found the sample; plus ``minima`` (R, t, stat);
  * per waypoint: a list of {"center_m": (3,), "shape_m2": (3, 3)} (a union).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np
from scipy import special  # chi2 / F quantiles (scipy.stats costs 0.6 s of import)

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.normalization import Normalization
from fglocal.core.options import RegionMethod
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import exp_map as exp_so3
from fglocal.core.so3 import left_jacobian as left_jacobian_so3
from fglocal.core.so3 import log_map as log_so3
from fglocal.core.so3 import project_to_so3
from fglocal.core.so3 import skew as _skew_batch
from fglocal.models import Model
from fglocal.pipeline.region_kernel import FLOOR_EIG_REL, chart_pose_samples, fit_waypoint_ellipsoids, profile_walks, walk_evaluate
from fglocal.pipeline.search import SearchSettings, same_minimum, screen


class _Data:
    """One problem as the exploration sees it: world metres, weights 1 / sigma^2 (or 1 when sigma
    is estimated), the pivot (the reference's centroid) and the model's constant basis."""

    def __init__(self, problem: RangeProblem, model: Model, norm: Normalization, with_bias: RangeCalibration | bool = False,
                 reported_local: np.ndarray | None = None):
        self.ref, self.local, self.ranges = problem.ref_position_m, problem.local_position_m, problem.range_m
        self.sigma = problem.sigma_m
        self.base_weights = np.ones(len(self.ranges)) if self.sigma is None else 1.0 / self.sigma**2
        self.pivot = self.ref.mean(axis=0)
        self.scale = float(np.mean(self.ranges))
        self.model = model
        # each range calibration unknown (bias, scale) is one more direction of the exploration: a
        # zero column of the pose basis (RangeCalibration: d = (1 + k) |p - x| + b)
        self.calibration = RangeCalibration.of(with_bias)
        self.with_bias = self.calibration.bias
        self.basis = np.hstack([model.basis(np.eye(3)), np.zeros((6, self.calibration.count))])
        self.b_omega, self.b_t = self.basis[:3], self.basis[3:]
        self.dof = model.dof + self.calibration.count
        self.waypoint_dims = model.waypoint_dims
        self.norm = norm
        self.normalized = norm.apply(problem)
        # the waypoints whose regions are reported (every row of the agent, also those not fitted)
        self.reported_local = self.local if reported_local is None else np.asarray(reported_local, dtype=float)

    @property
    def n(self) -> int:
        return len(self.ranges)

    def waypoints(self, rot, t):
        return self.local @ np.ascontiguousarray(np.asarray(rot).T) + np.asarray(t)

    def reported_waypoints(self, rot, t):
        return self.reported_local @ np.ascontiguousarray(np.asarray(rot).T) + np.asarray(t)

    def ssr(self, rot, t, bias: float = 0.0, scale: float = 0.0) -> float:
        """sum w r^2 with the base weights (1/sigma^2, or 1)."""
        r = measurement.residuals(np.linalg.norm(self.waypoints(rot, t) - self.ref, axis=1), bias, scale, self.ranges)
        return float(measurement.whitened_cost(r, self.base_weights))


@dataclasses.dataclass(frozen=True)
class _Minimum:
    rot: np.ndarray  # world_R_local
    t: np.ndarray  # world_t_local [m]
    bias: float = 0.0  # range bias [m] (0 without one)
    scale: float = 0.0  # range scale error [-] (0 without one)
    converged: bool = False  # a minimum of this cost already (the pipeline's polished minima): not refined again


def refine_batch(data: _Data, minima: list[_Minimum], iterations: int = 20) -> tuple[list[_Minimum], np.ndarray]:
    """The pipeline's batched LM (:func:`fglocal.pipeline.search.screen`) from each minimum, in
    normalised coordinates; returns the refined minima and their SSR with the base weights."""
    norm, nd = data.norm, data.normalized
    rots = np.array([m.rot for m in minima], dtype=float)
    t_n = np.array([norm.translation_to_normalized(m.rot, m.t) for m in minima])
    rots, t_n = data.model.project(rots, t_n)
    values = np.array([[m.bias / norm.scale_m, m.scale] for m in minima])
    rot, t_n, c_n, _, _ = screen(data.model, rots, t_n, values, nd.ref, nd.local, nd.ranges, nd.weights, iterations, free=data.calibration)
    rot = project_to_so3(rot)
    refined = [_Minimum(r, norm.translation_from_normalized(r, tn), float(c[0]) * norm.scale_m, float(c[1])) for r, tn, c in zip(rot, t_n, c_n)]
    return refined, np.array([data.ssr(m.rot, m.t, m.bias, m.scale) for m in refined])


def distinct(data: _Data, minima: list[_Minimum], f) -> list[int]:
    """Indices of distinct minima, best first (the search's tolerances, in normalised coordinates)."""
    settings = SearchSettings()
    keep: list[int] = []
    t_n = [data.norm.translation_to_normalized(m.rot, m.t) for m in minima]
    for i in np.argsort(f):
        if not any(same_minimum(minima[i].rot, t_n[i], minima[k].rot, t_n[k], 1.0, settings) for k in keep):
            keep.append(int(i))
    return keep


#: A branch starts only at a sample whose waypoints moved more than this share of the mean range from its chart's base.
MOVED_REL = 1e-9


#: Fractions of a linearised axis tried by the floor's validation (:meth:`_Pass._validated_shapes`), largest first.
VALIDATION_STEPS = (1.0, 0.6, 0.35, 0.2)
#: Waypoints at most (evenly spaced) whose axes are validated; every other waypoint takes the
#: fractions of the nearest validated one along the trajectory (neighbours share their geometry).
VALIDATED_WAYPOINTS = 12


@dataclasses.dataclass(frozen=True)
class RegionSettings:
    """Settings of the region search (defaults are the measured configuration of REPORT.md).

    Attributes:
        level: coverage (0.95).
        method: "profile_rays" (the LR region explored by profile walks), "rays" (straight rays
            in the pivoted tangent space, no corrector: for comparison), or "gaussian" (the
            linearised ellipsoid at the best minimum at the LR threshold).
        num_directions: random walks from the best minimum (plus the 2 d whitened axes).
        num_directions_secondary: random walks from every other retained minimum (plus axes).
        waypoint_walks: waypoints (the first, the last and evenly between) whose linearised
            principal axes get one walk each way from every explored minimum: the direction of
            z that moves that waypoint along that axis fastest (a = Lambda^-1/2 V^T G_k^T e), so
            the profile walks aim at the waypoint regions' own extremes, which random directions
            in d dimensions reach only by chance (0: random directions and axes only).
        contained_directions: random walks (beyond the axes) from a retained minimum whose
            waypoints all lie inside the best minimum's ellipsoids already; -1 skips it
            (measured: skipping loses 3 points of coverage at 20 dB, N = 8).
        max_levels, max_levels_secondary: cap on the steps of one walk.
        corrector_steps: constrained Gauss-Newton steps per level.
        threshold_scale: multiplies the chi-square / F thresholds (a calibration knob; 1 = none).
        max_whitened: a walk stops at this many sqrt(threshold) whitened units, or
        max_translation_rel: when the translation after the pivot rotation moved this many mean
            ranges, or when the rotation moved by pi (the region is then flagged ``capped``).
        max_step_rad, max_step_rel: largest step of a walk (rotation [rad], translation [mean
            ranges]) so that huge low-SNR regions are walked, not jumped over.
        seed: of the direction set (deterministic).
        floor_moment: the samples' moment ellipsoid, too, is enlarged until it holds the linearised
            one at the threshold (without it the floor holds for the linearised candidate only).
        floor_gaussian: never fit a waypoint ellipsoid smaller than the linearised one at the
            threshold (exact when the model is linear).
        restart_on_better: a walk that meets a cost below the best supplied minimum refines it
            (LM), adds it and restarts (the new cost_min changes every statistic).
        refine_minima, refine_iterations: refine every supplied pose not yet converged (vectorised LM) and merge
            duplicates first, so that unpolished (screened) minima can be passed in.
        compiled: evaluate the walks with the numba kernel (:mod:`fglocal.pipeline.region_kernel`;
            off: the numpy reference, the same figures to round-off).
        validate_floor: shorten each axis of a branch's linearised waypoint ellipsoid (the floor of
            its part) to what the cost supports along it (:meth:`_Pass._validated_shapes`; off:
            the linearised floor as it is). A minimum's floor is kept whole.
        step_halvings, overshoot: a walk's step whose statistic overshoots the budget left by more
            than ``overshoot`` times (the valley turned within the step) is halved and retried from
            the same point, at most ``step_halvings`` times per walk (0: every crossing ends the
            walk, interpolated: the exploration of before).
        branches: charts at most started at the samples, beyond the minima, when the region is
            not Gaussian (some chart's samples needed more than 1.25 x its linearised waypoint
            ellipsoids at its budget, or a walk was capped): a walk cannot follow a valley that
            turns away from its direction, so new walks start from low samples far along it, each
            in its own chart (re-whitened by the Hessian there), and each adds a part to the
            union: a chain of ellipsoids along the valley (0: none, the exploration of before).
        branch_directions: random walks from each branch's base (plus the 2 d axes and the aimed
            waypoint walks).
        branch_generations: rounds of branching (the second starts from the first's samples).
        branch_stat_fraction: a branch starts only at a sample whose statistic is at most this
            share of the threshold (budget left to walk on).
        branch_min_distance: and whose waypoints lie at least this far from every chart's base,
            in units of that base's linearised ellipsoids at its budget (RMS over waypoints; a
            sample a linear model explains lies within sqrt(statistic / threshold)).
    """

    level: float = 0.95
    method: RegionMethod | str = RegionMethod.PROFILE_RAYS  # a name is stored as the member
    num_directions: int = 12
    num_directions_secondary: int = 6
    waypoint_walks: int = 3
    contained_directions: int = 0
    max_levels: int = 14
    max_levels_secondary: int = 14
    corrector_steps: int = 2
    threshold_scale: float = 1.0
    max_whitened: float = 20.0
    max_translation_rel: float = 3.0
    max_step_rad: float = 0.35
    max_step_rel: float = 0.35
    seed: int = 12345
    floor_gaussian: bool = True
    floor_moment: bool = True
    restart_on_better: bool = True
    refine_minima: bool = True
    refine_iterations: int = 20
    skip_contained: bool = True
    compiled: bool = True
    validate_floor: bool = True
    step_halvings: int = 3
    overshoot: float = 3.0
    branches: int = 6
    branch_directions: int = 0
    branch_generations: int = 1
    branch_stat_fraction: float = 0.5
    branch_min_distance: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", RegionMethod.parse(self.method, "region method"))


@dataclasses.dataclass
class Region:
    """The result. Statistics are on sum w r^2 - its minimum, w = 1/sigma^2 (or 1/sigma_hat^2).

    Attributes:
        threshold_pose: chi2_d (or d F(d, N-d)) at ``level``: the 6-D (d-D) pose region.
        threshold_waypoint: chi2_q (or q F(q, N-d)): the per-waypoint profile region; the pose
            samples are explored to this threshold (it is the one whose projection is the
            waypoint's profile LR region).
        minima: the retained minima (statistic below threshold_waypoint), best first; dicts
            rot (3, 3), t (3,), stat.
        samples_rotvec, samples_t, samples_stat, samples_minimum: the pose-region samples:
            rotation vector of R' (world_R_local) [rad], t' [m], statistic, index into minima.
            Every sample is inside the sublevel set at threshold_waypoint.
        waypoint_centres, waypoint_shapes: (C, N, 3) and (C, N, 3, 3): waypoint k's region is the
            union over the C explored charts (the minima, in the order of ``minima``, then the
            branches started at samples) of {x : (x - c)^T S^-1 (x - c) <= 1}
            (``waypoint_regions`` gives them as dicts, the report's form).
        gaussian_shapes: (N, 3, 3) the Gaussian ellipsoid of each waypoint at the best minimum
            (J_k H^-1 J_k^T times threshold_waypoint: with sigma known the 95 % ellipsoid of the
            gtsam marginal).
        gaussian_consistent: one minimum, no capped walk, and no waypoint's enclosing
            ellipsoid needed more than 1.25 x the threshold in the linearised shape: the
            Gaussian marginal (at the LR threshold) describes the region.
        capped: some walk stopped at a cap (rotation pi, translation, whitened length, its number
            of levels) while still inside: the region may be larger than what was explored
            (typical at 10-15 dB).
    """

    method: str
    level: float
    threshold_pose: float  # on sum w r^2 - its minimum (weights with sigma or sigma_hat)
    threshold_waypoint: float
    sigma_estimated: bool
    minima: list  # dicts: rot, t, stat
    samples_rotvec: np.ndarray
    samples_t: np.ndarray
    samples_stat: np.ndarray
    samples_minimum: np.ndarray
    waypoint_centres: np.ndarray  # (C, N, 3)
    waypoint_shapes: np.ndarray  # (C, N, 3, 3)
    gaussian_shapes: np.ndarray  # (N, 3, 3) the linearised ellipsoid at the best minimum at threshold_waypoint
    gaussian_consistent: bool
    capped: bool
    seconds: float
    notes: list = dataclasses.field(default_factory=list)
    waypoint_dims: int = 3  # 2 for the planar model: the height is given, the shapes are flat ellipses in 3-D

    @property
    def waypoint_regions(self) -> list:
        """Per waypoint its union as [{"center_m": c (3,), "shape_m2": S (3, 3)}], one per explored minimum, then one per branch."""
        return [[{"center_m": c[k], "shape_m2": s[k]} for c, s in zip(self.waypoint_centres, self.waypoint_shapes)]
                for k in range(self.waypoint_centres.shape[1])]

    def contains_waypoints(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) bool: is each point inside its waypoint's union? (With 2 waypoint
        dimensions, inside the flat ellipse's footprint: the given height is not tested.)"""
        d = np.asarray(points, dtype=float)[None] - self.waypoint_centres  # (C, N, 3)
        shapes = self.waypoint_shapes
        inverse = np.linalg.inv(shapes) if self.waypoint_dims == 3 else np.linalg.pinv(shapes, rcond=1e-6, hermitian=True)
        return np.any(np.einsum("cni,cnij,cnj->cn", d, inverse, d) <= 1.0, axis=0)

    def translation_box_m(self) -> np.ndarray:
        """(3, 2) [min, max] of the translation over the samples along world x, y, z: the bounding
        box of the translation's region (its profile region at ``threshold_waypoint``) [m]."""
        return np.stack([self.samples_t.min(axis=0), self.samples_t.max(axis=0)], axis=1)

    def waypoint_extents_m(self) -> np.ndarray:
        """(N, 3) half-width of each waypoint's union along world x, y, z, about the best
        minimum's waypoint (the first part's centre) [m]."""
        half = np.sqrt(np.diagonal(self.waypoint_shapes, axis1=2, axis2=3))  # (C, N, 3)
        return np.max(np.abs(self.waypoint_centres - self.waypoint_centres[:1]) + half, axis=0)

    def volume_ratios(self) -> np.ndarray:
        """(N,) each waypoint's union volume over its Gaussian ellipsoid's (1 when the Gaussian is exact)."""
        gaussian = _ball(self.waypoint_dims) * np.sqrt(np.maximum(_volume_det(self.gaussian_shapes, self.waypoint_dims), 1e-300))
        return self.waypoint_volumes() / gaussian

    def waypoint_volumes(self) -> np.ndarray:
        """(N,) volume of each waypoint's union, bounded above by the sum of its ellipsoids
        (exact when they do not overlap) [m^3; m^2 (area) with 2 waypoint dimensions]."""
        q = self.waypoint_dims
        return np.sum(_ball(q) * np.sqrt(np.maximum(_volume_det(self.waypoint_shapes, q), 0.0)), axis=0)


def _ball(q: int) -> float:
    """Volume of the unit q-ball (4 pi / 3, pi, 2)."""
    return math.pi ** (q / 2) / math.gamma(q / 2 + 1)


def _volume_det(shapes: np.ndarray, q: int) -> np.ndarray:
    """The product of the q largest eigenvalues of each (.., 3, 3) shape: its determinant for
    q = 3, and for q = 2 that of the flat ellipse (the height given, its third axis zero)."""
    if q == 3:
        return np.linalg.det(shapes)
    return np.prod(np.linalg.eigvalsh(shapes)[..., -q:], axis=-1)


# --------------------------------------------------------------------------- thresholds


@functools.lru_cache(maxsize=256)
def _quantiles(n: int, dof: int, q: int, level: float, sigma_estimated: bool):
    if not sigma_estimated:
        return float(special.chdtri(dof, 1.0 - level)), float(special.chdtri(q, 1.0 - level))
    nu = n - dof
    if nu <= 0:
        return np.inf, np.inf
    return float(dof * special.fdtri(dof, nu, level)), float(q * special.fdtri(q, nu, level))


def thresholds(n: int, dof: int, q: int, level: float, sigma_estimated: bool, ssr_min: float):
    """(pose threshold, waypoint threshold, weight scale) on sum w r^2 - min.

    sigma known: chi2_d, chi2_q. Estimated: the weights become 1/sigma_hat^2 with
    sigma_hat^2 = SSR_min / (N - d) and the thresholds d F(d, N-d), q F(q, N-d).
    """
    a, b = _quantiles(n, dof, q, level, sigma_estimated)
    if not sigma_estimated or n <= dof:
        return a, b, 1.0
    return a, b, 1.0 / max(ssr_min / (n - dof), 1e-300)


class Chart:
    """Pivoted tangent coordinates about one base pose (see the module docstring)."""

    def __init__(self, problem: _Data, minimum: _Minimum):
        self.problem, self.rot, self.t, self.bias = problem, np.asarray(minimum.rot, float), np.asarray(minimum.t, float), minimum.bias
        self.scale = minimum.scale
        self.a_omega = self.rot @ problem.b_omega  # world rotation vector per unit delta (3, d)
        self.b_t = problem.b_t
        # the pivot: the reference's centroid (see the module docstring)
        self.pivot = problem.pivot
        self.centred = problem.waypoints(self.rot, self.t) - self.pivot  # (N, 3)
        self.reported_centred = problem.reported_waypoints(self.rot, self.t) - self.pivot  # (K, 3)

    def world_rotations(self, delta):
        phi = delta @ self.a_omega.T
        return phi, exp_so3(phi)

    def reported_points(self, delta):
        """(M, d) -> (M, K, 3) the reported waypoints."""
        _, w = self.world_rotations(delta)
        return np.matmul(self.reported_centred[None], w.transpose(0, 2, 1)) + (self.pivot + delta @ self.b_t.T)[:, None, :]

    def minimum_at(self, delta: np.ndarray) -> _Minimum:
        """The pose and calibration of one step delta (d,) of this chart, as a (not yet refined) minimum."""
        rot, t = self.poses(delta[None])
        bias, scale = (float(v[0, 0]) for v in _calibration_at(self.problem, self.bias, self.scale, delta[None]))
        return _Minimum(rot[0], t[0], bias, scale)

    def poses(self, delta):
        """(M, d) -> (R' (M,3,3), t' (M,3)) in the library's convention."""
        _, w = self.world_rotations(delta)
        rot = w @ self.rot
        c = self.pivot
        t = c + np.einsum("mij,j->mi", w, self.t - c) + delta @ self.b_t.T
        return rot, t

    def evaluate(self, delta, weights, jacobian=False):
        """f = sum w r^2 for each row of delta (M, d); with the Jacobian (M, N, d) and residuals."""
        return _evaluate_steps(self.problem, delta, self.centred, self.a_omega, self.pivot, self.bias, self.scale, weights, jacobian)


def _evaluate_steps(problem: _Data, delta, centred, a_omega, pivots, bias, scale, weights, jacobian: bool):
    """f = sum w r^2 of each step delta (M, d) on its chart (``centred`` (N, 3) or (M, N, 3),
    ``a_omega`` (3, d) or (M, 3, d), ``pivots`` (3,) or (M, 3), the charts' calibration): the
    measurement model (fglocal.core.measurement) with lever q = W (p - pivot) and rotation tangent
    J_l(phi) A; with the residuals (M, N) and the Jacobian (M, N, d)."""
    phi = np.matmul(a_omega, delta[..., None])[..., 0]
    w = exp_so3(phi)
    q = np.matmul(centred, w.transpose(0, 2, 1))
    diff = q + (pivots + delta @ problem.b_t.T)[:, None, :] - problem.ref[None]
    dist = np.sqrt(np.sum(diff * diff, axis=2))
    b, k = _calibration_at(problem, bias, scale, delta)
    r = measurement.residuals(dist, b, k, problem.ranges[None])
    f = (r * r) @ weights
    if not jacobian:
        return f
    dof = problem.model.dof
    a = left_jacobian_so3(phi) @ a_omega  # (M, 3, d)
    rows = measurement.pose_rows(q, measurement.unit_vectors(diff, dist), a[..., :dof], problem.b_t[:, :dof])
    return f, r, measurement.jacobian(rows, dist, k, problem.calibration)


def _calibration_at(problem: _Data, bias, scale, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 1) the range bias and scale of each step: the base values plus the step's calibration
    coordinates (after the model's, in the order bias, scale), or the base values held."""
    m = len(delta)
    b = np.broadcast_to(np.asarray(bias, float).reshape(-1), (m,)).copy()
    k = np.broadcast_to(np.asarray(scale, float).reshape(-1), (m,)).copy()
    column = problem.model.dof
    if problem.calibration.bias:
        b, column = b + delta[:, column], column + 1
    if problem.calibration.scale:
        k = k + delta[:, column]
    return b[:, None], k[:, None]


def _hessian(chart: Chart, weights):
    _, _, jac = chart.evaluate(np.zeros((1, chart.problem.dof)), weights, jacobian=True)
    return jac[0].T @ (jac[0] * weights[:, None])


@functools.lru_cache(maxsize=64)
def _directions(d: int, m: int, seed: int) -> np.ndarray:
    """m unit vectors in R^d (antipodal pairs, fixed seed) plus the 2 d axes (cached, read-only)."""
    rng = np.random.default_rng(seed)
    half = rng.normal(size=((m + 1) // 2, d))
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    out = np.vstack([np.eye(d), -np.eye(d), half, -half])
    out.flags.writeable = False
    return out


# --------------------------------------------------------------------------- exploration


class MultiChart:
    """Several charts stacked so that walks from every base are evaluated in one batch."""

    def __init__(self, charts: list, compiled: bool = True):
        self.charts = charts
        self.problem = charts[0].problem
        self.centred = np.stack([c.centred for c in charts])  # (C, N, 3)
        self.a_omega = np.stack([c.a_omega for c in charts])  # (C, 3, d)
        self.b_t = charts[0].b_t
        self.pivots = np.stack([c.pivot for c in charts])  # (C, 3)
        self.biases = np.array([c.bias for c in charts])  # (C,)
        self.scales = np.array([c.scale for c in charts])  # (C,)
        self.compiled = compiled
        calibration, column = self.problem.calibration, self.problem.model.dof  # the step's calibration columns (-1: held)
        self.bias_col = column if calibration.bias else -1
        self.scale_col = column + int(calibration.bias) if calibration.scale else -1

    def evaluate(self, delta, rows, weights, jacobian=False):
        """f = sum w r^2 of each walk (step delta (M, d) on chart rows (M,)); with the residuals
        (M, N) and the Jacobian (M, N, d). Compiled (:mod:`fglocal.pipeline.region_kernel`)
        unless ``compiled`` is off; :meth:`evaluate_numpy` is the reference."""
        if not (self.compiled and walk_evaluate.ready()):
            return self.evaluate_numpy(delta, rows, weights, jacobian)
        f, r, jac = walk_evaluate(np.ascontiguousarray(delta, dtype=float), np.ascontiguousarray(rows, dtype=np.int64), self.centred, self.a_omega,
                                  self.pivots, self.b_t, self.problem.ref, self.problem.ranges, np.ascontiguousarray(weights, dtype=float),
                                  self.biases, self.scales, self.bias_col, self.scale_col, jacobian)
        return (f, r, jac) if jacobian else f

    def evaluate_numpy(self, delta, rows, weights, jacobian=False):
        """The numpy form of :meth:`evaluate` (the reference the kernel is tested against)."""
        return _evaluate_steps(self.problem, delta, self.centred[rows], self.a_omega[rows], self.pivots[rows], self.biases[rows], self.scales[rows],
                               weights, jacobian)


def _solve_batch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 b for a batch (K, d, d), (K, d); the pseudo-inverse when a system is singular (data
    that lie exactly in a plane leave the 6-DOF model a flat direction there)."""
    try:
        return np.linalg.solve(a, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.einsum("kij,kj->ki", np.linalg.pinv(a), b)


def _correct(mc: MultiChart, rows, weights, cur, fc, wv, h, steps: int, first=None):
    """Constrained Gauss-Newton on the hyperplanes w^T delta = const (one per walk)."""
    if first is None:
        _, r_pred, j_pred = mc.evaluate(cur, rows, weights, jacobian=True)
    else:
        r_pred, j_pred = first
    for _ in range(steps):
        jw = j_pred * weights[None, :, None]
        a = np.matmul(j_pred.transpose(0, 2, 1), jw) + 1e-6 * h
        g = np.matmul(jw.transpose(0, 2, 1), r_pred[..., None])[..., 0]
        a_inv_g, a_inv_w = _solve_batch(a, g), _solve_batch(a, wv)
        lam = np.sum(wv * a_inv_g, axis=1) / np.sum(wv * a_inv_w, axis=1)
        cand = cur - a_inv_g + lam[:, None] * a_inv_w
        f_c, r_c, j_c = mc.evaluate(cand, rows, weights, jacobian=True)
        better = f_c < fc
        cur = np.where(better[:, None], cand, cur)
        fc = np.where(better, f_c, fc)
        r_pred = np.where(better[:, None], r_c, r_pred)
        j_pred = np.where(better[:, None, None], j_c, j_pred)
    return cur, fc


def _waypoint_targets(chart: Chart, hessian: np.ndarray, count: int, q: int) -> np.ndarray:
    """(2 count q, d) delta-space gradients g = G_k^T e (both signs) of ``count`` waypoints (the
    first, the last, evenly between) along the principal axes e of their linearised ellipsoids
    G_k H^-1 G_k^T (the q largest: 2 for the planar model's flat ellipses)."""
    jk = waypoint_jacobians(chart)  # (K, 3, d)
    picks = np.unique(np.linspace(0, len(jk) - 1, min(count, len(jk))).round().astype(int))
    g = jk[picks]
    cov = np.matmul(np.matmul(g, np.linalg.pinv(hessian)[None]), g.transpose(0, 2, 1))
    _, axes = np.linalg.eigh(cov)  # ascending: the last q columns are the major axes
    grads = np.einsum("kie,kid->ked", axes[:, :, 3 - q:], g).reshape(-1, g.shape[2])
    return np.vstack([grads, -grads])


def _explore(charts: list, weights, f0s, thrs, settings: RegionSettings, dirs_list, f_global: float, levels_list=None):
    """Profile walks from every chart's base (a minimum with sum w r^2 = f0s[c]), all in one batch.

    thrs[c] is the statistic budget of chart c (threshold minus its minimum's own statistic).
    Returns (per chart: deltas (S, d), stats (S,) about f0s[c], Hessian), capped, best
    (chart index, delta, f) if a cost below f_global was met.
    """
    mc = MultiChart(charts, settings.compiled)
    rows_l: list[np.ndarray] = []
    tan_l: list[np.ndarray] = []
    w_l: list[np.ndarray] = []
    lev_l: list[np.ndarray] = []
    _, _, jac = mc.evaluate(np.zeros((len(charts), mc.problem.dof)), np.arange(len(charts)), weights, jacobian=True)
    hess = [j.T @ (j * weights[:, None]) for j in jac]  # Gauss-Newton Hessian at each base
    for c, h in enumerate(hess):
        evals, vecs = np.linalg.eigh(h)
        evals = np.maximum(evals, 1e-12 * max(evals[-1], 1e-300))
        dirs = dirs_list[c]
        if settings.waypoint_walks > 0:  # aimed at the waypoint regions' extremes: a = Lambda^-1/2 V^T g (rows), unit length
            aimed = _waypoint_targets(charts[c], h, settings.waypoint_walks, mc.problem.waypoint_dims) @ (vecs / np.sqrt(evals))
            norms = np.linalg.norm(aimed, axis=1, keepdims=True)
            dirs = np.vstack([dirs, aimed[norms[:, 0] > 0] / norms[norms[:, 0] > 0]])
        tan_l.append(dirs @ (vecs / np.sqrt(evals)).T)  # delta = V Lambda^-1/2 z; w^T tangent = 1
        w_l.append(dirs @ (vecs * np.sqrt(evals)).T)  # w = L a
        rows_l.append(np.full(len(dirs), c))
        lev_l.append(np.full(len(dirs), settings.max_levels if levels_list is None else levels_list[c]))
    rows = np.concatenate(rows_l)
    tangent, wvec = np.vstack(tan_l), np.vstack(w_l)
    hstack = np.stack(hess)
    max_lev = np.concatenate(lev_l)
    f0, thr = np.asarray(f0s, float)[rows], np.asarray(thrs, float)[rows]
    if settings.compiled and profile_walks.ready():
        walked = _walks_compiled(mc, settings, weights, rows, tangent, wvec, max_lev, f0, thr, hstack, f_global)
    else:
        walked = _walks_numpy(mc, settings, weights, rows, tangent, wvec, max_lev, f0, thr, hstack, f_global)
    (dl, st, rr), capped, best = walked
    per_chart = [(dl[rr == c], st[rr == c], hess[c]) for c in range(len(charts))]
    return per_chart, capped, best


def _walks_compiled(mc: MultiChart, settings: RegionSettings, weights, rows, tangent, wvec, max_lev, f0, thr, hstack, f_global: float):
    """The walks in compiled code (:func:`fglocal.pipeline.region_kernel.profile_walks`): the same
    samples as :func:`_walks_numpy` to round-off, in walk order instead of level order."""
    problem = mc.problem
    samples, stats_, counts, capped, best_walk, best_delta, best_f = profile_walks(
        rows.astype(np.int64), np.ascontiguousarray(tangent), np.ascontiguousarray(wvec), max_lev.astype(np.int64), f0, thr, hstack, mc.centred,
        mc.a_omega, mc.pivots, mc.b_t, problem.ref, problem.ranges, np.ascontiguousarray(weights, dtype=float), mc.biases, mc.scales,
        mc.bias_col, mc.scale_col, settings.method == "profile_rays", settings.corrector_steps, settings.restart_on_better, f_global,
        settings.max_step_rad, settings.max_step_rel * problem.scale, settings.max_whitened, settings.max_translation_rel * problem.scale,
        settings.step_halvings, settings.overshoot)
    taken = np.arange(samples.shape[1])[None, :] < counts[:, None]
    charts = np.arange(len(mc.charts))
    d = samples.shape[2]
    out = (np.vstack([np.zeros((len(charts), d)), samples[taken]]), np.concatenate([np.zeros(len(charts)), stats_[taken]]),
           np.concatenate([charts, np.repeat(rows, counts)]))
    best = (int(rows[best_walk]), best_delta.copy(), float(best_f)) if best_walk >= 0 else None
    return out, bool(capped), best


def _walks_numpy(mc: MultiChart, settings: RegionSettings, weights, rows, tangent, wvec, max_lev, f0, thr, hstack, f_global: float):
    """The walks, all active ones advanced one level at a time in numpy (the reference)."""
    charts = mc.charts
    d = mc.b_t.shape[1]
    root = np.sqrt(thr)
    m = len(rows)
    delta = np.zeros((m, d))
    s = np.zeros(m)
    fval = np.zeros(m)  # statistic (f - f0)
    active = np.ones(m, bool)
    step = 0.85 * root
    prev_delta = np.zeros((m, d))
    prev_s = np.zeros(m)
    out_delta, out_stat, out_rows = [np.zeros((len(charts), d))], [np.zeros(len(charts))], [np.arange(len(charts))]
    capped = False
    best = None
    max_t = settings.max_translation_rel * mc.problem.scale
    corrector = settings.method == "profile_rays"
    levels = np.zeros(m, int)  # levels advanced per walk (a halved retry is not one)
    halvings = np.full(m, settings.step_halvings)
    for _iteration in range(int(max_lev.max()) + settings.step_halvings):
        exhausted = active & (levels >= max_lev)  # still inside when its levels ran out
        capped |= bool(np.any(exhausted))
        active &= ~exhausted
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        rw = rows[idx]
        tg = tangent[idx]
        a_om = mc.a_omega[rw]
        limit = np.minimum(settings.max_step_rad / np.maximum(np.linalg.norm(np.matmul(a_om, tg[..., None])[..., 0], axis=1), 1e-300),
                           settings.max_step_rel * mc.problem.scale / np.maximum(np.linalg.norm(tg @ mc.b_t.T, axis=1), 1e-300))
        step[idx] = np.minimum(step[idx], limit)
        s_new = s[idx] + step[idx]
        pred = delta[idx] + step[idx, None] * tg
        f0i, thri = f0[idx], thr[idx]
        if corrector:
            f_pred, r_pred, j_pred = mc.evaluate(pred, rw, weights, jacobian=True)
            cur, fc = _correct(mc, rw, weights, pred, f_pred, wvec[idx], hstack[rw], settings.corrector_steps, (r_pred, j_pred))
        else:
            fc = mc.evaluate(pred, rw, weights)
            cur = pred
        stat = fc - f0i
        if settings.restart_on_better and np.any(fc < f_global - 1e-9 * max(f_global, 1.0)):
            k = int(np.argmin(fc))
            if best is None or fc[k] < best[2]:
                best = (int(rw[k]), cur[k].copy(), float(fc[k]))
        retry = (stat > thri) & (halvings[idx] > 0) & (stat - fval[idx] > settings.overshoot * (thri - fval[idx]))
        if np.any(retry):  # overshot: halve the step and retry from the same point
            step[idx[retry]] *= 0.5
            halvings[idx[retry]] -= 1
            keep = ~retry
            idx, rw, cur, stat, s_new, thri = idx[keep], rw[keep], cur[keep], stat[keep], s_new[keep], thri[keep]
        inside = stat <= thri
        out_delta.append(cur[inside])
        out_stat.append(stat[inside])
        out_rows.append(rw[inside])
        cross = ~inside
        if np.any(cross):  # interpolate between the last inside point and this one
            ci = idx[cross]
            d_in, d_out = delta[ci], cur[cross]
            f_in, f_out, t_c, r_c = fval[ci], stat[cross], thr[ci], rows[ci]
            frac = np.clip((t_c - f_in) / np.maximum(f_out - f_in, 1e-300), 0.0, 1.0)
            for _ in range(2):  # the interpolated point, then halfway back for those outside
                mid = d_in + frac[:, None] * (d_out - d_in)
                f_mid = mc.evaluate(mid, r_c, weights) - f0[ci]
                ok = f_mid <= t_c
                out_delta.append(mid[ok])
                out_stat.append(f_mid[ok])
                out_rows.append(r_c[ok])
                if np.all(ok):
                    break
                d_in, d_out, frac, t_c, r_c, ci = d_in[~ok], d_out[~ok], 0.5 * frac[~ok], t_c[~ok], r_c[~ok], ci[~ok]
        ii = idx[inside]
        levels[ii] += 1
        prev_delta[ii], prev_s[ii] = delta[ii], s[ii]
        delta[ii], s[ii], fval[ii] = cur[inside], s_new[inside], stat[inside]
        active[idx[~inside]] = False
        # secant tangent (keeps w^T tangent = 1) and the next step from f ~ alpha s^2
        moved = s[ii] - prev_s[ii]
        sec = (delta[ii] - prev_delta[ii]) / np.maximum(moved, 1e-300)[:, None]
        norm = np.sum(wvec[ii] * sec, axis=1)
        ok_n = np.abs(norm) > 1e-9
        tangent[ii] = np.where(ok_n[:, None], sec / np.where(ok_n, norm, 1.0)[:, None], tangent[ii])
        alpha = np.maximum(fval[ii], 1e-3 * thr[ii]) / np.maximum(s[ii], 1e-300) ** 2
        target = np.sqrt(thr[ii] / alpha) * 1.02
        step[ii] = np.clip(target - s[ii], 0.15 * s[ii], 1.5 * s[ii])
        # caps: whitened length, rotation angle, translation after the pivot rotation
        phi = np.matmul(mc.a_omega[rows[ii]], delta[ii][..., None])[..., 0]
        v = delta[ii] @ mc.b_t.T
        far = (s[ii] > settings.max_whitened * root[ii]) | (np.linalg.norm(phi, axis=1) > np.pi) | (np.linalg.norm(v, axis=1) > max_t)
        if np.any(far):
            capped = True
            active[ii[far]] = False
    if np.any(active):  # walks still inside the region when their levels ran out
        capped = True
    return (np.vstack(out_delta), np.concatenate(out_stat), np.concatenate(out_rows)), capped, best


def _floor_factors(shapes: np.ndarray, floors: np.ndarray, q: int) -> np.ndarray:
    """(N,) the least c with c shapes[k] holding floors[k] on the first q axes: the largest
    eigenvalue of S^-1/2 F S^-1/2 (numpy form of :func:`fglocal.pipeline.region_kernel.floor_factor`,
    the same eigenvalue floor)."""
    values, vectors = np.linalg.eigh(shapes[:, :q, :q])
    values = np.maximum(values, FLOOR_EIG_REL * np.maximum(values[:, -1:], 1e-300))
    root = np.matmul(vectors / np.sqrt(values)[:, None, :], vectors.transpose(0, 2, 1))
    both = root @ floors[:, :q, :q] @ root
    return np.linalg.eigvalsh(0.5 * (both + both.transpose(0, 2, 1)))[:, -1]


def _fit_ellipsoids(points: np.ndarray, centre: np.ndarray, shape0: np.ndarray, thr: float, floor: bool, q: int = 3, floor_moment: bool = False):
    """One ellipsoid per waypoint enclosing points (S, N, 3) about centre (N, 3).

    Candidates: shape0 (N, 3, 3) (the linearised unit-threshold shape) and the samples' second
    moment; each scaled to enclose every point (and, the moment with ``floor_moment``, the linearised
    ellipsoid at the threshold: shape0 x thr); the smaller volume wins.
    """
    dev = np.ascontiguousarray((points - centre[None]).transpose(1, 0, 2))  # (N, S, 3): batched matmuls per waypoint
    reg = 1e-12 * np.trace(shape0, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 1e-18 * np.eye(3)
    s0 = shape0 + reg
    inv0 = np.linalg.inv(s0)
    m0 = np.sum(np.matmul(dev, inv0) * dev, axis=2).max(axis=1)  # max_s dev^T S0^-1 dev per waypoint
    k0 = np.maximum(m0, thr) if floor else np.maximum(m0, 1e-12 * thr)
    shape_a = s0 * k0[:, None, None]
    moment = np.matmul(dev.transpose(0, 2, 1), dev) / max(len(points), 1) + 1e-6 * s0
    inv1 = np.linalg.inv(moment)
    m1 = np.maximum(np.sum(np.matmul(dev, inv1) * dev, axis=2).max(axis=1), 1e-300)
    if floor_moment:  # the moment's ellipsoid, too, holds the linearised one at the threshold
        m1 = m1 * np.maximum(_floor_factors(moment * m1[:, None, None], s0 * thr, q), 1.0)
    shape_b = moment * m1[:, None, None]
    det_a, det_b = _volume_det(shape_a, q), _volume_det(shape_b, q)
    use_b = (det_b < det_a) & np.isfinite(det_b) & (len(points) >= 12)
    return np.where(use_b[:, None, None], shape_b, shape_a), k0, use_b


def waypoint_jacobians(chart: Chart) -> np.ndarray:
    """(K, 3, d) d p_k / d delta of the reported waypoints at the chart's base."""
    q = chart.reported_centred
    return -np.einsum("nij,jd->nid", _skew_batch(q), chart.a_omega) + chart.b_t[None]


def _distinct_refined(problem: _Data, minima: list[_Minimum], settings: RegionSettings) -> list[_Minimum]:
    """Refine every supplied pose whose (unrefined) statistic is below 3x the threshold (vectorised
    LM) and merge duplicates, so that the screened minima of the search can be passed in; the
    converged ones (a Refinement that met its tolerance) are kept as they are."""
    ssr0 = np.array([problem.ssr(m.rot, m.t, m.bias, m.scale) for m in minima])
    _, thr_wp, wscale = thresholds(problem.n, problem.dof, problem.waypoint_dims, settings.level, problem.sigma is None, ssr0.min())
    candidates = np.flatnonzero((ssr0 - ssr0.min()) * wscale <= 3.0 * thr_wp * settings.threshold_scale)
    kept: list[int] = []  # near-duplicates dropped before refining (a polished minimum and its seed)
    for i in candidates[np.argsort(ssr0[candidates])]:
        if not any(np.linalg.norm(minima[i].rot - minima[k].rot) < 0.02 and np.linalg.norm(minima[i].t - minima[k].t) < 0.01 * problem.scale for k in kept):
            kept.append(int(i))
    todo = [i for i in kept if not minima[i].converged]
    refined_todo, ssr_todo = refine_batch(problem, [minima[i] for i in todo], settings.refine_iterations) if todo else ([], np.zeros(0))
    done = dict(zip(todo, zip(refined_todo, ssr_todo)))
    refined = [done[i][0] if i in done else minima[i] for i in kept]
    ssr = np.array([done[i][1] if i in done else ssr0[i] for i in kept])
    return [refined[i] for i in distinct(problem, refined, ssr)]


class _Pass:
    """One exploration of every retained minimum at one cost_min: the samples and the ellipsoids."""

    def __init__(self, problem: _Data, minima: list[_Minimum], settings: RegionSettings):
        self.problem, self.settings = problem, settings
        ssr = np.array([problem.ssr(m.rot, m.t, m.bias, m.scale) for m in minima])
        order = np.argsort(ssr)
        self.minima, ssr = [minima[i] for i in order], ssr[order]
        d, q = problem.dof, problem.waypoint_dims
        self.thr_pose, self.thr_wp, wscale = thresholds(problem.n, d, q, settings.level, problem.sigma is None, ssr[0])
        self.thr_pose *= settings.threshold_scale
        self.thr_wp *= settings.threshold_scale
        self.weights = problem.base_weights * wscale
        self.wscale = wscale
        self.f = ssr * wscale
        self.stat_min = self.f - self.f[0]
        self.charts: list[Chart] = []
        self.used: list[int] = []  # index into minima of each minimum's chart
        self.roots: list[int] = []  # per chart, the position in ``used`` of the minimum it was explored from
        self.deltas: list[np.ndarray] = []
        self.stats: list[np.ndarray] = []
        self.centres: list[np.ndarray] = []
        self.shapes: list[np.ndarray] = []
        self.metrics: list[np.ndarray] = []  # per chart (K, 3, 3): the inverse of its linearised waypoint ellipsoids at its budget
        self.capped = False
        self.better: tuple[Chart, np.ndarray, float] | None = None  # (chart, delta, f) of a cost below the best minimum's
        self.absorbed = 0
        self.branched = 0  # charts started at samples (branches)
        self.nonlinear = False  # some chart's samples reached beyond 1.25 x its linearised ellipsoids at its budget
        self.gaussian_ok = True
        self.gaussian_shapes: np.ndarray | None = None  # the linearised ellipsoids at the best minimum, at the threshold

    def add(self, i: int, chart: Chart, deltas: np.ndarray, stats_: np.ndarray, hessian: np.ndarray) -> np.ndarray:
        """Record minimum i's samples and fit its waypoint ellipsoids; returns each waypoint's
        enclosing scale in units of the linearised shape."""
        self.used.append(i)
        return self.add_part(len(self.used) - 1, chart, deltas, stats_, hessian, float(self.stat_min[i]))

    def add_part(self, root: int, chart: Chart, deltas: np.ndarray, stats_: np.ndarray, hessian: np.ndarray, base_stat: float,
                 branch: bool = False) -> np.ndarray:
        """Record one chart's samples (statistics about its base, whose own is ``base_stat``) and
        fit its waypoint ellipsoids, floored at the base's linearised ellipsoid at the budget left
        (threshold - base_stat), for a ``branch`` shortened to what the cost supports
        (:meth:`_validated_shapes`); ``root`` is the minimum (position in ``used``) it came from."""
        self.charts.append(chart)
        self.roots.append(root)
        self.deltas.append(deltas)
        self.stats.append(stats_ + base_stat)
        jk = waypoint_jacobians(chart)  # (N, 3, d)
        h_inv = np.linalg.pinv(hessian)
        shape0 = np.matmul(np.matmul(jk, h_inv[None]), jk.transpose(0, 2, 1))
        centre = self.problem.reported_waypoints(chart.rot, chart.t)
        budget = float(self.thr_wp - base_stat)
        if self.gaussian_shapes is None:
            self.gaussian_shapes = shape0 * self.thr_wp
        metric = np.linalg.pinv(shape0 * budget, rcond=1e-9, hermitian=True)
        if branch and self.settings.validate_floor and len(deltas) > 1:
            shape0 = self._validated_shapes(chart, deltas, centre, jk, h_inv, shape0, budget, metric)
        if self.settings.method == "gaussian":
            shapes, k0 = shape0 * self.thr_wp, np.full(len(centre), self.thr_wp)
        elif self.settings.compiled and fit_waypoint_ellipsoids.ready():
            shapes, k0, _ = fit_waypoint_ellipsoids(np.ascontiguousarray(deltas, dtype=float), chart.reported_centred, np.ascontiguousarray(chart.a_omega),
                                                    chart.pivot, np.ascontiguousarray(chart.b_t), centre, np.ascontiguousarray(shape0),
                                                    budget, bool(self.settings.floor_gaussian), int(self.problem.waypoint_dims),
                                                    bool(self.settings.floor_moment))
        else:
            shapes, k0, _ = _fit_ellipsoids(chart.reported_points(deltas), centre, shape0, budget, self.settings.floor_gaussian,
                                            self.problem.waypoint_dims, self.settings.floor_moment)
        self.centres.append(centre)
        self.shapes.append(shapes)
        self.metrics.append(metric)
        self.nonlinear |= bool(np.any(k0 > 1.25 * budget))
        return k0

    def _validated_shapes(self, chart: Chart, deltas: np.ndarray, centre: np.ndarray, jk: np.ndarray, h_inv: np.ndarray, shape0: np.ndarray,
                          budget: float, metric: np.ndarray) -> np.ndarray:
        """The linearised waypoint shapes with each principal axis shortened to what the cost supports.

        The floor of a chart's ellipsoids is its linearised one at the budget: exact for a linear
        model, far too large where the cost rises faster than its quadratic (on a near-coplanar
        flight with sigma estimated the linearised 95 % ellipsoid reached 2.3 km along z where the
        exact set spans 0.5 km). For each waypoint k and principal axis e (half-length h) the
        linear model's least-cost pose step that moves p_k by t h e is delta = t H^+ G_k^T e
        sqrt(budget / lambda); the axis keeps t h for the largest t in VALIDATION_STEPS whose step,
        either way, has statistic <= budget (its cost, not its linearisation), tried at
        VALIDATED_WAYPOINTS waypoints and carried to their neighbours. Skipped when the
        walks already met the floor: every waypoint's farthest sample at 0.8-1.25 x the budget in
        the linearised metric (the Gaussian case)."""
        points = chart.reported_points(deltas) - centre[None]  # (S, K, 3)
        reach = np.einsum("ski,kij,skj->sk", points, metric, points).max(axis=0)  # (K,) in budget units
        if np.all((reach >= 0.8) & (reach <= 1.25)):
            return shape0
        q = self.problem.waypoint_dims
        all_values, all_axes = np.linalg.eigh(shape0)  # ascending: the last q are the waypoint's axes
        values, axes = np.maximum(all_values[:, 3 - q:], 1e-300), all_axes[:, :, 3 - q:]  # (K, q), (K, 3, q)
        picks = np.unique(np.linspace(0, len(shape0) - 1, min(VALIDATED_WAYPOINTS, len(shape0))).round().astype(int))
        steps = np.einsum("de,kie,kiq->kqd", h_inv, jk[picks], axes[picks]) * np.sqrt(budget / values[picks])[..., None]  # (P, q, d)
        t = np.asarray(VALIDATION_STEPS)
        trial = (t[:, None, None, None, None] * np.array([1.0, -1.0])[None, :, None, None, None] * steps[None, None]).reshape(-1, steps.shape[-1])
        f0 = chart.evaluate(np.zeros((1, steps.shape[-1])), self.weights)[0]
        ok = (chart.evaluate(trial, self.weights) - f0 <= budget).reshape(len(t), 2, *steps.shape[:2]).any(axis=1)  # (T, P, q)
        picked = np.where(ok.any(axis=0), t[np.argmax(ok, axis=0)], t[-1])  # the largest supported step, else the smallest tried
        nearest = np.abs(np.arange(len(shape0))[:, None] - picks[None, :]).argmin(axis=1)
        scale = picked[nearest]  # (K, q)
        kept = np.concatenate([all_values[:, :3 - q], values * scale**2], axis=1)  # the flat direction (planar: the given height) as it was
        return np.einsum("kiq,kq,kjq->kij", all_axes, kept, all_axes)

    def inside_so_far(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) bool: inside the union fitted so far?"""
        inside = np.zeros(len(points), bool)
        for centre, shape in zip(self.centres, self.shapes):
            dv = points - centre
            inside |= np.einsum("ni,ni->n", dv, np.linalg.solve(shape, dv[..., None])[..., 0]) <= 1.0
        return inside

    def _branch_bases(self, charts: range, count: int) -> list[tuple[int, np.ndarray]]:
        """Up to ``count`` samples of the given charts to branch from: statistic at most
        branch_stat_fraction x the threshold, farthest first (greedy) from every chart's base, each
        at least branch_min_distance away from all of them. The distance from a base is the RMS
        over waypoints of the Mahalanobis distance in that base's linearised waypoint ellipsoids at
        the threshold (a sample a linear model would explain lies within sqrt(its statistic /
        threshold) of its base). Returns (chart, delta) pairs."""
        settings = self.settings
        pool_c, pool_d, pool_p = [], [], []
        moved_m = MOVED_REL * self.problem.scale  # a sample within round-off of its base is no place to branch from (an exact fit)
        for c in charts:
            shift = np.abs(self.charts[c].reported_points(self.deltas[c]) - self.centres[c][None]).max(axis=(1, 2))
            low = (self.stats[c] <= settings.branch_stat_fraction * self.thr_wp) & (shift > moved_m)
            if np.any(low):
                pool_c.append(np.full(int(low.sum()), c))
                pool_d.append(self.deltas[c][low])
                pool_p.append(self.charts[c].reported_points(self.deltas[c][low]))
        if not pool_c:
            return []
        which, deltas, points = np.concatenate(pool_c), np.vstack(pool_d), np.concatenate(pool_p)  # points (S, K, 3)

        def distance(centre: np.ndarray, metric: np.ndarray) -> np.ndarray:
            dv = points - centre[None]
            return np.sqrt(np.mean(np.einsum("ski,kij,skj->sk", dv, metric, dv), axis=1))

        nearest = np.min([distance(centre, metric) for centre, metric in zip(self.centres, self.metrics)], axis=0)
        picked: list[tuple[int, np.ndarray]] = []
        while len(picked) < count:
            j = int(np.argmax(nearest))
            if nearest[j] < settings.branch_min_distance:
                break
            picked.append((int(which[j]), deltas[j]))
            # the new base's metric is not known before its chart is built: the picking chart's stands in
            nearest = np.minimum(nearest, distance(points[j], self.metrics[which[j]]))
        return picked

    def branch(self, dirs: np.ndarray) -> None:
        """Charts at far, low samples, explored like secondary minima (:attr:`RegionSettings.branches`)."""
        problem, settings = self.problem, self.settings
        left, start = settings.branches, 0
        for _generation in range(settings.branch_generations):
            if left <= 0:
                break
            picks = self._branch_bases(range(start, len(self.charts)), left)
            if not picks:
                break
            charts, f0s, roots = [], [], []
            for c, delta in picks:
                parent = self.charts[c]
                base = parent.minimum_at(delta)
                charts.append(Chart(problem, base))
                f0s.append(problem.ssr(base.rot, base.t, base.bias, base.scale) * self.wscale)
                roots.append(self.roots[c])
            base_stats = [f - self.f[0] for f in f0s]
            results, capped, best = _explore(charts, self.weights, f0s, [self.thr_wp - b for b in base_stats], settings, [dirs] * len(charts),
                                             self.f[0], [settings.max_levels_secondary] * len(charts))
            self.capped |= capped
            if best is not None:
                self.note_better(charts[best[0]], best)
            start = len(self.charts)
            for root, chart, (deltas, stats_, hessian), base_stat in zip(roots, charts, results, base_stats):
                self.add_part(root, chart, deltas, stats_, hessian, base_stat, branch=True)
            self.branched += len(charts)
            left -= len(charts)

    def note_better(self, chart: Chart, best) -> None:
        if best is not None and (self.better is None or best[2] < self.better[2]):
            self.better = (chart, best[1], best[2])

    def run(self, dirs_primary: np.ndarray, dirs_secondary: np.ndarray) -> None:
        problem, settings, d = self.problem, self.settings, self.problem.dof
        retained = [i for i in range(len(self.minima)) if self.stat_min[i] <= self.thr_wp]
        first = Chart(problem, self.minima[0])
        if settings.method == "gaussian":
            self.add(0, first, np.zeros((1, d)), np.zeros(1), _hessian(first, self.weights))
            return
        (res0,), self.capped, best = _explore([first], self.weights, [self.f[0]], [self.thr_wp], settings, [dirs_primary], self.f[0])
        self.note_better(first, best)
        k0 = self.add(0, first, *res0)
        self.gaussian_ok = not np.any(k0 > 1.25 * self.thr_wp)
        axes_only = _directions(d, settings.contained_directions, settings.seed)
        charts, dirs, kept = [], [], []
        for i in retained[1:]:  # every other retained minimum, in one batch
            contained = settings.skip_contained and bool(self.inside_so_far(problem.reported_waypoints(self.minima[i].rot, self.minima[i].t)).all())
            self.absorbed += int(contained)
            if contained and settings.contained_directions < 0:
                continue
            kept.append(i)
            charts.append(Chart(problem, self.minima[i]))
            dirs.append(axes_only if contained else dirs_secondary)
        if charts:
            results, capped, best = _explore(charts, self.weights, [self.f[i] for i in kept], [self.thr_wp - self.stat_min[i] for i in kept],
                                             settings, dirs, self.f[0], [settings.max_levels_secondary] * len(charts))
            self.capped |= capped
            if best is not None:
                self.note_better(charts[best[0]], best)
            for i, chart, result in zip(kept, charts, results):
                self.add(i, chart, *result)
        if settings.branches > 0 and (self.nonlinear or self.capped) and self.better is None:
            self.branch(_directions(d, settings.branch_directions, settings.seed))


def _as_minimum(m) -> _Minimum:
    if hasattr(m, "world_R_local"):
        bias, scale = getattr(m, "bias_m", 0.0), getattr(m, "scale", 0.0)
        return _Minimum(np.asarray(m.world_R_local, float), np.asarray(m.world_t_local, float), float(bias or 0.0), float(scale or 0.0),
                        bool(getattr(m, "converged", False)))
    return _Minimum(np.asarray(m[0], float), np.asarray(m[1], float), float(m[2]) if len(m) > 2 else 0.0)


def compute_region(range_problem: RangeProblem, model: Model, minima, settings: RegionSettings = RegionSettings(),
                   norm: Normalization | None = None, with_bias: RangeCalibration | bool = False,
                   reported_local: np.ndarray | None = None) -> Region:
    """The LR region of the pose and per-waypoint unions of ellipsoids.

    Args:
        range_problem: the ranges fitted (sigma None: estimated, the F forms).
        model: the pose model.
        minima: every distinct minimum the search found, refined or only screened: (R, t) pairs or
            objects with ``world_R_local`` / ``world_t_local`` (/ ``bias_m``, ``scale``); costs are recomputed here.
        settings: the exploration's settings.
        norm: the pipeline's normalisation of the problem (computed when not given).
        with_bias: the range calibration estimated (a :class:`fglocal.core.calibration.RangeCalibration`,
            or a bool for the bias alone; the minima's ``bias_m`` and ``scale``): one more unknown
            each, profiled out of the waypoint regions like the pose's own.
        reported_local: the local positions whose waypoint regions are reported (default: the
            problem's; the pipeline passes every row of the agent when only the inliers are fitted).
    """
    start = time.perf_counter()
    problem = _Data(range_problem, model, norm or model.normalization(range_problem), with_bias, reported_local)
    given = [_as_minimum(m) for m in minima]
    if not given:
        raise ValueError("compute_region needs at least one minimum")
    if settings.refine_minima:
        given = _distinct_refined(problem, given, settings)
    dirs_primary = _directions(problem.dof, settings.num_directions, settings.seed)
    dirs_secondary = _directions(problem.dof, settings.num_directions_secondary, settings.seed)
    notes: list[str] = []
    for _attempt in range(3):  # a walk that meets a lower cost adds that minimum and restarts
        explored = _Pass(problem, given, settings)
        explored.run(dirs_primary, dirs_secondary)
        if explored.better is None or not settings.restart_on_better:
            break
        chart, delta, _ = explored.better
        refined, ssr_r = refine_batch(problem, [chart.minimum_at(delta)], 50)
        best = explored.minima[0]
        notes.append(f"exploration met a lower cost than the supplied best: refined a new minimum "
                     f"(SSR {ssr_r[0]:.6g} < {problem.ssr(best.rot, best.t, best.bias, best.scale):.6g})")
        given = explored.minima + refined
    if explored.branched:
        notes.append(f"{explored.branched} chart(s) started at samples far along the valleys (branches) added parts to the union")
    if explored.absorbed:
        how = "explored along the axes only" if settings.contained_directions >= 0 else "not explored"
        notes.append(f"{explored.absorbed} minimum(s) already inside the best minimum's region were {how}")
    if settings.compiled and chart_pose_samples.ready():
        rotvec_s, t_s = zip(*(chart_pose_samples(np.ascontiguousarray(delta, dtype=float), np.ascontiguousarray(chart.a_omega), np.ascontiguousarray(chart.b_t),
                                                 chart.rot, chart.t, chart.pivot) for chart, delta in zip(explored.charts, explored.deltas)))
    else:
        rot_s, t_s = zip(*(chart.poses(delta) for chart, delta in zip(explored.charts, explored.deltas)))
        rotvec_s = (log_so3(np.vstack(rot_s)),)
    gaussian_ok = explored.gaussian_ok and len(explored.charts) == 1 and explored.absorbed == 0 and not explored.capped
    assert explored.gaussian_shapes is not None  # the best minimum is always explored
    return Region(
        method=settings.method, level=settings.level, threshold_pose=explored.thr_pose, threshold_waypoint=explored.thr_wp,
        sigma_estimated=problem.sigma is None,
        minima=[{"rot": explored.minima[i].rot, "t": explored.minima[i].t, "bias_m": explored.minima[i].bias, "scale": explored.minima[i].scale,
                 "stat": float(explored.stat_min[i])}
                for i in explored.used],
        samples_rotvec=np.vstack(rotvec_s), samples_t=np.vstack(t_s), samples_stat=np.concatenate(explored.stats),
        samples_minimum=np.concatenate([np.full(len(st), root) for root, st in zip(explored.roots, explored.stats)]),
        waypoint_centres=np.stack(explored.centres), waypoint_shapes=np.stack(explored.shapes), gaussian_shapes=explored.gaussian_shapes, gaussian_consistent=bool(gaussian_ok), capped=explored.capped,
        seconds=time.perf_counter() - start, notes=notes, waypoint_dims=problem.waypoint_dims,
    )
