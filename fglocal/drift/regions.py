"""The INS drift chain's 95 % region per waypoint (``region_95``): profile likelihood-ratio walks.

The statistic is the rigid regions' (:mod:`fglocal.pipeline.regions`) for the chain: for waypoint
i's world position p_i (its translation t_i + c_w; horizontal for the planar model, q = 2, else
q = 3),

    stat_i(p) = 2 (min over the whole chain with p_i = p of cost  -  min cost)             (1)
    R_i = {p : stat_i(p) <= chi2_q(level)}, or q F(q, N - p_eff; level) with sigma estimated  (2)

(cost = the chain's gtsam error: range factors at the chain's sigma, between-factors, robust
losses when asked; p_eff = the leverage sum of the ranges, sum_k (1 + k)^2 u_k^T C_k u_k / sigma_k^2
(C_k row k's marginal position covariance, u_k its unit line of sight) plus the calibration
unknowns: the degrees of freedom the fit takes from the residuals).

Construction (:func:`drift_region`):

1. **Which waypoints.** K = min(``MAX_WAYPOINTS`` (12), max(``MIN_WAYPOINTS`` (4), ``BUDGET`` (252) //
   n_nl)) chain waypoints evenly spaced, the first and the last included (every waypoint of a chain
   of at most K), n_nl the waypoints one reduced chain keeps nonlinear (step 2): the work is about
   the same for every chain length.
2. **The reduced chain** of profiled waypoint i: a chain of at most ``FULL_CHAIN`` (60) waypoints is
   kept whole and nonlinear (n_nl = M: the profile is exactly (1)); a longer one keeps the factors
   touching waypoints i - W .. i + W (W = ``WINDOW``, 10; n_nl = 21) nonlinear, and every other
   factor is linearised at the chain's minimum and eliminated onto the variables it shares with
   them (the window's two neighbours, the range bias and scale: ``GaussianFactorGraph.marginal``),
   kept as ``LinearContainerFactor`` s. That is exact where the chain beyond the window is linear
   over the excursion. Measured (docs/field.md): on 120-300 s runs W = 10 and W = 30-60 give the
   same factors (1.043 / 1.047 at most); on a 40 s 4-DOF run at 5 m noise the whole-chain profile
   is needed (the frame's heading is then one global unknown, nonlinear in every range: coverage
   0.82 with W = 10, 0.94 whole), hence ``FULL_CHAIN``.
3. **Walks.** D directions u in the marginal-whitened plane (space) of p_i (q = 2: 8 at 45 deg;
   q = 3: the 6 axes and the 8 cube diagonals), the point p = p_hat + s L u (L L^T = C_i, the
   marginal covariance of p_i); each evaluation of (1) holds p_i by a prior of sigma
   ``PRIOR_REL`` x the smallest marginal sigma and re-optimises the reduced chain by LM
   (:func:`fglocal.pipeline.lm.optimize_lm` on the gtsam graph), started from the previous
   evaluation moved by the reduced chain's linear response to p_i (a Gauss-Newton solve per axis at
   the minimum: 2.0 LM iterations an evaluation instead of 3.8, the same factors). In the Gaussian
   limit stat = s^2 (sigma known), so the root of stat(s) = thr is found by the fixed point
   s <- s sqrt(thr / stat) from s = sqrt(thr), then regula falsi in sqrt(stat) once bracketed, at
   most ``ROOT_EVALS`` (4) evaluations a direction, to |sqrt(stat / thr) - 1| <= ``ROOT_TOL`` (the
   point is then moved radially to the root, s sqrt(thr / stat)); a walk still inside at
   s = ``S_MAX`` sqrt(thr) stops there (``capped``).
4. **Ellipsoids.** At a profiled waypoint, g_i = max(1, max_j m_j / thr), m_j the marginal
   Mahalanobis square of boundary point j: the Gaussian ellipsoid at the LR threshold, C_i thr,
   enlarged until it holds every boundary point (the rigid regions' Gaussian floor: never smaller
   than the marginal's). Between profiled waypoints a and b, g = max(g_a, g_b). Every range (the
   report's waypoints: each range's position on the chain) gets C_k thr g of its waypoint, C_k its
   marginal position covariance, centred at its position: one part per range.

The pose samples (``samples_*``) are the frame at the first waypoint (the result's pose) at the
chain's minimum and at every evaluation of waypoint 0's walks inside the threshold; there is no
pose region of a chain (``threshold_pose`` NaN, null in the JSON).

Bounds: at most K x D x ROOT_EVALS reduced-chain LMs (K D ROOT_EVALS <= 12 x 14 x 4) of at most
``LM_ITERATIONS`` iterations over n_nl waypoints, K n_nl <= 252 (4 x 60 for the shortest whole
chains); one linearisation of the whole chain, one elimination and q Gauss-Newton solves per
profiled waypoint. Deterministic (no random draw).
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import gtsam
import numpy as np

from fglocal.core.keys import waypoint_key
from fglocal.core.so3 import log_map
from fglocal.models import Model, Pose6
from fglocal.pipeline.lm import RefineSettings, optimize_lm
from fglocal.pipeline.regions import Region, thresholds

#: Waypoints each side of the profiled one kept nonlinear in its reduced chain ...
WINDOW = 10
#: ... and the whole chain when it has at most this many waypoints.
FULL_CHAIN = 60
#: Profiled waypoints: at most MAX_WAYPOINTS, at least MIN_WAYPOINTS, and no more than BUDGET
#: nonlinear waypoints summed over their reduced chains (every waypoint of a chain within that).
MAX_WAYPOINTS, MIN_WAYPOINTS, BUDGET = 12, 4, 252
#: Evaluations of (1) per direction, and the root's tolerance on sqrt(stat / thr).
ROOT_EVALS, ROOT_TOL = 4, 0.02
#: A walk stops at this many sqrt(thr) whitened units (the region is then ``capped``).
S_MAX = 4.0
#: The holding prior's sigma relative to the waypoint's smallest marginal sigma.
PRIOR_REL = 1e-4
#: Weight of the predictor's held position against the chain's whitened rows (a hard constraint in effect).
PREDICTOR_WEIGHT = 1e6
#: LM per evaluation: iteration cap, and the cost decrease at which it stops (stat to 2e-3, against thresholds of 6-8).
LM_ITERATIONS, LM_ABS_TOL = 20, 1e-3
#: A profiled waypoint whose enclosing factor exceeds this is not Gaussian (the rigid regions' 1.25).
GAUSSIAN_FACTOR = 1.25


@dataclasses.dataclass
class DriftRegion(Region):
    """A :class:`fglocal.pipeline.regions.Region` of a drift chain (one part, per-range ellipsoids),
    with the walks that built it.

    Attributes:
        profiled: (K,) chain waypoints profiled; ``profiled_time_s`` their times [s].
        factors: (K,) the enclosing factor g of each (>= 1; 1 in the Gaussian limit).
        boundary_m: (K, D, 3) the boundary points found (world m; planar: z = 0, the heights are given).
        boundary_stat: (K, D) statistic (1) at each (thr where the root was met).
        evaluations: reduced-chain LMs run.
        window: waypoints kept nonlinear in each reduced chain (step 2).
    """

    profiled: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
    profiled_time_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    factors: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    boundary_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0, 3)))
    boundary_stat: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))
    evaluations: int = 0
    window: int = 0

    def profiles(self) -> dict:
        """The report's ``region_95.profiles`` (docs/report.md)."""
        return {"waypoints": self.profiled, "t": self.profiled_time_s, "enclosing_factor": self.factors, "boundary_m": self.boundary_m,
                "boundary_statistic": self.boundary_stat, "evaluations": self.evaluations, "nonlinear_waypoints": self.window}


