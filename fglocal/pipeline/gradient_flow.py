"""The paper's own refiner, kept for comparison: the discretised gradient flow on SO(3) x R^3
(Sec. III-C, eq. gradient flow with the tangent projection of Lemma 1 and a Procrustes tidy-up).
The pipeline refines with gtsam LM (:mod:`fglocal.pipeline.refine`); sweeps compare the two.
"""

from __future__ import annotations

import time

import numpy as np

from fglocal.core.checks import require_initial, require_problem
from fglocal.core.measurement import range_geometry, residuals, unit_vectors, whitened_cost
from fglocal.core.normalization import Normalization
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import project_to_so3
from fglocal.pipeline.lm import RefineSettings
from fglocal.pipeline.refine import Refinement


def refine_gradient_flow(problem: RangeProblem, initial, settings: RefineSettings = RefineSettings(), max_steps: int = 5000) -> Refinement:
    """The paper's discretised gradient flow (eq. gradient flow), Barzilai-Borwein steps with
    an Armijo safeguard (a fixed step needs tens of thousands of steps on these problems).

    f(R, T) = sum_k (|R l_k + T - x_k| - d_k)^2 / sigma_k^2. The Euclidean gradient in R is
    M = sum 2 r_k u_k l_k^T / sigma_k^2; Lemma 1 projects it onto the tangent space,
    M_T = (M - R M^T R) / 2, and after each step Procrustes restores R to SO(3).
    Coordinates are normalised (:class:`fglocal.core.normalization.Normalization`) so that one
    step size suits R and T alike.
    """
    require_problem(problem, "refine_gradient_flow"), require_initial(initial, "refine_gradient_flow")
    start = time.perf_counter()
    norm = Normalization.for_problem(problem)
    scale = norm.scale_m
    ref, local, ranges = norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / scale
    weight = np.ones_like(ranges) if problem.sigma_m is None else (scale / problem.sigma_m) ** 2

    def cost(rot, t):
        _, dist = range_geometry(rot, t, ref, local)
        return float(whitened_cost(residuals(dist, 0.0, 0.0, ranges), weight))

    def gradient(rot, t):
        diff, dist = range_geometry(rot, t, ref, local)
        r = weight * residuals(dist, 0.0, 0.0, ranges)
        u = unit_vectors(diff, dist)
        grad_r = 2.0 * (u * r[:, None]).T @ local  # M = sum 2 r_k u_k l_k^T
        grad_r_tangent = 0.5 * (grad_r - rot @ grad_r.T @ rot)  # Lemma 1 (ii)
        return grad_r_tangent, 2.0 * (u * r[:, None]).sum(axis=0)

    rot = np.array(initial.world_R_local, dtype=float)
    t = norm.translation_to_normalized(rot, initial.world_t_local)
    f = f0 = cost(rot, t)
    g_r, g_t = gradient(rot, t)
    step, steps, converged = 1e-2, 0, False
    for steps in range(1, max_steps + 1):  # noqa: B007 (the count is reported after the loop)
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
    world_t = norm.translation_from_normalized(rot, t)
    unit = scale**2 if problem.sigma_m is None else 1.0  # weights (scale / sigma)^2 already undo the scaling
    reason = f"cost change fell below tolerance after {steps} steps" if converged else f"stopped at the step cap ({max_steps})"
    return Refinement(rot, world_t, "gradient_flow", steps, 0.5 * f0 * unit, 0.5 * f * unit, converged, reason, time.perf_counter() - start)
