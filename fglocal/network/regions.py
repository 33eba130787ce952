"""The 95 % likelihood-ratio region (``region_95``) of each network agent, per pose and per waypoint.

The statistic is the joint graph's: for agent i at pose x_i,

    stat(x_i) = min over the other poses of  sum w r^2 (x_i, others)  -  its global minimum,

the profile of the joint likelihood in x_i (w = 1/sigma^2; with sigma estimated, the pooled
sigma of the whole graph, and the F form of the threshold on its M - dof K degrees of freedom).
x_i and the others are poses of the network's model (:mod:`fglocal.models`): the re-optimisation
steps in the model's parameters (the full row [l x R^T u, u] in (omega, dt) times the model's
basis B(R), then ``Model.retract``; for 6 DOF the (omega, dt) chart itself), and a waypoint's
region has the model's ``waypoint_dims`` (2 for the planar model, whose heights are given).
Two constructions, by what the agent's ranges reach:

* **star agent** (every range it has in the graph goes to the reference): its poses appear in no
  factor with another agent's, so the joint cost is its own plus terms it does not change, and
  the profile is its own cost. Its region is *exactly* the single-agent region
  (:func:`fglocal.pipeline.regions.compute_region`) of its own ranges, explored from its joint
  minimum (and the alternatives its initialization found).
* **linked agent** (ranges to other agents): the profile is evaluated as defined. The agents
  linked to it (breadth-first through links, at most :data:`MAX_PROFILE_AGENTS`; agents further
  out stay at the joint estimate) are re-optimised by a batched Gauss-Newton with agent i held,
  over every range touching i or them. The poses at which it is evaluated are the samples of the
  single-agent exploration of i's *effective* problem (its ranges to the reference and to the
  neighbours' world points at the joint estimate) with every sigma inflated by
  sqrt(lambda_max(C_i H_i)) x :data:`CANDIDATE_MARGIN` (H_i that problem's Fisher information,
  C_i the joint marginal covariance), so that, to first order, the explored set contains the joint
  region (holding the neighbours fixed makes the effective problem *more* certain than the joint
  graph, never less). Samples with stat above the waypoint threshold are dropped. Per waypoint
  and explored minimum one ellipsoid: the joint marginal's Gaussian ellipsoid at the threshold
  (the linearised profile region, exact for a linear model), enlarged to enclose the waypoint
  under every kept sample. ``scripts/bench_network_regions.py`` measures the coverage
  (docs/networks.md).

No region is computed when GPS / INS position noise is modelled (the points are variables; the
exploration knows fixed points only), for a linked agent without a joint marginal, nor with sigma
estimated from an exact fit (below the physical floor of :mod:`fglocal.core.problem`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import gtsam
import numpy as np
from scipy import special

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.problem import MIN_RELATIVE_SIGMA, MIN_UNIQUE_MEASUREMENTS, RangeProblem
from fglocal.core.so3 import exp_map, log_map
from fglocal.models import Model, Pose6, get_model
from fglocal.network.problem import NetworkProblem
from fglocal.pipeline.regions import Region, RegionSettings, compute_region
from fglocal.pipeline.uncertainty import point_covariances_world

#: The default pose model of network agents (6-DOF world_T_local, 3-D waypoints).
NETWORK_MODEL = "6dof"
#: Dimension of a waypoint's profile region for that model (the F form's numerator degrees of freedom).
WAYPOINT_DIMS = 3
#: At most this many linked agents are re-optimised with the agent held (nearest through links
#: first); the others stay at the joint estimate (exact for a chain ref-A-B).
MAX_PROFILE_AGENTS = 8
#: Gauss-Newton iterations of the neighbours' re-optimisation at each explored pose (Levenberg
#: damping per candidate; measured on the mixed family at sigma 20 m: 8 iterations covered 88 %
#: of agent A's true waypoints, 30 covered 91 %).
PROFILE_ITERATIONS = 30
#: The re-optimisation stops early once no candidate's cost falls by more than this (relative).
PROFILE_REL_TOL = 1e-10
#: Initial Levenberg damping of that re-optimisation, relative to the Hessian's diagonal.
PROFILE_DAMPING = 1e-6
#: The candidate explorations' sigmas are the propagated ones times this (and more, see
#: ``candidate_factors``), so that their regions reach beyond the joint one's boundary.
CANDIDATE_MARGIN = 1.5
#: Candidate explorations: consecutive sigma factors differ by at most this ratio ...
CANDIDATE_RUNG_RATIO = 2.0
#: ... and there are at most this many (each costs one single-agent region exploration).
MAX_CANDIDATE_RUNGS = 4
#: An explored pose whose joint cost is below the joint estimate's by more than this (relative)
#: means the joint LM stopped short: noted.
LOWER_COST_TOL = 1e-6
#: Samples with a joint statistic up to this many thresholds are moved back onto the boundary ...
BOUNDARY_MAX_STAT = 4.0
#: ... in this many rescalings delta -> delta sqrt(thr / stat).
BOUNDARY_STEPS = 2
#: A waypoint ellipsoid enlarged by more than this factor over the marginal's Gaussian one makes
#: the region non-Gaussian (as the single-agent region's test).
GAUSSIAN_ENLARGEMENT_TOL = 1.25


def f_threshold_scale(level: float, dof: int, q: int = WAYPOINT_DIMS) -> float:
    """q F(q, dof; level) / chi2_q(level): the factor that turns a chi-square threshold into the F
    form when sigma is estimated from ``dof`` residual degrees of freedom of the whole graph."""
    return float(q * special.fdtri(q, dof, level) / special.chdtri(q, 1.0 - level))


def is_star(problem: NetworkProblem, rows_used: np.ndarray) -> bool:
    """Do the agent's rows all go to the reference (no link to another agent)?"""
    return bool(np.all(problem.is_reference_row[rows_used]))


