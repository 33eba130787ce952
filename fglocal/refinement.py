"""Maximum-likelihood refinement of (R, T) (paper Sec. III-C, eq. optimization problem).

The main refiner is gtsam's Levenberg-Marquardt on one ``Pose3`` per agent with the range factors
of :mod:`fglocal.factors`. The paper's own discretised gradient flow on SO(3) x R^3 (eq. gradient
flow with the tangent projection of Lemma 1 and a Procrustes tidy-up) is kept as a comparison.

Both run in centred coordinates: each frame's centroid is subtracted (metres are kept, so the
covariances stay in metres). ``world_T_local = Pose3(c_world) * centred_T * Pose3(-c_local)``,
which leaves the rotation untouched and keeps lever arms |local| small at UTM-sized coordinates.
"""

from __future__ import annotations

import dataclasses
import time

import gtsam
import numpy as np

from fglocal.factors import batch_range_factor, range_errors_and_jacobian
from fglocal.initialization import InitialEstimate
from fglocal.keys import pose_key
from fglocal.problem import RangeProblem
from fglocal.so3 import project_to_so3


@dataclasses.dataclass(frozen=True)
class RefineSettings:
    """Levenberg-Marquardt settings that suit a 6-unknown, N-range problem.

    Attributes:
        max_iterations: iteration cap (LM or gradient flow steps / 50).
        relative_error_tol: stop when the cost decreases by less than this fraction.
        absolute_error_tol: stop when the cost decreases by less than this.
        diagonal_damping: Marquardt's scaling of the damping by diag(J^T J), which makes the
            step invariant to the units of rotation [rad] and translation [m].
        lambda_initial: initial damping.
    """

    max_iterations: int = 100
    relative_error_tol: float = 1e-12
    absolute_error_tol: float = 1e-14
    diagonal_damping: bool = True
    lambda_initial: float = 1e-3


@dataclasses.dataclass(frozen=True)
class AgentGraph:
    """One agent's factor graph in centred coordinates, and the map back to world coordinates."""

    graph: gtsam.NonlinearFactorGraph
    key: int
    world_centre_m: np.ndarray
    local_centre_m: np.ndarray

    @classmethod
    def build(cls, problem: RangeProblem, sigma_m=None, key: int | None = None) -> AgentGraph:
        """Graph of ``problem``'s ranges with noise ``sigma_m`` (None: unit weights)."""
        world_centre = problem.ref_position_m.mean(axis=0)
        local_centre = problem.local_position_m.mean(axis=0)
        key = pose_key(0) if key is None else key
        graph = gtsam.NonlinearFactorGraph()
        graph.add(batch_range_factor(key, problem.ref_position_m - world_centre, problem.local_position_m - local_centre, problem.range_m, sigma_m))
        return cls(graph, key, world_centre, local_centre)

    def centred_pose(self, world_R_local: np.ndarray, world_t_local: np.ndarray) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(world_R_local), world_R_local @ self.local_centre_m + world_t_local - self.world_centre_m)

    def world_pose(self, centred: gtsam.Pose3) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(), self.world_centre_m) * centred * gtsam.Pose3(gtsam.Rot3(), -self.local_centre_m)

    def covariance_to_world(self, centred_covariance: np.ndarray) -> np.ndarray:
        """Right-tangent covariance of the centred pose -> that of ``world_T_local``.

        world_T_local = A X B with B = Pose3(-c_local): A X Exp(xi) B = A X B Exp(Ad_{B^-1} xi).
        """
        adjoint = gtsam.Pose3(gtsam.Rot3(), self.local_centre_m).AdjointMap()
        return adjoint @ centred_covariance @ adjoint.T

    def values(self, centred: gtsam.Pose3) -> gtsam.Values:
        values = gtsam.Values()
        values.insert(self.key, centred)
        return values


@dataclasses.dataclass(frozen=True)
class Refinement:
    """Outcome of a refinement.

    Attributes:
        world_R_local, world_t_local: the refined transform.
        method: "lm" or "gradient_flow".
        iterations: iterations taken.
        initial_cost, final_cost: 0.5 * sum(((|R l + T - x| - d) / sigma)^2) before and after.
        converged: the stopping tolerance was reached before the iteration cap.
        stop_reason: one sentence.
        seconds: wall time.
    """

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    method: str
    iterations: int
    initial_cost: float
    final_cost: float
    converged: bool
    stop_reason: str
    seconds: float


