"""An independent reference for the likelihood-ratio set: nested sampling (dynesty) of the pose.

Why: the pipeline's region (fglocal/pipeline/regions.py) is explored by profile walks from the
minima the search found; a part of the set that no walk reaches, or a minimum the search missed,
is simply absent from it. This module samples the same set on another principle: nested
sampling from a prior that covers every plausible pose, with no start from the pipeline and
none of its exploration code (only fglocal.core.measurement for the range model).

The set (docs/uncertainty.md, "What the region is"): with c = 0.5 sum(((pred - d) / sigma)^2)
and c_min its global minimum, the waypoint-k region is the projection onto p_k = R l_k + T of
{pose (and calibration) : 2 (c - c_min) <= chi2_q(0.95)}, q = 3 (q = 2 for the planar model);
with sigma estimated (sigma_m None) the F form (SSR - SSR_min) / (SSR_min / (N - d)) <=
q F(q, N - d; 0.95), d = model dof + calibration unknowns. A sample whose statistic is below
the waypoint threshold has *every* waypoint in its exact region.

Prior (unit cube -> pose):
  * rotation: uniform on SO(3) (Shoemake's quaternion from 3 numbers, its second phase on
    [-pi/2, pi/2] so that w >= 0: one quaternion per rotation, else every mode appears twice in
    the cube and the two copies share the live points; the first phase periodic) for 6dof; yaw
    uniform on [-pi, pi) (periodic) for 4dof and planar;
  * the world position of the agent's local centroid, R mean(l) + T, uniform in the box centred
    on the reference's centroid with half-width h = (max(d) + B) / (1 - S) + max_k |l_k - mean(l)|
    (B, S the calibration bounds below, 0 without them): every waypoint of a pose whose ranges
    are all plausible lies within max(d)-ish of its reference point, so the centroid lies in the
    box; for planar the box is 2-D (x, y) and T_z = 0 (the planar model's world_t_local =
    [t_x, t_y, 0]: heights given, world z = local z);
  * bias b uniform on [-B, B], B = 0.25 max(d), and scale k uniform on [-S, S], S = 0.2, when
    estimated (far beyond any calibration the pipeline reports on these problems).

Log-likelihood: -c (sigma known), or -0.5 SSR / s0^2 (sigma estimated; s0 a rough scale, half
the residual scale at the best fit known beforehand: the temperature only sets how densely the
levels are resolved, the set is selected afterwards by the F statistic).

c_min = min(the sampler's best after a scipy least_squares polish from its best point, the
pipeline's best cost when given). Every sample (dead and live points) is returned with its
waypoints and its statistic relative to c_min; deterministic for a seed.
"""

import dataclasses
import time

import numba
import numpy as np
from scipy import optimize, special

from fglocal.core import measurement

#: Calibration prior bounds: bias in [-BIAS_REL max(d), +], scale error in [-SCALE_ABS, +].
BIAS_REL = 0.25
SCALE_ABS = 0.2
#: Default sampler configuration (bench_regions' full mode; its agreement between seeds is measured by
#: convergence() and recorded in docs/uncertainty.md). rwalk copies a live point and walks from it, so
#: the shares of disconnected parts drift (roughly by H / nlive, H the information): parts of a
#: multimodal set are lost at small nlive (seen: 1 of 4 minima kept with 150-500 live points).
NLIVE = 200
DLOGZ = 0.01
SAMPLE = "rwalk"
WALKS = 10
LEVEL = 0.95


@dataclasses.dataclass
class ReferenceSet:
    """The samples of one problem's nested-sampling run.

    Attributes:
        waypoints: (M, N, 3) every sample's world waypoints (the problem's row order) [m].
        stat: (M,) the statistic relative to c_min (2 (c - c_min), or the F-form ratio).
        threshold: the waypoint threshold (chi2_q or q F(q, N - d) at 0.95).
        in_set: (M,) stat <= threshold.
        c_min: the minimum cost (0.5 sum w r^2; with sigma estimated 0.5 SSR) used.
        sampler_best: the sampler's best cost after its polish (same units).
        rotations, translations: (M, 3, 3) and (M, 3) the samples' poses; calibration (M, 2) bias, scale.
        seconds: wall-clock of the run (sampler + polish).
        calls: likelihood evaluations of the sampler.
    """

    waypoints: np.ndarray
    stat: np.ndarray
    threshold: float
    in_set: np.ndarray
    c_min: float
    sampler_best: float
    rotations: np.ndarray
    translations: np.ndarray
    calibration: np.ndarray
    seconds: float
    calls: int
    dims: int  # waypoint dimensions tested (2 for planar)


