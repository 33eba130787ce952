"""Maximum-likelihood refinement (paper Sec. III-C, eq. optimization problem): gtsam
Levenberg-Marquardt on one agent's graph, for any pose model, with optional range-calibration
variables (bias, scale) and an optional robust loss.

The graph lives in centred coordinates (each frame's centre from
:meth:`fglocal.models.base.Model.normalization` is subtracted; metres are kept, so covariances stay
in metres): ``world_T_local = Pose3(c_world) * centred_T * Pose3(-c_local)``, which leaves the
rotation untouched and keeps lever arms |local| small at UTM-sized coordinates.
"""

from __future__ import annotations

import dataclasses
import time

import gtsam
import numpy as np

from fglocal.core.calibration import RangeCalibration
from fglocal.core.keys import bias_key, pose_key, scale_key
from fglocal.core.measurement import range_geometry, residuals
from fglocal.core.problem import RangeProblem
from fglocal.factors.model import model_range_factor, model_range_factors
from fglocal.models import Model, Pose6, get_model
from fglocal.pipeline.lm import RefineSettings, converged_reason, lm_params


@dataclasses.dataclass(frozen=True)
class Refinement:
    """Outcome of a refinement.

    Attributes:
        world_R_local, world_t_local: the refined transform.
        method: "lm" (6 DOF), "lm_<model>" (other models) or "gradient_flow".
        iterations: iterations taken.
        initial_cost, final_cost: 0.5 * sum((((1 + k) |R l + T - x| + b - d) / sigma)^2) before and after
            (the robust loss's cost for a robust graph).
        converged: the stopping tolerance was reached before the iteration cap.
        stop_reason: one sentence.
        seconds: wall time.
        bias_m: the range bias b [m] (0 without one).
        scale: the range scale error k [-] (0 without one).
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
    bias_m: float = 0.0
    scale: float = 0.0

    @property
    def world_T_local(self) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(self.world_R_local), np.asarray(self.world_t_local, dtype=float))


@dataclasses.dataclass(frozen=True)
class CentredFrame:
    """The centring of one agent's graph: world points minus ``world_centre_m``, INS points minus
    ``local_centre_m``; T' = R c_local + T - c_world."""

    world_centre_m: np.ndarray
    local_centre_m: np.ndarray

    def centred_translation(self, world_R_local: np.ndarray, world_t_local: np.ndarray) -> np.ndarray:
        return world_R_local @ self.local_centre_m + np.asarray(world_t_local) - self.world_centre_m

    def world_translation(self, world_R_local: np.ndarray, centred_t: np.ndarray) -> np.ndarray:
        return np.asarray(centred_t) + self.world_centre_m - world_R_local @ self.local_centre_m

    def centred_pose(self, world_R_local: np.ndarray, world_t_local: np.ndarray) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(world_R_local), self.centred_translation(world_R_local, world_t_local))

    def world_pose(self, centred: gtsam.Pose3) -> gtsam.Pose3:
        rotation = centred.rotation().matrix()
        return gtsam.Pose3(gtsam.Rot3(rotation), self.world_translation(rotation, centred.translation()))

    def covariance_to_world(self, centred_covariance: np.ndarray) -> np.ndarray:
        """Right-tangent covariance of a centred Pose3 -> that of ``world_T_local``
        (:meth:`fglocal.models.base.Model.world_parameter_map` of the 6-DOF model)."""
        adjoint = Pose6().world_parameter_map(np.eye(3), self.local_centre_m)
        return adjoint @ centred_covariance @ adjoint.T

    def model_covariances_to_world(self, model: Model, world_R_local: np.ndarray, centred_covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(gtsam's 6x6 right-tangent covariance of world_T_local, the covariance of the model's
        parameters at world_T_local) from the covariance of the model's centred parameters:
        C_model = M C M^T, M = :meth:`fglocal.models.base.Model.world_parameter_map`, and the 6x6 is
        :meth:`fglocal.models.base.Model.pose_covariance` of it (what one agent's solve reports)."""
        transform = model.world_parameter_map(world_R_local, self.local_centre_m)
        model_cov = transform @ centred_covariance @ transform.T
        return model.pose_covariance(world_R_local, model_cov), model_cov


@dataclasses.dataclass(frozen=True)
class Covariances:
    """What the marginals give at an estimate.

    Attributes:
        pose: gtsam's 6x6 right-tangent covariance of world_T_local ([omega rad, v m], local axes).
        model: covariance of the model's parameters at world_T_local (6x6 as ``pose`` for 6 DOF;
            4x4 over [psi rad, T m (world axes)] for 4 DOF).
        bias_var_m2: variance of the range bias [m^2], or None without one.
        scale_var: variance of the range scale error k [-], or None without one.
    """

    pose: np.ndarray
    model: np.ndarray
    bias_var_m2: float | None
    scale_var: float | None = None


#: The Gauss-Newton finish is kept when it raises the cost by at most this (relative to max(1, cost)).
FINISH_ROUND_OFF = 1e-12


class AgentGraph:
    """One agent's factor graph in centred coordinates.

    Variables: ``key`` holds the model's variable for the centred pose; with a range calibration
    (``calibration``, or ``with_bias`` for the bias alone) ``bias_key`` a 1-vector b [m] and
    ``scale_key`` a 1-vector k [-]. Factors: one batch range factor, or with ``robust`` one factor
    per range with gtsam's m-estimator of that name at scale ``robust_k`` sigma.
    """

    def __init__(self, problem: RangeProblem, model: str | Model = "6dof", sigma_m=None, *, robust: str | None = None,
                 robust_k: float | None = None, with_bias: bool = False, frame: CentredFrame | None = None,
                 key: int | None = None, calibration: RangeCalibration | None = None):
        from fglocal.pipeline.robust import robust_noise_model

        self.problem, self.model = problem, get_model(model)
        self.sigma_m, self.robust = sigma_m, robust
        self.calibration = calibration if calibration is not None else RangeCalibration(bias=with_bias)
        self.with_bias = self.calibration.bias
        self.key = pose_key(0) if key is None else key
        self.bias_key, self.scale_key = bias_key(0), scale_key(0)  # used only when estimated
        if frame is None:
            norm = self.model.normalization(problem)
            frame = CentredFrame(norm.world_centre_m, norm.local_centre_m)
        self.frame = frame
        ref = problem.ref_position_m - frame.world_centre_m
        local = problem.local_position_m - frame.local_centre_m
        keys = dict(bias_key=self.bias_key if self.calibration.bias else None, scale_key=self.scale_key if self.calibration.scale else None)
        self.graph = gtsam.NonlinearFactorGraph()
        if robust is None:
            self.graph.add(model_range_factor(self.model, self.key, problem.range_m, sigma_m, local, ref, **keys))
        else:
            sigma = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, dtype=float), (problem.num_measurements,))
            noises = [robust_noise_model(robust, s, robust_k) for s in sigma]
            for factor in model_range_factors(self.model, self.key, problem.range_m, noises, local, ref, **keys):
                self.graph.add(factor)

    @property
    def method(self) -> str:
        return self.model.lm_method

    @property
    def calibration_keys(self) -> list[int]:
        return [key for key, free in ((self.bias_key, self.calibration.bias), (self.scale_key, self.calibration.scale)) if free]

    def values(self, world_R_local: np.ndarray, world_t_local: np.ndarray, bias_m: float = 0.0, scale: float = 0.0) -> gtsam.Values:
        values = gtsam.Values()
        values.insert(self.key, self.model.to_value(world_R_local, self.frame.centred_translation(world_R_local, world_t_local)))
        for key, value in zip(self.calibration_keys, self.calibration.vector(bias_m, scale)):
            values.insert(key, np.array([float(value)]))
        return values

    def unpack(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(world_R_local, world_t_local [m], bias [m], scale [-]) of ``values``."""
        rotation, centred_t = self.model.from_values(values, self.key)
        bias, scale = self.calibration.split([values.atVector(key)[0] for key in self.calibration_keys])
        return rotation, self.frame.world_translation(rotation, centred_t), bias, scale

    def error(self, world_R_local, world_t_local, bias_m: float = 0.0, scale: float = 0.0) -> float:
        return self.graph.error(self.values(world_R_local, world_t_local, bias_m, scale))

    def optimize(self, world_R_local, world_t_local, bias_m: float = 0.0, settings: RefineSettings = RefineSettings(), *,
                 scale: float = 0.0) -> Refinement:
        """gtsam LM from the given start."""
        start = time.perf_counter()
        world_R_local, world_t_local = self.model.project(np.asarray(world_R_local, dtype=float), np.asarray(world_t_local, dtype=float))
        values = self.values(world_R_local, world_t_local, bias_m, scale)
        initial_cost = self.graph.error(values)
        optimizer = gtsam.LevenbergMarquardtOptimizer(self.graph, values, lm_params(settings))
        result = self._gauss_newton_finish(optimizer.optimize())
        iterations = optimizer.iterations()
        rotation, translation, bias, scale = self.unpack(result)
        converged, reason = converged_reason(iterations, settings)
        return Refinement(rotation, translation, self.method, iterations, initial_cost, self.graph.error(result), converged, reason,
                          time.perf_counter() - start, bias, scale)

    def _gauss_newton_finish(self, values: gtsam.Values) -> gtsam.Values:
        """One Gauss-Newton step after LM, kept unless it raises the cost beyond round-off. LM stops on
        the cost's relative change, which leaves a weakly determined direction up to ~1e-8 rad from
        the minimum, wherever the start was; one undamped step from there lands on it to round-off,
        so the answer no longer depends on the start (a frame moved to UTM coordinates, a screen
        that stopped elsewhere in the basin)."""
        params = gtsam.GaussNewtonParams()
        params.setMaxIterations(1)
        params.setRelativeErrorTol(0.0)
        params.setAbsoluteErrorTol(0.0)
        try:
            finished = gtsam.GaussNewtonOptimizer(self.graph, values, params).optimize()
        except RuntimeError:  # indeterminant system: keep LM's answer
            return values
        before = self.graph.error(values)
        return finished if self.graph.error(finished) <= before + FINISH_ROUND_OFF * max(1.0, before) else values

    def covariances(self, world_R_local, world_t_local, bias_m: float = 0.0, variance_scale: float = 1.0, *, scale: float = 0.0) -> Covariances:
        """gtsam marginals at the estimate, times ``variance_scale`` (sigma_hat^2 for a unit-weight graph).

        Raises RuntimeError from gtsam when the information matrix is singular.
        """
        marginals = gtsam.Marginals(self.graph, self.values(world_R_local, world_t_local, bias_m, scale))
        keys = [self.key] + self.calibration_keys
        joint = marginals.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix() * variance_scale
        d = self.model.dof
        pose_cov, model_cov = self.frame.model_covariances_to_world(self.model, world_R_local, joint[:d, :d])
        variances = dict(zip(self.calibration.names, np.diagonal(joint)[d:]))
        return Covariances(pose_cov, model_cov,
                           float(variances["bias"]) if "bias" in variances else None, float(variances["scale"]) if "scale" in variances else None)


def refine_lm(problem: RangeProblem, initial, settings: RefineSettings = RefineSettings(), agent_graph: AgentGraph | None = None) -> tuple[Refinement, AgentGraph]:
    """gtsam Levenberg-Marquardt from ``initial`` (anything with ``world_R_local`` and
    ``world_t_local``, or a ``gtsam.Pose3``) on ``problem``'s 6-DOF graph; returns the refinement
    and the graph it used."""
    from fglocal.core.checks import require_initial, require_problem

    require_initial(initial, "refine_lm"), require_problem(problem, "refine_lm")
    agent_graph = agent_graph or AgentGraph(problem, "6dof", problem.sigma_m)
    if isinstance(initial, gtsam.Pose3):
        rotation, translation = initial.rotation().matrix(), initial.translation()
    else:
        rotation, translation = initial.world_R_local, initial.world_t_local
    return agent_graph.optimize(rotation, translation, 0.0, settings), agent_graph


def residuals_m(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray, bias_m: float = 0.0, scale: float = 0.0) -> np.ndarray:
    """(1 + k) |R l_k + T - x_k| + b - d_k [m] for every measurement."""
    _, dist = range_geometry(np.asarray(world_R_local, dtype=float), np.asarray(world_t_local, dtype=float), problem.ref_position_m, problem.local_position_m)
    return residuals(dist, bias_m, scale, problem.range_m)


def whitened_cost(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray, bias_m: float = 0.0, scale: float = 0.0,
                  sigma_m=None) -> float:
    """0.5 sum((r / sigma)^2) of the residuals (:func:`residuals_m`), unit sigma when ``sigma_m`` is None:
    the batch graph's error, in numpy."""
    r = residuals_m(problem, world_R_local, world_t_local, bias_m, scale) / (1.0 if sigma_m is None else sigma_m)
    return 0.5 * float(np.sum(r**2))