def lm_params(settings: RefineSettings) -> gtsam.LevenbergMarquardtParams:
    """gtsam LM parameters for ``settings`` (what :func:`refine_lm` uses)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(settings.max_iterations)
    params.setRelativeErrorTol(settings.relative_error_tol)
    params.setAbsoluteErrorTol(settings.absolute_error_tol)
    params.setDiagonalDamping(settings.diagonal_damping)
    params.setlambdaInitial(settings.lambda_initial)
    return params


def refine_lm(problem: RangeProblem, initial: InitialEstimate, settings: RefineSettings = RefineSettings(), agent_graph: AgentGraph | None = None) -> tuple[Refinement, AgentGraph]:
    """gtsam Levenberg-Marquardt from ``initial``; returns the refinement and the graph it used."""
    start = time.perf_counter()
    agent_graph = agent_graph or AgentGraph.build(problem, problem.sigma_m)
    values = agent_graph.values(agent_graph.centred_pose(initial.world_R_local, initial.world_t_local))
    initial_cost = agent_graph.graph.error(values)
    optimizer = gtsam.LevenbergMarquardtOptimizer(agent_graph.graph, values, lm_params(settings))
    result = optimizer.optimize()
    iterations = optimizer.iterations()
    final_cost = agent_graph.graph.error(result)
    world = agent_graph.world_pose(result.atPose3(agent_graph.key))
    converged = iterations < settings.max_iterations
    reason = (f"cost change fell below tolerance after {iterations} iterations" if converged
              else f"stopped at the iteration cap ({settings.max_iterations}); the estimate may not be a minimum")
    refinement = Refinement(world.rotation().matrix(), world.translation(), "lm", iterations, initial_cost, final_cost, converged, reason, time.perf_counter() - start)
    return refinement, agent_graph


def refine_gradient_flow(problem: RangeProblem, initial: InitialEstimate, settings: RefineSettings = RefineSettings(), max_steps: int = 5000) -> Refinement:
    """The paper's discretised gradient flow (eq. gradient flow), Barzilai-Borwein steps with
    an Armijo safeguard (a fixed step needs tens of thousands of steps on these problems).

    f(R, T) = sum_k (|R l_k + T - x_k| - d_k)^2 / sigma_k^2. The Euclidean gradient in R is
    M = sum 2 r_k u_k l_k^T / sigma_k^2; Lemma 1 projects it onto the tangent space,
    M_T = (M - R M^T R) / 2, and after each step Procrustes restores R to SO(3).
    Coordinates are centred and scaled so that one step size suits R and T alike.
    """
    start = time.perf_counter()
    world_c = problem.ref_position_m.mean(axis=0)
    local_c = problem.local_position_m.mean(axis=0)
    scale = max(float(np.mean(problem.range_m)), 1e-9)
    ref = (problem.ref_position_m - world_c) / scale
    local = (problem.local_position_m - local_c) / scale
    ranges = problem.range_m / scale
    weight = np.ones_like(ranges) if problem.sigma_m is None else (scale / problem.sigma_m) ** 2

    def cost(rot, t):
        diff = local @ rot.T + t - ref
        return float(np.sum(weight * (np.linalg.norm(diff, axis=1) - ranges) ** 2))

    def gradient(rot, t):
        diff = local @ rot.T + t - ref
        dist = np.linalg.norm(diff, axis=1)
        r = weight * (dist - ranges)
        u = diff / np.maximum(dist, 1e-15)[:, None]
        grad_r = 2.0 * (u * r[:, None]).T @ local  # M = sum 2 r_k u_k l_k^T
        grad_r_tangent = 0.5 * (grad_r - rot @ grad_r.T @ rot)  # Lemma 1 (ii)
        return grad_r_tangent, 2.0 * (u * r[:, None]).sum(axis=0)

    rot = initial.world_R_local.copy()
    t = (rot @ local_c + initial.world_t_local - world_c) / scale
    f = f0 = cost(rot, t)
    g_r, g_t = gradient(rot, t)
    step, steps, converged = 1e-2, 0, False
    for steps in range(1, max_steps + 1):
        slope = float(np.sum(g_r * g_r) + g_t @ g_t)
        while True:  # Armijo backtracking on the Barzilai-Borwein trial step
            new_rot = project_to_so3(rot - step * g_r)  # Euler step of eq. (gradient flow) + Procrustes tidy-up
            new_t = t - step * g_t
            new_f = cost(new_rot, new_t)
            if new_f <= f - 1e-4 * step * slope or step < 1e-20:
                break
            step *= 0.5
        new_g_r, new_g_t = gradient(new_rot, new_t)
        done = f - new_f <= settings.relative_error_tol * max(f, 1e-300) or slope < 1e-30
        # Barzilai-Borwein step length from the last displacement and gradient change.
        d_x = np.concatenate([(new_rot - rot).ravel(), new_t - t])
        d_g = np.concatenate([(new_g_r - g_r).ravel(), new_g_t - g_t])
        curvature = float(d_x @ d_g)
        step = float(d_x @ d_x) / curvature if curvature > 0 else 2.0 * step
        rot, t, f, g_r, g_t = new_rot, new_t, new_f, new_g_r, new_g_t
        if done:
            converged = True
            break
    world_t = scale * t + world_c - rot @ local_c
    norm = scale**2 if problem.sigma_m is None else 1.0  # weights (scale / sigma)^2 already undo the scaling
    reason = f"cost change fell below tolerance after {steps} steps" if converged else f"stopped at the step cap ({max_steps})"
    return Refinement(rot, world_t, "gradient_flow", steps, 0.5 * f0 * norm, 0.5 * f * norm, converged, reason, time.perf_counter() - start)


def residuals_m(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray) -> np.ndarray:
    """|R l_k + T - x_k| - d_k [m] for every measurement."""
    pose = gtsam.Pose3(gtsam.Rot3(world_R_local), np.asarray(world_t_local, dtype=float))
    return range_errors_and_jacobian(pose, problem.ref_position_m, problem.local_position_m, problem.range_m, want_jacobian=False)[0]