class _Space:
    """The prior transform and the cost of one problem (numpy only)."""

    def __init__(self, problem, model: str, with_bias: bool, with_scale: bool):
        self.ref = np.asarray(problem.ref_position_m, float)
        self.local = np.asarray(problem.local_position_m, float)
        self.ranges = np.asarray(problem.range_m, float)
        self.sigma_known = problem.sigma_m is not None
        self.weights = 1.0 / np.asarray(problem.sigma_m, float) ** 2 if self.sigma_known else np.ones(len(self.ranges))
        self.model, self.with_bias, self.with_scale = model, with_bias, with_scale
        self.n = len(self.ranges)
        self.dof = {"6dof": 6, "4dof": 4, "planar": 3}[model] + int(with_bias) + int(with_scale)
        self.q = 2 if model == "planar" else 3
        self.centroid_local = self.local.mean(axis=0)
        self.centroid_ref = self.ref.mean(axis=0)
        self.bias_bound = BIAS_REL * float(self.ranges.max()) if with_bias else 0.0
        self.scale_bound = SCALE_ABS if with_scale else 0.0
        extent = float(np.max(np.linalg.norm(self.local - self.centroid_local, axis=1)))
        self.half_width = (float(self.ranges.max()) + self.bias_bound) / (1.0 - self.scale_bound) + extent
        self.n_rot = 3 if model == "6dof" else 1
        self.n_pos = 2 if model == "planar" else 3
        self.ndim = self.n_rot + self.n_pos + int(with_bias) + int(with_scale)
        # the angle numbers wrap around (Shoemake's two phases; the yaw)
        self.periodic = [1] if model == "6dof" else [0]

    def rotation(self, u: np.ndarray) -> np.ndarray:
        if self.model == "6dof":
            a, b = np.sqrt(1.0 - u[0]), np.sqrt(u[0])
            x, y, z, w = a * np.sin(2 * np.pi * u[1]), a * np.cos(2 * np.pi * u[1]), b * np.sin(np.pi * (u[2] - 0.5)), b * np.cos(np.pi * (u[2] - 0.5))
            return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                             [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                             [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        return _rz(np.pi * (2.0 * u[0] - 1.0))

    def pose(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(R, T, bias, scale) of a unit-cube point."""
        rot = self.rotation(u)
        k = self.n_rot
        centroid = self.centroid_ref.copy()
        centroid[:self.n_pos] += self.half_width * (2.0 * u[k:k + self.n_pos] - 1.0)
        if self.model == "planar":  # T_z = 0: the centroid's height is the local one
            centroid[2] = self.centroid_local[2]
        trans = centroid - rot @ self.centroid_local
        k += self.n_pos
        bias = scale = 0.0
        if self.with_bias:
            bias, k = self.bias_bound * (2.0 * u[k] - 1.0), k + 1
        if self.with_scale:
            scale = self.scale_bound * (2.0 * u[k] - 1.0)
        return rot, trans, bias, scale

    def residuals(self, rot, trans, bias=0.0, scale=0.0) -> np.ndarray:
        dist = np.linalg.norm(self.local @ rot.T + trans - self.ref, axis=1)
        return measurement.residuals(dist, bias, scale, self.ranges)

    def cost(self, rot, trans, bias=0.0, scale=0.0) -> float:
        """0.5 sum w r^2 (w = 1 / sigma^2, or 1 with sigma estimated: then 0.5 SSR)."""
        r = self.residuals(rot, trans, bias, scale)
        return 0.5 * float(measurement.whitened_cost(r, self.weights))

    def thresholds(self) -> float:
        if self.sigma_known:
            return float(special.chdtri(self.q, 1.0 - LEVEL))
        return float(self.q * special.fdtri(self.q, self.n - self.dof, LEVEL))

    def statistic(self, costs: np.ndarray, c_min: float) -> np.ndarray:
        if self.sigma_known:
            return 2.0 * (costs - c_min)
        return (costs - c_min) / max(c_min / (self.n - self.dof), 1e-300)  # the 0.5's cancel

    def polish(self, rot, trans, bias, scale) -> float:
        """The least cost reached by scipy's least_squares from a pose (the model's unknowns only)."""
        x0 = self._params(rot, trans, bias, scale)
        sqrt_w = np.sqrt(self.weights)
        fit = optimize.least_squares(lambda x: sqrt_w * self.residuals(*self._unparams(x)), x0, method="lm", xtol=1e-12, ftol=1e-12, max_nfev=2000)
        return min(self.cost(*self._unparams(fit.x)), self.cost(rot, trans, bias, scale))

    def _params(self, rot, trans, bias, scale) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        if self.model == "6dof":
            head = [*Rotation.from_matrix(rot).as_rotvec(), *trans]
        elif self.model == "4dof":
            head = [np.arctan2(rot[1, 0], rot[0, 0]), *trans]
        else:
            head = [np.arctan2(rot[1, 0], rot[0, 0]), *trans[:2]]
        return np.array(head + ([bias] if self.with_bias else []) + ([scale] if self.with_scale else []), float)

    def _unparams(self, x):
        from scipy.spatial.transform import Rotation

        if self.model == "6dof":
            rot, trans, k = Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6], 6
        elif self.model == "4dof":
            rot, trans, k = _rz(x[0]), x[1:4], 4
        else:
            rot, trans, k = _rz(x[0]), np.array([x[1], x[2], 0.0]), 3
        bias = scale = 0.0
        if self.with_bias:
            bias, k = x[k], k + 1
        if self.with_scale:
            scale = x[k]
        return rot, trans, bias, scale


@numba.njit(cache=False)
def _unit_cost(u, model, ref, local, ranges, weights, centroid_ref, centroid_local, half_width, bias_bound, scale_bound, with_bias, with_scale):
    """0.5 sum w r^2 at a unit-cube point: _Space.pose then _Space.cost, compiled (the sampler's
    likelihood; dynesty calls it ~1e5 times per problem). model 0 6dof, 1 4dof, 2 planar."""
    rot = np.empty((3, 3))
    if model == 0:
        a, b = np.sqrt(1.0 - u[0]), np.sqrt(u[0])
        x, y, z, w = a * np.sin(2 * np.pi * u[1]), a * np.cos(2 * np.pi * u[1]), b * np.sin(np.pi * (u[2] - 0.5)), b * np.cos(np.pi * (u[2] - 0.5))
        rot[0, 0], rot[0, 1], rot[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
        rot[1, 0], rot[1, 1], rot[1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
        rot[2, 0], rot[2, 1], rot[2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
        k = 3
    else:
        yaw = np.pi * (2.0 * u[0] - 1.0)
        c, s = np.cos(yaw), np.sin(yaw)
        rot[0, 0], rot[0, 1], rot[0, 2] = c, -s, 0.0
        rot[1, 0], rot[1, 1], rot[1, 2] = s, c, 0.0
        rot[2, 0], rot[2, 1], rot[2, 2] = 0.0, 0.0, 1.0
        k = 1
    n_pos = 2 if model == 2 else 3
    centroid = centroid_ref.copy()
    for i in range(n_pos):
        centroid[i] += half_width * (2.0 * u[k + i] - 1.0)
    if model == 2:
        centroid[2] = centroid_local[2]
    k += n_pos
    bias = 0.0
    scale = 0.0
    if with_bias:
        bias = bias_bound * (2.0 * u[k] - 1.0)
        k += 1
    if with_scale:
        scale = scale_bound * (2.0 * u[k] - 1.0)
    trans = centroid - rot @ centroid_local
    total = 0.0
    for j in range(len(ranges)):
        d2 = 0.0
        for i in range(3):
            p = rot[i, 0] * local[j, 0] + rot[i, 1] * local[j, 1] + rot[i, 2] * local[j, 2] + trans[i] - ref[j, i]
            d2 += p * p
        r = (1.0 + scale) * np.sqrt(d2) + bias - ranges[j]
        total += weights[j] * r * r
    return 0.5 * total


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def reference_set(problem, model: str = "6dof", with_bias: bool = False, with_scale: bool = False, seed: int = 0, nlive: int = NLIVE,
                  best_cost: float | None = None, dlogz: float = DLOGZ, sample: str = SAMPLE, walks: int = WALKS, s0: float | None = None) -> ReferenceSet:
    """Nested-sample the likelihood-ratio set of one problem (see the module docstring).

    Args:
        problem: a ``fglocal.RangeProblem`` (sigma_m None: sigma estimated, the F form).
        model: "6dof", "4dof" or "planar".
        with_bias, with_scale: the range calibration unknowns estimated (each one more prior axis).
        best_cost: the pipeline's best cost (0.5 sum w r^2; 0.5 SSR with sigma estimated), so that
            c_min is the lower of it and the sampler's polished best. Never used as a start.
        s0: the temperature with sigma estimated [m]; default half the residual scale of the best
            cost known before sampling (``best_cost``, else a polish from 16 prior draws).
    """
    import dynesty

    start = time.perf_counter()
    space = _Space(problem, model, with_bias, with_scale)
    rng = np.random.default_rng(seed)
    if space.sigma_known:
        temperature = 1.0
    else:
        if s0 is None:
            known = best_cost if best_cost is not None else min(space.polish(*space.pose(u)) for u in rng.uniform(size=(16, space.ndim)))
            s0 = 0.5 * np.sqrt(2.0 * known / max(space.n - space.dof, 1))
        temperature = 1.0 / max(s0, 1e-12) ** 2

    args = ({"6dof": 0, "4dof": 1, "planar": 2}[model], space.ref, space.local, space.ranges, space.weights, space.centroid_ref, space.centroid_local,
            space.half_width, space.bias_bound, space.scale_bound, with_bias, with_scale)

    def loglike(u):
        return -temperature * _unit_cost(u, *args)

    sampler = dynesty.NestedSampler(loglike, lambda u: u, space.ndim, nlive=nlive, bound="multi", sample=sample, periodic=space.periodic,
                                    walks=walks, rstate=rng)
    sampler.run_nested(dlogz=dlogz, print_progress=False)
    res = sampler.results
    units = np.asarray(res.samples_u)
    poses = [space.pose(u) for u in units]
    rotations = np.array([p[0] for p in poses])
    translations = np.array([p[1] for p in poses])
    calibration = np.array([[p[2], p[3]] for p in poses])
    costs = np.array([space.cost(*p) for p in poses])
    best = int(np.argmin(costs))
    sampler_best = space.polish(*poses[best])
    c_min = sampler_best if best_cost is None else min(sampler_best, float(best_cost))
    stat = space.statistic(costs, c_min)
    threshold = space.thresholds()
    waypoints = np.einsum("mij,nj->mni", rotations, space.local) + translations[:, None, :]
    return ReferenceSet(waypoints=waypoints, stat=stat, threshold=threshold, in_set=stat <= threshold, c_min=c_min, sampler_best=sampler_best,
                        rotations=rotations, translations=translations, calibration=calibration, seconds=time.perf_counter() - start,
                        calls=int(np.sum(res.ncall)), dims=space.q)


def set_boxes(ref: ReferenceSet) -> np.ndarray:
    """(N, dims, 2) per waypoint the [min, max] of the in-set waypoints along world x, y (, z)."""
    pts = ref.waypoints[ref.in_set][..., :ref.dims]
    return np.stack([pts.min(axis=0), pts.max(axis=0)], axis=-1)


def box_coverage(ref: ReferenceSet, boxes: np.ndarray) -> float:
    """The share of ref's in-set sample-waypoints inside the given per-waypoint boxes."""
    pts = ref.waypoints[ref.in_set][..., :ref.dims]
    inside = (pts >= boxes[None, ..., 0]) & (pts <= boxes[None, ..., 1])
    return float(np.mean(np.all(inside, axis=-1)))


def convergence(problem, model: str = "6dof", seeds=(0, 1), **kwargs) -> dict:
    """Two independent runs (seeds) of :func:`reference_set` compared by :func:`compare`."""
    a, b = (reference_set(problem, model, seed=s, **kwargs) for s in seeds)
    return compare(a, b)


def compare(a: ReferenceSet, b: ReferenceSet) -> dict:
    """Two runs' sets compared: per waypoint the bounding box of the in-set waypoints.

    Returns max_rel and median_rel (|h_a - h_b| / max(h_a, h_b) over waypoints and axes, h the box
    half-widths), covered_ab / covered_ba (the share of run a's in-set sample-waypoints inside run
    b's boxes, and the converse), both runs' in-set counts, seconds and c_min.
    """
    out = {"in_set": (int(a.in_set.sum()), int(b.in_set.sum())), "seconds": (a.seconds, b.seconds), "c_min": (a.c_min, b.c_min)}
    if not a.in_set.any() or not b.in_set.any():
        return {**out, "max_rel": float("nan"), "median_rel": float("nan"), "covered_ab": float("nan"), "covered_ba": float("nan")}
    box_a, box_b = set_boxes(a), set_boxes(b)
    half_a, half_b = 0.5 * (box_a[..., 1] - box_a[..., 0]), 0.5 * (box_b[..., 1] - box_b[..., 0])
    rel = np.abs(half_a - half_b) / np.maximum(np.maximum(half_a, half_b), 1e-12)
    return {**out, "max_rel": float(rel.max()), "median_rel": float(np.median(rel)), "covered_ab": box_coverage(a, box_b), "covered_ba": box_coverage(b, box_a)}


def pose_statistic(problem, model: str, rotation, translation, c_min: float, bias: float = 0.0, scale: float = 0.0, with_bias: bool = False,
                   with_scale: bool = False) -> tuple[float, float]:
    """(statistic, waypoint threshold) of one pose (e.g. the truth) relative to c_min."""
    space = _Space(problem, model, with_bias, with_scale)
    cost = space.cost(np.asarray(rotation, float), np.asarray(translation, float), bias, scale)
    return float(space.statistic(np.array(cost), c_min)), space.thresholds()


def pose_statistic_of_cost(problem, model: str, cost: float, c_min: float, with_bias: bool = False, with_scale: bool = False) -> float:
    """The statistic of a cost (0.5 sum w r^2, or 0.5 SSR) relative to c_min."""
    return float(_Space(problem, model, with_bias, with_scale).statistic(np.array(cost), c_min))


def waypoint_profile_statistics(problem, model: str, points, c_min: float, rotations) -> tuple[np.ndarray, float]:
    """(N,) the profile statistic of point x_k at waypoint k for every k, and the threshold.

    The exact waypoint-k region is {x : min over poses with R l_k + T = x of the statistic <=
    threshold}. With the waypoint pinned the translation follows from the rotation, T = x - R l_k
    (for the planar model T = (x - R l_k) in x, y and T_z = 0), so the profile is a minimum over
    the rotation alone (3 numbers for 6dof, the yaw for 4dof and planar). It is taken by scipy's
    least_squares from every rotation in ``rotations`` (e.g. the truth's: the true pose meets the
    constraint at the true waypoints, so the profile there is at most the true pose's statistic;
    and the estimate's): a local minimum, so the value returned is an upper bound on the exact
    profile, and ``statistic <= threshold`` proves x inside the exact region. No calibration.
    """
    from scipy.spatial.transform import Rotation

    space = _Space(problem, model, False, False)
    points = np.asarray(points, float)
    sqrt_w = np.sqrt(space.weights)
    out = np.empty(len(points))
    def pose(p, x, lk):
        rot = Rotation.from_rotvec(p).as_matrix() if model == "6dof" else _rz(p[0])
        trans = x - rot @ lk
        if model == "planar":
            trans = np.array([trans[0], trans[1], 0.0])
        return rot, trans

    for k, x in enumerate(points):
        lk = space.local[k]

        best = np.inf
        for rot0 in rotations:
            p0 = Rotation.from_matrix(rot0).as_rotvec() if model == "6dof" else np.array([np.arctan2(rot0[1, 0], rot0[0, 0])])
            fit = optimize.least_squares(lambda p, x=x, lk=lk: sqrt_w * space.residuals(*pose(p, x, lk)), p0, method="lm", xtol=1e-10, ftol=1e-10,
                                         max_nfev=400)
            best = min(best, space.cost(*pose(fit.x, x, lk)), space.cost(*pose(p0, x, lk)))
        out[k] = float(space.statistic(np.array(best), c_min))
    return out, space.thresholds()