def linked_agents(problem: NetworkProblem, agent: int, used: np.ndarray, localized: set[int], limit: int = MAX_PROFILE_AGENTS) -> list[int]:
    """The localized agents reachable from ``agent`` through used link rows (not through the
    reference), nearest first, at most ``limit``."""
    links = np.flatnonzero(~problem.is_reference_row & used)
    a, b = problem.a_index[links], problem.b_index[links]
    order: list[int] = []
    frontier, seen = [agent], {agent}
    while frontier and len(order) < limit:
        nxt = []
        for n in frontier:
            others = np.concatenate([b[a == n], a[b == n]])
            for j in dict.fromkeys(others.tolist()):
                if j not in seen and j in localized and len(order) < limit:
                    seen.add(j)
                    order.append(j)
                    nxt.append(j)
        frontier = nxt
    return order


class JointProfile:
    """stat(x_i) of the docstring at many poses of agent i at once: the linked agents re-optimised
    (batched Gauss-Newton with Levenberg damping) with i held, every range touching i or them."""

    def __init__(self, problem: NetworkProblem, agent: int, poses, used: np.ndarray, sigma_m: np.ndarray, model: str | Model = NETWORK_MODEL):
        self.model = get_model(model)
        self.dof = self.model.dof
        self.others = linked_agents(problem, agent, used, set(poses))
        moving = {agent, *self.others}
        rows = np.flatnonzero(used & (np.isin(problem.a_index, list(moving)) | np.isin(problem.b_index, list(moving))))
        self.sqrt_w = 1.0 / sigma_m[rows]
        self.range_m = problem.range_m[rows]
        slot = {j: s for s, j in enumerate(self.others)}
        self.ends = []
        for index, points in ((problem.a_index[rows], problem.a_point_m[rows]), (problem.b_index[rows], problem.b_point_m[rows])):
            # kind: -2 the agent, s >= 0 the s-th re-optimised agent, -1 a fixed world point
            kind = np.array([-2 if n == agent else slot.get(int(n), -1) for n in index], dtype=int)
            fixed = points.copy()
            for n in np.unique(index[kind == -1]):
                if n >= 0:
                    sel = (index == n) & (kind == -1)
                    rot, trans = poses[int(n)]
                    fixed[sel] = points[sel] @ rot.T + trans
            self.ends.append((kind, points, fixed))
        self.rot_i0, self.t_i0 = np.asarray(poses[agent][0], dtype=float), np.asarray(poses[agent][1], dtype=float)
        self.rot0 = np.array([poses[j][0] for j in self.others]).reshape(-1, 3, 3)
        self.t0 = np.array([poses[j][1] for j in self.others]).reshape(-1, 3)

    def _world(self, kind, local, fixed, rot_i, t_i, rot_o, t_o):
        out = np.broadcast_to(fixed, (len(rot_i),) + fixed.shape).copy()
        sel = kind == -2
        out[:, sel] = np.matmul(local[sel], rot_i.transpose(0, 2, 1)) + t_i[:, None]
        for s in range(len(self.others)):
            sel = kind == s
            if sel.any():
                out[:, sel] = np.matmul(local[sel], rot_o[:, s].transpose(0, 2, 1)) + t_o[:, s, None]
        return out

    def _residuals(self, rot_i, t_i, rot_o, t_o, jacobian: bool):
        (ka, la, fa), (kb, lb, fb) = self.ends
        pa = self._world(ka, la, fa, rot_i, t_i, rot_o, t_o)
        pb = self._world(kb, lb, fb, rot_i, t_i, rot_o, t_o)
        diff = pa - pb
        dist = np.linalg.norm(diff, axis=2)
        r = (dist - self.range_m) * self.sqrt_w
        if not jacobian:
            return r, None
        u = diff / np.maximum(dist, 1e-12)[..., None]
        d = self.dof
        jac = np.zeros(r.shape + (d * len(self.others),))
        for kind, local, sign in ((ka, la, 1.0), (kb, lb, -1.0)):
            for s in range(len(self.others)):
                sel = np.flatnonzero(kind == s)
                if not len(sel):
                    continue
                ru = np.matmul(u[:, sel], rot_o[:, s])  # R^T u
                # d r / d (omega (R Exp(omega)), dt): the full row; the model's columns are it times B(R)
                full = sign * np.concatenate([np.cross(local[sel], ru), u[:, sel]], axis=-1)
                jac[:, sel, d * s:d * s + d] += full if isinstance(self.model, Pose6) else np.matmul(full, self.model.basis(rot_o[:, s]))
        return r, jac * self.sqrt_w[:, None]

    def _step(self, rot_o, t_o, step):
        """The others moved by ``step`` (B, K, dof): (omega, dt) for 6 DOF, else ``Model.retract``."""
        if isinstance(self.model, Pose6):
            return rot_o @ exp_map(step[..., :3]), t_o + step[..., 3:]
        rot_n, t_n = self.model.retract(rot_o.reshape(-1, 3, 3), t_o.reshape(-1, 3), step.reshape(-1, self.dof))
        return rot_n.reshape(rot_o.shape), t_n.reshape(t_o.shape)

    def ssr(self, rot_i: np.ndarray, t_i: np.ndarray) -> np.ndarray:
        """(B,) min over the linked agents of sum w r^2, agent i held at each (rot_i (B, 3, 3), t_i (B, 3)):
        the better of two Gauss-Newton runs, from the joint estimate and from the linked agents
        carried along with agent i (their poses relative to it held), since far from the estimate
        either may be in the other's basin."""
        count = len(rot_i)
        rot_o = np.broadcast_to(self.rot0, (count,) + self.rot0.shape)
        t_o = np.broadcast_to(self.t0, (count,) + self.t0.shape)
        best = self._descend(rot_i, t_i, rot_o.copy(), t_o.copy())
        if not self.others:
            return best
        carry = np.einsum("bij,kj->bik", rot_i, self.rot_i0.T)  # R_i' R_i^T
        rot_c = np.einsum("bij,sjk->bsik", carry, rot_o[0])
        t_c = np.einsum("bij,sj->bsi", carry, t_o[0] - self.t_i0) + t_i[:, None]
        return np.minimum(best, self._descend(rot_i, t_i, rot_c, t_c))

    def _descend(self, rot_i, t_i, rot_o, t_o) -> np.ndarray:
        count = len(rot_i)
        r, _ = self._residuals(rot_i, t_i, rot_o, t_o, False)
        cost = np.sum(r**2, axis=1)
        if not self.others:
            return cost
        damping = np.full(count, PROFILE_DAMPING)
        dim = self.dof * len(self.others)
        for _ in range(PROFILE_ITERATIONS):
            r, jac = self._residuals(rot_i, t_i, rot_o, t_o, True)
            hess = np.matmul(jac.transpose(0, 2, 1), jac)
            grad = np.matmul(jac.transpose(0, 2, 1), r[..., None])[..., 0]
            diag = np.einsum("bii->bi", hess)
            lhs = hess + (damping[:, None] * np.maximum(diag, 1e-12))[:, :, None] * np.eye(dim)
            step = -np.linalg.solve(lhs, grad[..., None])[..., 0].reshape(count, -1, self.dof)
            rot_n, t_n = self._step(rot_o, t_o, step)
            r_n, _ = self._residuals(rot_i, t_i, rot_n, t_n, False)
            cost_n = np.sum(r_n**2, axis=1)
            better = cost_n < cost
            gain = np.max(np.where(better, (cost - cost_n) / np.maximum(cost, 1e-300), 0.0))
            rot_o[better], t_o[better], cost[better] = rot_n[better], t_n[better], cost_n[better]
            damping = np.where(better, damping * 0.1, damping * 10.0)
            if gain < PROFILE_REL_TOL:
                break  # every candidate converged
        return cost


