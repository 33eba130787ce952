"""Multi-hypothesis initialization: the global minimum every time, and the other minima that fit.

The SDP relaxation is not always tight (paper Sec. III-A; at N = 7 its eigenvalue ratio is often
~10), and a single rounding followed by LM lands in a local minimum in a few percent of problems.
Nearly coplanar flight adds a *mirror* minimum that fits almost as well. So we start from every
value the SDP offers and a few cheap others, screen them all at once with a vectorised
Levenberg-Marquardt, keep the distinct minima, and let gtsam polish the best few.

Starts (all in centred, scaled coordinates, :mod:`fglocal.normalization`):
  * the SDP's rank-1 rounding, its homogeneous column, its next eigenvectors;
  * each of those rotations with T re-solved given R: |R l + T - x|^2 = d^2 is linear in
    (T, |T|^2), a 4-unknown least squares;
  * the mirror of each: reflect the agent's world trajectory about the reference's best-fit plane
    and its local trajectory about its own (two reflections make a rotation);
  * the sign ambiguities the lifted variables admit: R diag(s) with det = +1;
  * ``random_starts`` rotations drawn from a fixed seed (reproducible), T given R.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from fglocal.initialization import InitialEstimate
from fglocal.normalization import Normalization
from fglocal.problem import RangeProblem
from fglocal.so3 import geodesic_angle_rad


@dataclasses.dataclass(frozen=True)
class HypothesisSettings:
    """Multi-hypothesis search settings.

    Attributes:
        enabled: False gives the paper's single SDP rounding + LM.
        random_starts: extra rotations from a fixed seed (T solved given R).
        screen_iterations: vectorised LM iterations for screening.
        polish: distinct screened minima refined by gtsam LM.
        seed: seed of the random starts (the search is deterministic).
        confidence: level of the likelihood-ratio test that calls a minimum "statistically
            indistinguishable" from the best.
        distinct_rotation_rad, distinct_translation_rel: two minima closer than both (rotation
            angle; translation relative to the scene scale) are the same minimum.
    """

    enabled: bool = True
    random_starts: int = 48
    screen_iterations: int = 100
    polish: int = 4
    seed: int = 0
    confidence: float = 0.95
    distinct_rotation_rad: float = 1e-3
    distinct_translation_rel: float = 1e-3


@dataclasses.dataclass(frozen=True)
class Start:
    """A starting value in normalised coordinates: rotation and t' = (R c_l + T - c_w) / s."""

    name: str
    rotation: np.ndarray
    translation_n: np.ndarray


@dataclasses.dataclass(frozen=True)
class Screened:
    """A screened minimum in world units: the best start that reached it and how many did."""

    name: str
    world_R_local: np.ndarray
    world_t_local: np.ndarray
    screen_cost: float
    count: int


def _normalized(problem: RangeProblem, norm: Normalization):
    ref = norm.world(problem.ref_position_m)
    local = norm.local(problem.local_position_m)
    ranges = problem.range_m / norm.scale_m
    weights = np.ones_like(ranges) if problem.sigma_m is None else (problem.sigma_m.min() / problem.sigma_m) ** 2
    return ref, local, ranges, weights