@dataclasses.dataclass(frozen=True)
class ChainView:
    """What the region needs of a solved chain (:mod:`fglocal.drift.chain` builds it)."""

    model: Model
    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    size: int
    attach: np.ndarray  # (N,) waypoint of each time-sorted row
    time_s: np.ndarray  # (M,) time of each waypoint
    world_centre: np.ndarray
    shift0: np.ndarray  # s(l_0): the frame at the first waypoint is T_0 = t_0 + c_w - R_0 s(l_0)
    calibration_keys: tuple
    per_waypoint: list  # model-parameter marginal covariance of each waypoint
    row_covariance: np.ndarray  # (N, 3, 3) marginal position covariance of each time-sorted row
    row_world: np.ndarray  # (N, 3) each time-sorted row's position
    num_calibration: int
    unit_los: np.ndarray  # (N, 3) line of sight of each row to its reference
    sigma_rows: np.ndarray  # (N,) range sigma of each row
    bias: float
    scale: float
    inverse: np.ndarray  # (N,) the time-sorted row of each input row


def directions(q: int) -> np.ndarray:
    """(D, q) unit directions: q = 2, eight at 45 deg; q = 3, the 6 axes and the 8 cube diagonals."""
    if q == 2:
        angles = np.arange(8) * np.pi / 4
        return np.c_[np.cos(angles), np.sin(angles)]
    axes = np.vstack([np.eye(3), -np.eye(3)])
    diagonals = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) / np.sqrt(3.0)
    return np.vstack([axes, diagonals])