def _information(problem: RangeProblem, sigma_m: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(6, 6) J^T W J of ``problem``'s ranges in gtsam's right tangent [omega, v] of world_T_local
    (p = R l + T, dp/dxi = R [-[l]_x, I]): the covariance's coordinates."""
    diff, dist = measurement.range_geometry(rot, trans, problem.ref_position_m, problem.local_position_m)
    jac = measurement.pose3_rows(rot, problem.local_position_m, measurement.unit_vectors(diff, dist)) / sigma_m[:, None]
    return jac.T @ jac


def propagated_sigmas(problem: NetworkProblem, agent: int, poses, covariances, rows: np.ndarray, sigma_m: np.ndarray) -> np.ndarray:
    """(len(rows),) each range's sigma with its far end's joint marginal propagated into it, to first
    order: sigma_eff^2 = sigma^2 + u^T C_x u, u the unit vector from the agent's point to the far
    end's, C_x that end's world covariance (zero for the reference; a neighbour without a
    marginal counts as exact). The correlations between rows sharing a neighbour are ignored."""
    out = np.asarray(sigma_m[rows], dtype=float) ** 2
    rot, trans = poses[agent]
    for row_j, row in enumerate(rows):
        if problem.is_reference_row[row]:
            continue
        at_a = problem.a_index[row] == agent
        other = int(problem.b_index[row] if at_a else problem.a_index[row])
        if other not in covariances:
            continue
        own_local, far_local = (problem.a_point_m[row], problem.b_point_m[row]) if at_a else (problem.b_point_m[row], problem.a_point_m[row])
        rot_n, t_n = poses[other]
        far = rot_n @ far_local + t_n
        u = far - (rot @ own_local + trans)
        u /= np.linalg.norm(u)
        c_x = point_covariances_world(gtsam.Pose3(gtsam.Rot3(rot_n), t_n), far_local[None], covariances[other])[0]
        out[row_j] += float(u @ c_x @ u)
    return np.sqrt(out)


def candidate_factors(own: RangeProblem, sigma_eff: np.ndarray, covariance: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """The sigma factors of the candidate explorations: CANDIDATE_MARGIN times a geometric ladder
    from 1 to sqrt(lambda_max(C H)) in steps of at most CANDIDATE_RUNG_RATIO (at most
    MAX_CANDIDATE_RUNGS rungs), H the information of ``own`` with the propagated sigmas: the
    last rung's linearised region contains the joint marginal's in every direction, the first
    matches it where the propagation is right, so some rung samples every direction at its scale."""
    lam = float(np.max(np.real(np.linalg.eigvals(covariance @ _information(own, sigma_eff, rot, trans)))))
    top = float(np.sqrt(max(lam, 1.0)))
    rungs = min(MAX_CANDIDATE_RUNGS, 1 + int(np.ceil(np.log(top) / np.log(CANDIDATE_RUNG_RATIO) - 1e-9)))
    return CANDIDATE_MARGIN * top ** (np.arange(rungs) / max(rungs - 1, 1))


def agent_region(problem: NetworkProblem, agent: int, poses, used: np.ndarray, rows_used: np.ndarray, covariances: Mapping[int, np.ndarray],
                 pooled_sigma_m: float | None, residual_dof: int, settings: RegionSettings, own: RangeProblem, seeds,
                 neighbour_regions: Mapping[int, Region] | None = None, model: str | Model = NETWORK_MODEL,
                 calibration: RangeCalibration = RangeCalibration()) -> Region | None:
    """Agent ``agent``'s region (module docstring), or None when none can be computed.

    Args:
        poses: every localized agent's (R, t) at the joint estimate.
        used: rows of the joint graph; rows_used: the agent's, in its report's order.
        covariances: the joint marginals (6x6, gtsam's right tangent) of the agents that have one.
        pooled_sigma_m: the graph's estimated sigma when the problem gives none (else ignored).
        residual_dof: M - dof K of the joint graph (the F form's denominator with sigma estimated).
        own: its effective problem (ranges to the reference and to the localized neighbours).
        seeds: minima to explore from, the joint estimate first.
        neighbour_regions: the regions already computed of other agents (index -> Region): a linked
            agent's samples carried along with the relative pose held are candidates too.
        model: the network's pose model.
        calibration: the radio calibration estimated; a star agent's region profiles it out (its seeds
            carry ``bias_m`` and ``scale``); a linked agent's joint profile has none (None then).
    """
    model = get_model(model)
    if problem.models_position_noise:
        return None
    if problem.sigma_m is None:
        if pooled_sigma_m is None or residual_dof <= 0 or pooled_sigma_m < MIN_RELATIVE_SIGMA * float(np.mean(own.range_m)):
            return None  # no residual degrees of freedom, or an exact fit: no F threshold, no scale to explore
        own = dataclasses.replace(own, sigma_m=np.full(own.num_measurements, pooled_sigma_m))
        settings = dataclasses.replace(settings, threshold_scale=settings.threshold_scale
                                       * f_threshold_scale(settings.level, residual_dof, model.waypoint_dims))
        sigma_rows = np.full(problem.num_ranges, pooled_sigma_m)
    else:
        sigma_rows = problem.sigma_m
    if is_star(problem, rows_used):
        return compute_region(own, model, seeds, settings, with_bias=calibration)
    if calibration:
        return None
    if agent not in covariances:
        return None
    sigma_eff = propagated_sigmas(problem, agent, poses, covariances, rows_used, sigma_rows)
    return _linked_region(problem, agent, poses, used, rows_used, covariances[agent], sigma_rows, sigma_eff, settings, own, seeds, model,
                          neighbour_regions or {})


def _towards_boundary(profile: JointProfile, ssr_min: float, thr: float, rot_c, t_c, rot_s, t_s, stat_s):
    """Samples beyond the threshold moved back towards their minimum (R_c, t_c) onto the joint
    profile's boundary: delta -> delta sqrt(thr / stat) in the tangent (omega, t) about the minimum,
    BOUNDARY_STEPS times (exact where the profile is quadratic along the ray), so that the region
    reaches the boundary between the discrete samples of the walks and not only the last sample inside."""
    rot_s, t_s, stat_s = rot_s.copy(), t_s.copy(), stat_s.copy()
    outside = np.flatnonzero((stat_s > thr) & (stat_s <= BOUNDARY_MAX_STAT * thr))
    if not len(outside):
        return rot_s, t_s, stat_s
    omega = log_map(np.einsum("bji,bjk->bik", rot_c[outside], rot_s[outside]))  # R_c^T R_s
    shift = t_s[outside] - t_c[outside]
    scale = np.ones(len(outside))
    stat = stat_s[outside]
    for _ in range(BOUNDARY_STEPS):
        move = stat > thr
        scale[move] *= np.sqrt(thr / stat[move])
        rot_b = rot_c[outside] @ exp_map(omega * scale[:, None])
        t_b = t_c[outside] + shift * scale[:, None]
        stat = profile.ssr(rot_b, t_b) - ssr_min
    rot_s[outside], t_s[outside], stat_s[outside] = rot_b, t_b, stat
    return rot_s, t_s, stat_s


def _inverse(shapes: np.ndarray, dims: int) -> np.ndarray:
    """S^-1 of waypoint ellipsoids; the pseudo-inverse for flat ones (``dims`` 2: the planar
    model's heights are given, as :class:`fglocal.pipeline.regions.Region` inverts them)."""
    return np.linalg.inv(shapes) if dims == 3 else np.linalg.pinv(shapes, rcond=1e-6, hermitian=True)


def _inside(points: np.ndarray, centres: np.ndarray, shapes: np.ndarray, dims: int = WAYPOINT_DIMS) -> bool:
    """Is every point inside its ellipsoid {x : (x - c)^T S^-1 (x - c) <= 1}?"""
    d = points - centres
    return bool(np.all(np.einsum("ni,nij,nj->n", d, _inverse(shapes, dims), d) <= 1.0))


def _linked_region(problem, agent, poses, used, rows_used, covariance, sigma_rows, sigma_eff, settings, own, seeds, model, neighbour_regions,
                   ssr_min: float | None = None, better=None, restart: bool = True) -> Region:
    """The profile construction of the module docstring for an agent with links. A pose of lower
    joint cost than the estimate's met on the way restarts it once with that cost as the minimum
    (``ssr_min``) and that pose (``better``) as a part."""
    start = time.perf_counter()
    rot, trans = poses[agent]
    profile = JointProfile(problem, agent, poses, used, sigma_rows, model)
    dims = model.waypoint_dims
    at_estimate = float(profile.ssr(rot[None], trans[None])[0])
    ssr_min = at_estimate if ssr_min is None else ssr_min
    factors = candidate_factors(own, sigma_eff, covariance, rot, trans)
    local = own.local_position_m
    thr = thr_pose = 0.0
    part_poses: list[tuple[np.ndarray, np.ndarray, float]] = []  # (R, t, stat) of each part, the joint estimate first
    centres: list[np.ndarray] = []  # its waypoints
    floors: list[np.ndarray] = []  # the marginal's Gaussian ellipsoids about them at the threshold
    rot_k, t_k, stat_k, part_k, notes, capped, lower = [], [], [], [], [], False, 0.0
    lowest = None  # the explored pose of lowest joint cost, when below the joint estimate's
    candidates = [dataclasses.replace(own, sigma_m=sigma_eff * factor) for factor in factors]
    to_reference = problem.is_reference_row[rows_used]
    if to_reference.sum() >= MIN_UNIQUE_MEASUREMENTS:  # its own valley: the whole joint region when the links add nothing about it
        candidates.append(dataclasses.replace(own, ref_position_m=own.ref_position_m[to_reference], local_position_m=own.local_position_m[to_reference],
                                              range_m=own.range_m[to_reference], sigma_m=np.asarray(own.sigma_m)[to_reference],
                                              time_s=None if own.time_s is None else own.time_s[to_reference]))
    for candidate in candidates:
        explored = compute_region(candidate, model, seeds, dataclasses.replace(settings, restart_on_better=False), reported_local=local)
        thr, thr_pose, capped = explored.threshold_waypoint, explored.threshold_pose, capped or explored.capped
        rot_m = np.array([m["rot"] for m in explored.minima])
        t_m = np.array([m["t"] for m in explored.minima])
        stat_m = profile.ssr(rot_m, t_m) - ssr_min
        if not part_poses:
            for r_p, t_p in [(rot, trans)] + ([] if better is None else [better]):
                part_poses.append((r_p, t_p, float(profile.ssr(r_p[None], t_p[None])[0]) - ssr_min))
                centres.append(local @ r_p.T + t_p)
                floors.append(point_covariances_world(gtsam.Pose3(gtsam.Rot3(r_p), t_p), local, covariance) * thr)
        which = np.full(len(explored.minima), -1)
        for c in range(len(explored.minima)):  # a rung's minimum inside a part's Gaussian ellipsoids belongs to that part
            points = local @ rot_m[c].T + t_m[c]
            near = [k for k, floor in enumerate(floors) if _inside(points, centres[k], floor, dims)]
            if near:
                which[c] = near[0]
            elif stat_m[c] <= thr:
                part_poses.append((rot_m[c], t_m[c], float(stat_m[c])))
                centres.append(points)
                floors.append(point_covariances_world(gtsam.Pose3(gtsam.Rot3(rot_m[c]), t_m[c]), local, covariance) * thr)
                which[c] = len(part_poses) - 1
        rot_s = exp_map(explored.samples_rotvec)
        t_s = explored.samples_t
        stat_s = profile.ssr(rot_s, t_s) - ssr_min
        for rots, ts, stats in ((rot_s, t_s, stat_s), (rot_m, t_m, stat_m)):
            if len(stats) and stats.min() < lower:
                j = int(np.argmin(stats))
                lower, lowest = float(stats[j]), (rots[j], ts[j])
        rot_s, t_s, stat_s = _towards_boundary(profile, ssr_min, thr, rot_m[explored.samples_minimum], t_m[explored.samples_minimum], rot_s, t_s, stat_s)
        keep = (stat_s <= thr) & (which[explored.samples_minimum] >= 0)
        rot_k.append(rot_s[keep])
        t_k.append(t_s[keep])
        stat_k.append(stat_s[keep])
        part_k.append(which[explored.samples_minimum[keep]])
        notes += [n for n in explored.notes if n not in notes]
    transported = []
    for n in profile.others:  # the neighbours' own regions carried along: their valleys move this agent too
        region_n = neighbour_regions.get(n)
        sel = None if region_n is None else region_n.samples_minimum == 0
        if region_n is None or sel is None or not sel.any():
            continue
        rot_n, t_n = poses[n]
        rot_ns = exp_map(region_n.samples_rotvec[sel])
        rot_s = rot_ns @ (rot_n.T @ rot)  # T_n' T_n^-1 T_i: the relative pose held
        t_s = rot_ns @ (rot_n.T @ (trans - t_n)) + region_n.samples_t[sel]
        stat_s = profile.ssr(rot_s, t_s) - ssr_min
        centre_r, centre_t = np.broadcast_to(rot, rot_s.shape), np.broadcast_to(trans, t_s.shape)
        rot_s, t_s, stat_s = _towards_boundary(profile, ssr_min, thr, centre_r, centre_t, rot_s, t_s, stat_s)
        keep = stat_s <= thr
        rot_k.append(rot_s[keep])
        t_k.append(t_s[keep])
        stat_k.append(stat_s[keep])
        part_k.append(np.zeros(int(keep.sum()), dtype=int))
        transported.append(problem.agents[n])
    notes.append(f"joint profile over {len(profile.others)} linked agent(s) re-optimised with this one held, at the samples of "
                 f"{len(candidates)} exploration(s) of its own ranges (with the neighbours' marginals propagated, sigmas x "
                 f"{', '.join(f'{f:.3g}' for f in factors)}{'; its reference ranges alone' if len(candidates) > len(factors) else ''})"
                 + (f" and of the regions of {', '.join(transported)} carried along" if transported else ""))
    if lowest is not None and lower < -LOWER_COST_TOL * max(ssr_min, 1.0) and restart:
        # a lower joint cost: explore again with it as the minimum (and a seed), as the single-agent region restarts
        again = _linked_region(problem, agent, poses, used, rows_used, covariance, sigma_rows, sigma_eff, settings, own, [*seeds, lowest],
                               model, neighbour_regions, ssr_min + lower, lowest, restart=False)
        again.notes.append(f"an explored pose has a joint cost {-lower:.3g} below the joint estimate's (the joint LM stopped in a local "
                           "minimum): the region is about the lower one too")
        return again
    rot_all, t_all, stat_all, part_all = np.concatenate(rot_k), np.vstack(t_k), np.concatenate(stat_k), np.concatenate(part_k)
    shapes, enlargement = [], 1.0
    for c, (centre, shape) in enumerate(zip(centres, floors)):
        inside = part_all == c
        if inside.any():
            d = np.einsum("bij,nj->bni", rot_all[inside], local) + t_all[inside][:, None] - centre
            m = np.einsum("bni,nij,bnj->bn", d, _inverse(shape, dims), d).max(axis=0)  # (N,) enclosing factor per waypoint
            shape = shape * np.maximum(m, 1.0)[:, None, None]
            enlargement = max(enlargement, float(m.max()))
        shapes.append(shape)
    return Region(
        method=f"{settings.method}+joint_profile", level=settings.level, threshold_pose=thr_pose, threshold_waypoint=thr,
        sigma_estimated=problem.sigma_m is None,
        minima=[{"rot": r_p, "t": t_p, "bias_m": 0.0, "scale": 0.0, "stat": st} for r_p, t_p, st in part_poses],
        samples_rotvec=log_map(rot_all), samples_t=t_all, samples_stat=stat_all, samples_minimum=part_all.astype(int),
        waypoint_centres=np.stack(centres), waypoint_shapes=np.stack(shapes), gaussian_shapes=floors[0],
        gaussian_consistent=len(part_poses) == 1 and not capped and enlargement <= GAUSSIAN_ENLARGEMENT_TOL, capped=capped,
        seconds=time.perf_counter() - start, notes=notes, waypoint_dims=dims)