def translation_given_rotation(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """T minimising sum (|R l + T - x|^2 - d^2)^2 with |T|^2 freed: 2 (R l - x).T + s = d^2 - |R l - x|^2.

    ``rotation`` may be one (3, 3) matrix or a stack (K, 3, 3); the result is (3,) or (K, 3).
    """
    stack = np.asarray(rotation)
    single = stack.ndim == 2
    stack = stack[None] if single else stack
    q = np.einsum("kij,nj->kni", stack, local) - ref[None]  # R l - x
    a = np.concatenate([2.0 * q, np.ones(q.shape[:2] + (1,))], axis=2)
    b = ranges[None] ** 2 - np.sum(q**2, axis=2)
    normal = np.einsum("kni,knj->kij", a, a) + 1e-12 * np.eye(4)
    solution = np.linalg.solve(normal, np.einsum("kni,kn->ki", a, b)[..., None])[..., 0]
    return solution[0, :3] if single else solution[:, :3]


def random_rotations(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 3, 3) rotations uniform on SO(3) (normalised Gaussian quaternions)."""
    w, x, y, z = rng.normal(size=(count, 4)).T
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def project_to_so3_batch(matrices: np.ndarray) -> np.ndarray:
    """:func:`fglocal.so3.project_to_so3` for a stack (K, 3, 3)."""
    u, _, vt = np.linalg.svd(matrices)
    fix = np.ones((len(matrices), 3))
    fix[:, 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[:, None, :]) @ vt


def plane_reflection(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reflection about the best-fit plane through the centroid: p -> H p + h."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[-1]
    householder = np.eye(3) - 2.0 * np.outer(normal, normal)
    return householder, centre - householder @ centre


def mirror_of(rotation: np.ndarray, translation: np.ndarray, world_plane, local_plane) -> tuple[np.ndarray, np.ndarray]:
    """The transform whose world points are H_w (R (G_l l + g) + T) + h: reflections about the
    reference's plane (world) and the agent's own plane (local); det = (-1)(+1)(-1) = +1."""
    (h_w, o_w), (g_l, o_l) = world_plane, local_plane
    return h_w @ rotation @ g_l, h_w @ (rotation @ o_l + translation) + o_w


_SIGN_FLIPS = (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]))


def candidate_starts(problem: RangeProblem, initial: InitialEstimate, settings: HypothesisSettings, norm: Normalization) -> list[Start]:
    """Every start of the search, in normalised coordinates (see the module docstring)."""
    ref, local, ranges, _ = _normalized(problem, norm)
    seeds = [("sdp", initial.world_R_local, initial.world_t_local)] + list(initial.alternatives)
    starts: list[Start] = []
    world_plane, local_plane = plane_reflection(ref), plane_reflection(local)

    def add(name, rotation, translation_n, solve_t=True):
        starts.append(Start(name, rotation, translation_n))
        if solve_t:
            starts.append(Start(name + "+T|R", rotation, translation_given_rotation(ref, local, ranges, rotation)))

    for name, rotation, translation in seeds:
        t_n = norm.translation_to_normalized(rotation, translation)
        add(name, rotation, t_n)
        add(name + "+mirror", *mirror_of(rotation, t_n, world_plane, local_plane))
    base = initial.world_R_local
    for k, flip in enumerate(_SIGN_FLIPS):
        for name, rotation in ((f"sign_right_{k}", base @ flip), (f"sign_left_{k}", flip @ base)):
            starts.append(Start(name + "+T|R", rotation, translation_given_rotation(ref, local, ranges, rotation)))
    if settings.random_starts:
        rotations = random_rotations(np.random.default_rng(settings.seed), settings.random_starts)
        translations = translation_given_rotation(ref, local, ranges, rotations)
        starts += [Start(f"random_{k}", rotations[k], translations[k]) for k in range(settings.random_starts)]
    return starts


def _expmap_batch(omega: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a batch of rotation vectors (K, 3) -> (K, 3, 3)."""
    theta = np.linalg.norm(omega, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = np.zeros((len(omega), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -omega[:, 2], omega[:, 1], -omega[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = omega[:, 2], -omega[:, 1], omega[:, 0]
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def _batch_cost(rot, t, ref, local, ranges, weights):
    diff = np.matmul(local[None], rot.transpose(0, 2, 1)) + (t[:, None, :] - ref[None])
    dist = np.sqrt(np.sum(diff * diff, axis=2))
    residual = dist - ranges[None]
    return diff, dist, residual, (residual * residual) @ weights


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b along the last axis (broadcasting), without np.cross's overhead."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


#: Screening stops a start when an accepted step lowers its cost by less than this fraction
#: (gtsam's polish then converges the survivors fully).
_SCREEN_REL_TOL = 1e-10


def screen(starts: list[Start], ref, local, ranges, weights, iterations: int):
    """Vectorised LM over all starts at once (right perturbation R Exp(omega), t + R v).

    A start leaves the batch once its cost stops decreasing (relative change below
    _SCREEN_REL_TOL on an accepted step) or its damping explodes, so converged starts cost
    nothing further. (Pruning starts far above the best, merging starts that meet, and screening
    on a subset of the ranges were measured too: no faster, and the subset lost the global
    minimum in up to 10 % of noisy N = 100 problems.)
    Returns (rotations (K, 3, 3), translations_n (K, 3), costs (K,)) with cost = sum w r^2 in
    normalised units.
    """
    rot = np.stack([s.rotation for s in starts]).astype(float)
    t = np.stack([s.translation_n for s in starts]).astype(float)
    damping = np.full(len(starts), 1e-3)
    diff, dist, residual, cost = _batch_cost(rot, t, ref, local, ranges, weights)
    active = np.arange(len(starts))
    for _ in range(iterations):
        if not len(active):
            break
        r_a, t_a = rot[active], t[active]
        unit = diff[active] / np.maximum(dist[active], 1e-15)[..., None]
        unit_local = np.matmul(unit, r_a)  # rows (R^T u)^T
        jac = np.concatenate([_cross(local[None], unit_local), unit_local], axis=2)  # (K, N, 6)
        jac_t = jac.transpose(0, 2, 1)
        hessian = np.matmul(jac_t * weights, jac)
        gradient = np.matmul(jac_t, (residual[active] * weights)[..., None])[..., 0]
        diag = np.diagonal(hessian, axis1=1, axis2=2)
        system = hessian + (damping[active][:, None] * diag + 1e-12)[:, :, None] * np.eye(6)[None]
        step = -np.linalg.solve(system, gradient[..., None])[..., 0]
        new_rot = r_a @ _expmap_batch(step[:, :3])
        new_t = t_a + np.einsum("kij,kj->ki", r_a, step[:, 3:])
        new_diff, new_dist, new_residual, new_cost = _batch_cost(new_rot, new_t, ref, local, ranges, weights)
        better = new_cost < cost[active]
        done = (better & (cost[active] - new_cost <= _SCREEN_REL_TOL * cost[active])) | (damping[active] >= 1e10)
        idx = active[better]
        rot[idx], t[idx] = new_rot[better], new_t[better]
        diff[idx], dist[idx], residual[idx], cost[idx] = new_diff[better], new_dist[better], new_residual[better], new_cost[better]
        damping[active] = np.clip(np.where(better, damping[active] / 10.0, damping[active] * 10.0), 1e-12, 1e12)
        active = active[~done]
    return project_to_so3_batch(rot), t, cost


def distinct_minima(problem: RangeProblem, starts: list[Start], rotations, translations_n, costs, norm: Normalization, settings: HypothesisSettings) -> list[Screened]:
    """Cluster screened results into distinct minima, best first."""
    order = np.argsort(costs)
    minima: list[dict] = []
    for k in order:
        for m in minima:
            if (geodesic_angle_rad(m["rotation"], rotations[k]) < settings.distinct_rotation_rad
                    and np.linalg.norm(m["t_n"] - translations_n[k]) < settings.distinct_translation_rel):
                m["count"] += 1
                break
        else:
            minima.append({"name": starts[k].name, "rotation": rotations[k], "t_n": translations_n[k], "cost": float(costs[k]), "count": 1})
    return [Screened(m["name"], m["rotation"], norm.translation_from_normalized(m["rotation"], m["t_n"]), m["cost"], m["count"]) for m in minima]


@dataclasses.dataclass(frozen=True)
class Search:
    """What the screening found.

    Attributes:
        minima: distinct screened minima, best first.
        num_starts: starts screened.
        seconds: wall time of start generation and screening.
    """

    minima: tuple[Screened, ...]
    num_starts: int
    seconds: float


def search_minima(problem: RangeProblem, initial: InitialEstimate, settings: HypothesisSettings = HypothesisSettings(), norm: Normalization | None = None) -> Search:
    """Generate every start, screen them together, return the distinct minima."""
    start = time.perf_counter()
    norm = norm or Normalization.for_problem(problem)
    ref, local, ranges, weights = _normalized(problem, norm)
    starts = candidate_starts(problem, initial, settings, norm)
    rotations, translations, costs = screen(starts, ref, local, ranges, weights, settings.screen_iterations)
    minima = distinct_minima(problem, starts, rotations, translations, costs, norm, settings)
    return Search(tuple(minima), len(starts), time.perf_counter() - start)


def same_minimum(a_R, a_t, b_R, b_t, scale_m: float, settings: HypothesisSettings) -> bool:
    return geodesic_angle_rad(a_R, b_R) < settings.distinct_rotation_rad and np.linalg.norm(np.asarray(a_t) - b_t) < settings.distinct_translation_rel * scale_m


def likelihood_ratio_close(cost_best: float, cost_other: float, num_measurements: int, sigma_estimated: bool, confidence: float, dof: int = 6) -> tuple[bool, float]:
    """Is another minimum statistically indistinguishable from the best? Returns (close, p-value).

    ``cost`` = 0.5 sum((r / sigma)^2). If the other minimum were the truth, the likelihood ratio
    2 (cost_other - cost_best) would be chi-square with ``dof`` dof (Wilks; 6 for a pose, 4 for a
    gravity-aligned one, one more with a range bias); with sigma estimated from the best fit's
    residuals, (delta SSR / dof) / (SSR_best / (N - dof)) is F(dof, N - dof). "Close" means the
    test cannot reject it at ``confidence``.
    """
    from scipy import stats

    delta = max(2.0 * (cost_other - cost_best), 0.0)
    residual_dof = num_measurements - dof
    if residual_dof <= 0:
        return True, 1.0
    if sigma_estimated:
        statistic = (delta / dof) / max(2.0 * cost_best / residual_dof, 1e-300)
        p_value = float(stats.f.sf(statistic, dof, residual_dof))
    else:
        p_value = float(stats.chi2.sf(delta, dof))
    return p_value > 1.0 - confidence, p_value