def nonlinear_size(size: int) -> int:
    """Waypoints kept nonlinear in one reduced chain (step 2)."""
    return size if size <= FULL_CHAIN else 2 * WINDOW + 1


def profiled_waypoints(size: int) -> np.ndarray:
    """Step 1: ``limit`` = min(MAX_WAYPOINTS, max(MIN_WAYPOINTS, BUDGET // nonlinear size)) waypoints
    evenly spaced, first and last included (every waypoint when there are no more)."""
    limit = min(MAX_WAYPOINTS, max(MIN_WAYPOINTS, BUDGET // nonlinear_size(size)))
    if size <= limit:
        return np.arange(size)
    return np.unique(np.linspace(0, size - 1, limit).round().astype(int))


def position_covariance(model: Model, rotation: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(3, 3) world covariance of a waypoint's translation: B_t C B_t^T (B_t the model's translation rows)."""
    b_t = model.basis(rotation)[3:]
    return b_t @ covariance @ b_t.T


def enclosing_factors(profiled: np.ndarray, factors: np.ndarray, size: int) -> np.ndarray:
    """(size,) g of every waypoint: a profiled one's own, between two profiled ones the larger (step 4)."""
    right = np.clip(np.searchsorted(profiled, np.arange(size)), 0, len(profiled) - 1)
    left = np.clip(np.searchsorted(profiled, np.arange(size), side="right") - 1, 0, len(profiled) - 1)
    return np.maximum(factors[left], factors[right])


def p_effective(view: ChainView) -> float:
    """sum_k (1 + k)^2 u_k^T C_k u_k / sigma_k^2 + the calibration unknowns: the fit's degrees of freedom (2)."""
    leverage = np.einsum("ni,nij,nj->n", view.unit_los, view.row_covariance, view.unit_los) * (1.0 + view.scale) ** 2 / view.sigma_rows**2
    return float(np.sum(leverage)) + view.num_calibration


def _holding_factor(model: Model, key: int, target: np.ndarray, sigma: float):
    """A prior of ``sigma`` [m] on the waypoint's translation (q components) at ``target``."""
    q = len(target)
    noise = gtsam.noiseModel.Isotropic.Sigma(q, sigma)
    if isinstance(model, Pose6):
        return gtsam.PoseTranslationPrior3D(key, gtsam.Point3(*target), noise)
    dof = model.dof
    jacobian = np.zeros((q, dof))
    jacobian[:, 1:1 + q] = np.eye(q)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        if jacobians is not None:
            jacobians[0] = jacobian
        return values.atVector(key)[1:1 + q] - target

    return gtsam.CustomFactor(noise, [key], error)


class ReducedChain:
    """The chain reduced to one profiled waypoint's window (step 2), and statistic (1) on it."""

    def __init__(self, view: ChainView, linear: gtsam.GaussianFactorGraph, factor_keys: list, index: int, window: int | None = None):
        self.view, self.index = view, index
        window = (view.size if view.size <= FULL_CHAIN else WINDOW) if window is None else window  # step 2
        inside_keys = {waypoint_key(j) for j in range(max(index - window, 0), min(index + window + 1, view.size))}
        inside = [k for k, keys in enumerate(factor_keys) if keys & inside_keys]
        outside = [k for k, keys in enumerate(factor_keys) if not keys & inside_keys]
        self.graph = gtsam.NonlinearFactorGraph()
        for k in inside:
            self.graph.add(view.graph.at(k))
        shared = set().union(*(factor_keys[k] for k in inside)) - inside_keys
        if outside:
            self._add_outside(linear, outside, factor_keys, shared)
        self.values = gtsam.Values()
        poses = isinstance(view.model, Pose6)
        for key in sorted(inside_keys | shared):
            is_waypoint = key not in view.calibration_keys
            self.values.insert(key, view.values.atPose3(key) if poses and is_waypoint else view.values.atVector(key))
        self.base = self.graph.error(self.values)
        self.key = waypoint_key(index)
        self.response = self._response()

    def _response(self) -> dict:
        """{key: (dim, q)}: the Gauss-Newton step of the reduced chain at its minimum per unit move of p_i
        along each axis (the linearised profile, the predictor that warm-starts every evaluation)."""
        model, q = self.view.model, self.view.model.waypoint_dims
        linear = self.graph.linearize(self.values)
        rows = model.basis(model.from_values(self.values, self.key)[0])[3:][:q]  # d p_i / d (the variable's tangent)
        steps = []
        for j in range(q):
            held = linear.clone()
            held.add(gtsam.JacobianFactor(self.key, rows * PREDICTOR_WEIGHT, np.eye(q)[j] * PREDICTOR_WEIGHT, gtsam.noiseModel.Unit.Create(q)))
            steps.append(held.optimize())
        return {key: np.stack([step.at(key) for step in steps], axis=1) for key in self.values.keys()}

    def predicted(self, start: gtsam.Values, target: np.ndarray) -> gtsam.Values:
        """``start`` moved by the linear response to p_i going from its position there to ``target``."""
        move = np.asarray(target, dtype=float) - self.position(start)[:len(target)]
        delta = gtsam.VectorValues()
        for key, matrix in self.response.items():
            delta.insert(key, matrix @ move)
        return start.retract(delta)

    def _add_outside(self, linear, outside: list, factor_keys: list, shared: set) -> None:
        part = gtsam.GaussianFactorGraph()
        for k in outside:
            part.push_back(linear.at(k))
        touching = sorted(shared & set().union(*(factor_keys[k] for k in outside)))
        if not touching:
            return
        marginal = part.marginal(gtsam.KeyVector(touching))
        for k in range(marginal.size()):
            factor = marginal.at(k)
            if factor is not None:
                self.graph.add(gtsam.LinearContainerFactor(factor, self.view.values))

    def position(self, values: gtsam.Values) -> np.ndarray:
        return np.asarray(self.view.model.from_values(values, self.key)[1], dtype=float)

    def statistic(self, target: np.ndarray, sigma: float, start: gtsam.Values) -> tuple[float, np.ndarray, gtsam.Values]:
        """(stat (1), the position held, the re-optimised values) at p_i = ``target`` (chain coordinates, q components)."""
        held = gtsam.NonlinearFactorGraph(self.graph)
        holding = _holding_factor(self.view.model, self.key, target, sigma)
        held.add(holding)
        outcome = optimize_lm(held, self.predicted(start, target), RefineSettings(max_iterations=LM_ITERATIONS, relative_error_tol=0.0, absolute_error_tol=LM_ABS_TOL))
        cost = outcome.final_cost - holding.error(outcome.values)  # the chain's own cost: the held graph's without the prior
        return 2.0 * (cost - self.base), self.position(outcome.values), outcome.values


@dataclasses.dataclass
class _Walk:
    """One direction's evaluations of (1): (s, stat, position) with the centre (0, 0, p_hat) first."""

    points: list
    capped: bool = False
    converged: bool = False  # the last evaluation is the root within ROOT_TOL

    def boundary(self, thr: float) -> tuple[np.ndarray, float]:
        """The crossing stat = thr, interpolated linearly in sqrt(stat) between the farthest point
        inside and the nearest one outside beyond it (none outside: the farthest inside, ``capped``)."""
        if self.converged:  # within ROOT_TOL: moved radially by sqrt(thr / stat), the root where stat grows as s^2
            centre, (_, stat, point) = self.points[0][2], self.points[-1]
            return centre + (point - centre) * np.sqrt(thr / max(stat, 1e-300)), thr
        ordered = sorted(self.points, key=lambda p: p[0])
        inside = max((p for p in ordered if p[1] <= thr), key=lambda p: p[0])
        beyond = [p for p in ordered if p[0] > inside[0] and p[1] > thr]
        if not beyond:
            self.capped = True
            return inside[2], inside[1]
        out = beyond[0]
        root_in, root_out = np.sqrt(max(inside[1], 0.0)), np.sqrt(out[1])
        f = (np.sqrt(thr) - root_in) / max(root_out - root_in, 1e-300)
        return inside[2] + f * (out[2] - inside[2]), thr


def _next_s(walk: _Walk, thr: float) -> float:
    """Step 3: the fixed point s sqrt(thr / stat) until bracketed, then regula falsi in sqrt(stat)."""
    s, stat, _ = walk.points[-1]
    inside = max((p for p in walk.points if p[1] <= thr), key=lambda p: p[0])
    beyond = [p for p in walk.points if p[0] > inside[0] and p[1] > thr]
    if not beyond:
        return min(s * min(np.sqrt(thr / max(stat, 1e-12 * thr)), 2.0), S_MAX * np.sqrt(thr))
    out = min(beyond, key=lambda p: p[0])
    root_in, root_out = np.sqrt(max(inside[1], 0.0)), np.sqrt(out[1])
    return inside[0] + (np.sqrt(thr) - root_in) * (out[0] - inside[0]) / max(root_out - root_in, 1e-300)


def _walk(reduced: ReducedChain, centre: np.ndarray, chol: np.ndarray, u: np.ndarray, thr: float, hold: float,
          start: gtsam.Values, samples: list | None) -> _Walk:
    """The root of stat(p_hat + s L u) = thr (step 3), at most ROOT_EVALS evaluations."""
    walk = _Walk([(0.0, 0.0, centre)])
    s, values = np.sqrt(thr), start
    for _ in range(ROOT_EVALS):
        stat, position, values = reduced.statistic(centre[:len(u)] + s * (chol @ u), hold, values)
        walk.points.append((s, stat, position))
        if samples is not None and stat <= thr:
            samples.append((values, stat))
        if abs(np.sqrt(max(stat, 0.0) / thr) - 1.0) <= ROOT_TOL:
            walk.converged = True
            break
        if stat <= thr and s >= S_MAX * np.sqrt(thr) * (1 - 1e-12):
            walk.capped = True
            break
        s = _next_s(walk, thr)
    return walk


def _profile(view: ChainView, linear, factor_keys: list, index: int, thr: float, samples: list | None):
    """Waypoint ``index``: (g, boundary points (D, 3) in chain coordinates, their stat (D,), capped, evaluations)."""
    model, q = view.model, view.model.waypoint_dims
    reduced = ReducedChain(view, linear, factor_keys, index)
    rotation, _ = model.from_values(view.values, reduced.key)
    cov = position_covariance(model, rotation, view.per_waypoint[index])[:q, :q]
    chol = np.linalg.cholesky(cov + 1e-18 * np.trace(cov) * np.eye(q))
    hold = PRIOR_REL * float(np.sqrt(max(np.linalg.eigvalsh(cov)[0], 1e-300)))
    centre = reduced.position(view.values)
    walks = [_walk(reduced, centre, chol, u, thr, hold, reduced.values, samples) for u in directions(q)]
    found = [w.boundary(thr) for w in walks]
    points = np.array([p for p, _ in found])
    dev = points[:, :q] - centre[:q]
    mahalanobis = np.einsum("di,ij,dj->d", dev, np.linalg.inv(cov), dev)  # step 4: m_j
    factor = max(1.0, float(mahalanobis.max()) / thr)
    return factor, points, np.array([st for _, st in found]), any(w.capped for w in walks), sum(len(w.points) - 1 for w in walks)


def drift_region(view: ChainView, level: float, sigma_estimated: bool) -> DriftRegion:
    """The chain's region (module docstring): per range a Gaussian ellipsoid at the LR threshold
    enlarged by its waypoint's enclosing factor g, one part."""
    started = time.perf_counter()
    model, q, n = view.model, view.model.waypoint_dims, len(view.attach)
    dof = int(round(min(max(p_effective(view), model.dof), n - 1)))
    _, thr, _ = thresholds(n, dof, q, level, sigma_estimated, 1.0)  # (2): chi2_q, or q F(q, N - p_eff)
    linear = view.graph.linearize(view.values)
    factor_keys = [set(view.graph.at(k).keys()) for k in range(view.graph.size())]
    profiled = profiled_waypoints(view.size)
    samples: list = []
    results = [_profile(view, linear, factor_keys, int(i), thr, samples if i == 0 else None) for i in profiled]
    factors = np.array([r[0] for r in results])
    boundary = np.array([r[1] for r in results]) + view.world_centre
    capped = any(r[3] for r in results)
    g = enclosing_factors(profiled, factors, view.size)[view.attach]  # per time-sorted row
    gaussian = view.row_covariance * thr
    shapes = (gaussian * g[:, None, None])[view.inverse]
    rot_s, t_s, stat_s = _frames(view, [(view.values, 0.0)] + samples)
    rot0, t0 = rot_s[0], t_s[0]
    notes = [f"{len(profiled)} of {view.size} chain waypoints profiled ({'all' if len(profiled) == view.size else 'evenly spaced'}), "
             f"{nonlinear_size(view.size)} kept nonlinear about each; threshold at {dof} degrees of freedom of the fit (p_eff)"]
    return DriftRegion(
        method="drift_profile", level=level, threshold_pose=float("nan"), threshold_waypoint=thr, sigma_estimated=sigma_estimated,
        minima=[{"rot": rot0, "t": t0, "bias_m": view.bias, "scale": view.scale, "stat": 0.0}],
        samples_rotvec=log_map(np.array(rot_s)), samples_t=np.array(t_s), samples_stat=np.array(stat_s), samples_minimum=np.zeros(len(stat_s), int),
        waypoint_centres=view.row_world[view.inverse][None], waypoint_shapes=shapes[None], gaussian_shapes=gaussian[view.inverse],
        gaussian_consistent=bool(factors.max() <= GAUSSIAN_FACTOR and not capped), capped=capped, seconds=time.perf_counter() - started,
        notes=notes, waypoint_dims=q, profiled=profiled, profiled_time_s=view.time_s[profiled], factors=factors, boundary_m=boundary,
        boundary_stat=np.array([r[2] for r in results]), evaluations=int(sum(r[4] for r in results)), window=nonlinear_size(view.size),
    )


def _frames(view: ChainView, evaluated: list) -> tuple[list, list, list]:
    """The frame at the first waypoint, T_0 = t_0 + c_w - R_0 s(l_0), of each (values, stat): the pose samples."""
    rotations, translations, stats = [], [], []
    for values, stat in evaluated:
        rot, t = view.model.from_values(values, waypoint_key(0))
        rotations.append(rot)
        translations.append(np.asarray(t, float) + view.world_centre - rot @ view.shift0)
        stats.append(float(stat))
    return rotations, translations, stats
