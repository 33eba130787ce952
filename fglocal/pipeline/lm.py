"""Levenberg-Marquardt: the settings every refinement uses, and an LM driven from Python over
gtsam's linear algebra for graphs with many ``gtsam.CustomFactor`` s (the joint network graph).

Why not ``gtsam.LevenbergMarquardtOptimizer``: inside gtsam's C++ optimizers a Python factor's
callback costs time proportional to the number of variables in the graph, so one iteration over n
agents costs O(n^2). Measured on this machine (n Python factors on n Pose3 variables, one
Gauss-Newton iteration): 0.34 s at n = 1,000 and 2.9 s at n = 3,000, against 0.010 s and
0.027 s for ``graph.linearize(values)`` called from Python on the same graph; the C++ priors
alone iterate in 0.009 s and 0.022 s. The cause is consistent with each callback receiving a
Python copy of the optimizer's own ``Values``. Here every linearisation and error evaluation is
called from Python on Python-held ``Values`` (the callbacks see them without a copy), and the
damped linear systems are solved by gtsam (``GaussianFactorGraph.optimize``, COLAMD,
multifrontal): each iteration is linear in the size of the graph.

The iteration is gtsam's: damping ``lambda * diag(J^T J)`` (Marquardt; clamped to
[1e-6, 1e32]) or ``lambda * I``, lambda divided by 10 after an accepted step and multiplied by
10 after a rejected one up to 1e5, stop when the cost decrease falls below the relative or
absolute tolerance.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np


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


def lm_params(settings: RefineSettings) -> gtsam.LevenbergMarquardtParams:
    """gtsam LM parameters for ``settings``."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(settings.max_iterations)
    params.setRelativeErrorTol(settings.relative_error_tol)
    params.setAbsoluteErrorTol(settings.absolute_error_tol)
    params.setDiagonalDamping(settings.diagonal_damping)
    params.setlambdaInitial(settings.lambda_initial)
    return params


def converged_reason(iterations: int, settings: RefineSettings) -> tuple[bool, str]:
    """(converged, one sentence) for an LM run that took ``iterations`` (the cap means not converged)."""
    if iterations < settings.max_iterations:
        return True, f"cost change fell below tolerance after {iterations} iterations"
    return False, f"stopped at the iteration cap ({settings.max_iterations}); the estimate may not be a minimum"


LAMBDA_FACTOR = 10.0
LAMBDA_UPPER_BOUND = 1e5
LAMBDA_LOWER_BOUND = 1e-12
MIN_DIAGONAL, MAX_DIAGONAL = 1e-6, 1e32


@dataclasses.dataclass(frozen=True)
class LmOutcome:
    """Result of :func:`optimize_lm`.

    Attributes:
        values: the estimate.
        iterations: accepted steps.
        initial_cost, final_cost: ``graph.error`` before and after.
        converged: stopped by a tolerance or because no step lowers the cost, not by the cap.
        stop_reason: one sentence.
    """

    values: gtsam.Values
    iterations: int
    initial_cost: float
    final_cost: float
    converged: bool
    stop_reason: str


def _damping_diagonal(linear: gtsam.GaussianFactorGraph, keys: list[int], marquardt: bool) -> list[np.ndarray]:
    """Per key, the diagonal to damp with: diag(J^T J) (clamped) or ones."""
    gradient = linear.gradientAtZero()
    dims = [len(gradient.at(key)) for key in keys]
    if not marquardt:
        return [np.ones(d) for d in dims]
    triplets = linear.sparseJacobian_()  # 1-indexed (row, column, value); columns in sorted key order, b last
    columns = triplets[1].astype(np.int64) - 1
    diag = np.bincount(columns, weights=triplets[2] ** 2, minlength=sum(dims) + 1)[:sum(dims)]
    diag = np.clip(diag, MIN_DIAGONAL, MAX_DIAGONAL)
    return np.split(diag, np.cumsum(dims)[:-1])


def optimize_lm(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, settings: RefineSettings = RefineSettings()) -> LmOutcome:
    """Minimise ``graph.error`` from ``values`` by Levenberg-Marquardt (see the module docstring)."""
    error = initial = graph.error(values)
    lam = settings.lambda_initial
    iterations, converged, reason = 0, False, ""
    keys = sorted(values.keys())
    while iterations < settings.max_iterations:
        linear = graph.linearize(values)
        diagonal = _damping_diagonal(linear, keys, settings.diagonal_damping)
        while True:
            damped = linear.clone()
            for key, diag in zip(keys, diagonal):
                damped.add(gtsam.JacobianFactor(key, np.diag(np.sqrt(lam * diag)), np.zeros(len(diag)), gtsam.noiseModel.Unit.Create(len(diag))))
            try:
                candidate = values.retract(damped.optimize())
                new_error = graph.error(candidate)
            except RuntimeError:  # indeterminant system: damp more
                new_error = float("inf")
            if new_error <= error:
                break
            lam *= LAMBDA_FACTOR
            if lam > LAMBDA_UPPER_BOUND:
                return LmOutcome(values, iterations, initial, error, True,
                                 f"no step lowers the cost after {iterations} iterations (damping at its bound): a minimum to round-off")
        iterations += 1
        decrease = error - new_error
        values, error = candidate, new_error
        lam = max(lam / LAMBDA_FACTOR, LAMBDA_LOWER_BOUND)
        if error <= 0.0 or decrease <= settings.absolute_error_tol or decrease <= settings.relative_error_tol * (error + decrease):
            converged, reason = True, f"cost change fell below tolerance after {iterations} iterations"
            break
    if not converged:
        reason = converged_reason(iterations, settings)[1]
    return LmOutcome(values, iterations, initial, error, converged, reason)
