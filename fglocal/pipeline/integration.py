"""Drop-in use in a caller's gtsam pipeline: fglocal's factors and initial values, the caller's keys.

The factors themselves (:mod:`fglocal.factors`) need no pipeline; these helpers seed and check
them with it (initial values, status, covariance), so they sit in the pipeline's package.

fglocal never owns the graph (docs/design.md, "gtsam integration"): every function here appends factors
to the caller's ``gtsam.NonlinearFactorGraph`` and inserts initial values into the caller's
``gtsam.Values`` under keys the caller chooses; nothing is optimised here.

Conventions: a pose key holds an agent's ``world_T_local`` (``gtsam.Pose3``, p_world = R p_local + T);
a reference-point key holds a reference (GPS) position in world coordinates and an INS-point key
an agent's INS position in its own frame (``gtsam.Point3``, the noisy-position options). Values
already present in ``values`` are left alone, and a position key already in ``values`` is taken to
carry its prior already (so two agents ranging to one GPS fix can share its key).

Factors used (measured in ``scripts/bench_network.py`` and the tests):
- known positions: :func:`fglocal.factors.range.batch_range_factor` / ``batch_pose_pose_range_factor``
  (one vectorised factor per agent or agent pair);
- a reference position as a variable: gtsam's C++ ``RangeFactorWithTransform3D`` (pose, point,
  body_T_sensor = the INS point) plus ``PriorFactorPoint3`` (GPS sigma per axis): about 60x cheaper
  to linearise than a Python factor per range;
- an INS point as a variable: :func:`fglocal.factors.links.range_factor_with_point_variables` plus
  ``PriorFactorPoint3`` at the INS value in the agent's frame.
"""

from __future__ import annotations

import dataclasses
import warnings

import gtsam
import numpy as np

from fglocal.core.checks import as_array, per_axis_sigmas, require, require_problem
from fglocal.core.problem import MIN_UNIQUE_MEASUREMENTS, RangeProblem
from fglocal.errors import InputError, ProblemError
from fglocal.factors.arguments import as_key, as_points, as_ranges
from fglocal.factors.links import batch_pose_pose_range_factor, range_factor_with_point_variables
from fglocal.factors.range import batch_range_factor, range_factor_to_point
from fglocal.pipeline.result import AgentResult, Status


def _range_sigmas(value, n: int, where: str) -> np.ndarray:
    sigma = as_array(value, f"{where}: sigma_m", (None,) if np.ndim(value) else (), "range sigmas [m]")
    sigma = np.broadcast_to(sigma, (n,)) if sigma.ndim == 0 else sigma
    if sigma.shape != (n,) or np.any(sigma <= 0):
        raise InputError(f"{where}: sigma_m must be one positive range sigma [m] or one per range ({n}), got shape {sigma.shape}")
    return sigma


def _require_graph(graph, values, where: str) -> None:
    require(graph, gtsam.NonlinearFactorGraph, f"{where}: graph", "the caller's gtsam.NonlinearFactorGraph")
    require(values, gtsam.Values, f"{where}: values", "the caller's gtsam.Values")


def initial_pose(problem: RangeProblem, refine: bool = True) -> gtsam.Pose3:
    """An initial ``world_T_local`` for one agent from its ranges alone: the paper's SDP
    (Sec. III-A/B), then, when ``refine``, Levenberg-Marquardt on the same ranges.

    Raises:
        ProblemError: fewer than 7 ranges (the SDP's answer would not be unique, paper Sec. II-B).
        SolverError: the SDP failed.
        InputError: ``problem`` is not a RangeProblem.
    """
    from fglocal.initialization.sdp import sdp_initialize
    from fglocal.pipeline.refine import refine_lm

    require_problem(problem, "initial_pose")
    if problem.num_measurements < MIN_UNIQUE_MEASUREMENTS:
        raise ProblemError(f"agent {problem.agent!r}: {problem.num_measurements} ranges cannot give a unique initial pose; "
                           f"give {MIN_UNIQUE_MEASUREMENTS} or more, or pass initial=")
    estimate = sdp_initialize(problem)
    if refine:
        refinement, _ = refine_lm(problem, estimate)
        return gtsam.Pose3(gtsam.Rot3(refinement.world_R_local), np.asarray(refinement.world_t_local, dtype=float))
    return gtsam.Pose3(gtsam.Rot3(estimate.world_R_local), np.asarray(estimate.world_t_local, dtype=float))


@dataclasses.dataclass(frozen=True)
class PoseSeed:
    """A pose to seed a caller's graph with, and what fglocal's pipeline says about it.

    Attributes:
        pose_key: the caller's key the seed is for.
        world_T_local: the estimate (``gtsam.Pose3``); for an ``unobservable`` result its least-cost
            fit (a starting value, not an estimate the data determine); None when none was computed.
        status, status_reason: the pipeline's verdict and its sentence ("" when ok).
        covariance: gtsam's 6x6 marginal of ``world_T_local`` (right tangent, [omega rad, v m] in the
            local frame: world_T_local * Exp(xi)), or None when the data do not determine it.
        prior: a ``gtsam.PriorFactorPose3`` on ``pose_key`` at the estimate with ``covariance``,
            ready to add, when the status is ``ok``; else None (an ambiguous pose's covariance
            describes only one of the minima that fit: ``prior_factor()`` builds it anyway).
        result: the full :class:`fglocal.AgentResult` (alternatives, findings, region).
    """

    pose_key: int
    world_T_local: gtsam.Pose3 | None
    status: Status
    status_reason: str
    covariance: np.ndarray | None
    prior: gtsam.PriorFactorPose3 | None
    result: AgentResult

    def prior_factor(self, pose_key: int | None = None) -> gtsam.PriorFactorPose3:
        """``PriorFactorPose3`` at the estimate with its marginal covariance, whatever the status."""
        if self.world_T_local is None or self.covariance is None:
            raise ProblemError(f"agent {self.result.agent!r} is {self.status.value}: no covariance to build a prior from "
                               f"({self.status_reason}); seed the pose with world_T_local and no prior")
        key = self.pose_key if pose_key is None else as_key(pose_key, "pose_key", "prior_factor")
        return gtsam.PriorFactorPose3(key, self.world_T_local, gtsam.noiseModel.Gaussian.Covariance(np.asarray(self.covariance, dtype=float)))


def seed_pose(problem: RangeProblem, pose_key: int, params=None) -> PoseSeed:
    """Seed ``pose_key`` of a caller's graph from one agent's ranges: fglocal's whole pipeline
    (:func:`fglocal.solve_agent`: SDP, multi-start search, LM, marginals, status), returned as the
    pose, its status, its covariance and a ready prior factor (ok only).

    Args:
        problem: the agent's ranges (a :class:`fglocal.RangeProblem`).
        pose_key: the caller's key of the agent's ``world_T_local`` (Pose3).
        params: :class:`fglocal.SolveParams` (default: the pipeline's defaults, 6 DOF).
    """
    from fglocal.pipeline.params import SolveParams
    from fglocal.pipeline.solve import solve_rigid

    key = as_key(pose_key, "pose_key", "seed_pose")
    params = SolveParams() if params is None else params
    if not isinstance(params, SolveParams):
        raise InputError(f"seed_pose: params must be a fglocal.SolveParams, got {type(params).__name__}")
    if params.model.name != "6dof":
        raise InputError(f"seed_pose: params.model is {params.model.name!r}; a Pose3 seed needs the 6dof model "
                         "(use solve_agent and model_range_factor for the others)")
    result = solve_rigid(problem, params)
    pose = result.world_T_local if result.world_T_local is not None else result.best_fit_world_T_local
    covariance = None if result.covariance is None else np.asarray(result.covariance, dtype=float)
    seed = PoseSeed(key, pose, result.status, result.status_reason, covariance, None, result)
    if result.status == Status.OK and pose is not None and covariance is not None:
        seed = dataclasses.replace(seed, prior=seed.prior_factor())
    return seed


def _range_noise(sigma_m) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Unit.Create(1) if sigma_m is None else gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_m))


def _point_sigmas(value, keys, n: int, name: str, keys_name: str) -> tuple[np.ndarray, list]:
    """Per-row (n, 3) sigmas and keys; rows of zeros are exact (no variable)."""
    if value is None:
        return np.zeros((n, 3)), [None] * n
    sigma = per_axis_sigmas(value, name, n, "fglocal.pipeline.integration")
    keys = list(keys) if keys is not None else None
    if keys is None or len(keys) != n:
        raise InputError(f"{name} needs {keys_name}: one key per range (the caller's gtsam keys; repeat a key to share a position)")
    return sigma, keys


def _add_position_variable(graph, values, key: int, position: np.ndarray, sigma: np.ndarray, added: set) -> None:
    if values.exists(key) or key in added:
        return
    graph.add(gtsam.PriorFactorPoint3(key, position, gtsam.noiseModel.Diagonal.Sigmas(sigma)))
    values.insert(key, gtsam.Point3(position))
    added.add(key)


def add_reference_ranges(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, pose_key: int, problem: RangeProblem, *,
                         initial: gtsam.Pose3 | None = None, insert_initial: bool = True,
                         gps_sigma_m=None, reference_point_keys=None,
                         ins_sigma_m=None, local_point_keys=None) -> gtsam.Pose3 | None:
    """Add one agent's ranges to the reference to ``graph`` (and its initial pose to ``values``).

    Args:
        graph, values: the caller's graph and values; appended to, never cleared.
        pose_key: the caller's key of the agent's ``world_T_local`` (Pose3).
        problem: the ranges (reference positions in world coordinates, INS points in the agent's
            frame, ranges, range sigmas [m]; unit weights when ``problem.sigma_m`` is None).
        initial: the pose to insert; default: :func:`initial_pose` (SDP + LM) of ``problem``.
        insert_initial: insert a pose when ``pose_key`` is not yet in ``values``. With fewer than 7
            ranges and no ``initial``, none is inserted (their SDP answer is not unique) and a
            warning says so: insert one yourself (e.g. from link ranges or :func:`seed_pose`).
        gps_sigma_m: 1-sigma per axis of each reference position [m] (scalar, 3 values or (N, 3);
            rows of zeros exact). Given, each reference position becomes a Point3 variable with a
            ``PriorFactorPoint3``; ``reference_point_keys`` names them (one per range).
        ins_sigma_m, local_point_keys: likewise for the agent's INS points (Point3 in its frame).

    Returns:
        The pose inserted into ``values``, or None when none was (already present, not asked for,
        or too few ranges to compute one).
    """
    _require_graph(graph, values, "add_reference_ranges")
    pose_key = as_key(pose_key, "pose_key", "add_reference_ranges")
    require_problem(problem, "add_reference_ranges")
    if initial is not None:
        require(initial, gtsam.Pose3, "add_reference_ranges: initial", "a gtsam.Pose3 (world_T_local) or None")
    n = problem.num_measurements
    ref_sigma, ref_keys = _point_sigmas(gps_sigma_m, reference_point_keys, n, "gps_sigma_m", "reference_point_keys")
    ins_sigma, ins_keys = _point_sigmas(ins_sigma_m, local_point_keys, n, "ins_sigma_m", "local_point_keys")
    ref_var, ins_var = ref_sigma[:, 0] > 0, ins_sigma[:, 0] > 0
    sigmas = problem.sigma_m
    exact = ~(ref_var | ins_var)
    if exact.any():
        rows = np.flatnonzero(exact)
        graph.add(batch_range_factor(pose_key, problem.range_m[rows], None if sigmas is None else sigmas[rows],
                                     problem.local_position_m[rows], problem.ref_position_m[rows]))
    added: set = set()
    for k in np.flatnonzero(~exact):
        noise = _range_noise(None if sigmas is None else sigmas[k])
        if ref_var[k]:
            _add_position_variable(graph, values, ref_keys[k], problem.ref_position_m[k], ref_sigma[k], added)
        if ins_var[k]:
            _add_position_variable(graph, values, ins_keys[k], problem.local_position_m[k], ins_sigma[k], added)
            graph.add(range_factor_with_point_variables(
                problem.range_m[k], noise, a_pose_key=pose_key, a_point_key=ins_keys[k],
                b_point_key=ref_keys[k] if ref_var[k] else None, b_point=None if ref_var[k] else problem.ref_position_m[k]))
        else:  # C++ factor: range from pose * body_T_sensor (the INS point) to the reference point
            graph.add(range_factor_to_point(pose_key, ref_keys[k], problem.range_m[k], noise, problem.local_position_m[k]))
    if insert_initial and not values.exists(pose_key):
        if initial is None and n < MIN_UNIQUE_MEASUREMENTS:
            warnings.warn(f"add_reference_ranges: agent {problem.agent!r} has {n} ranges (< {MIN_UNIQUE_MEASUREMENTS}): its factors were "
                          f"added but no initial value for pose_key; insert one yourself (initial=, or from other factors)", stacklevel=2)
            return None
        pose = initial if initial is not None else initial_pose(problem)
        values.insert(pose_key, pose)
        return pose
    return None


def add_link_ranges(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, a_key: int, b_key: int, a_local_m, b_local_m, range_m, sigma_m=None, *,
                    a_ins_sigma_m=None, a_point_keys=None, b_ins_sigma_m=None, b_point_keys=None) -> None:
    """Add ranges between two GPS-denied agents a and b (each end an INS point of its own agent).

    Args:
        graph, values: the caller's; ``values`` only receives INS-point variables (the poses'
            initial values are the caller's: e.g. from :func:`add_reference_ranges`).
        a_key, b_key: the caller's keys of the two agents' ``world_T_local``.
        a_local_m, b_local_m: (M, 3) INS points of a and b at each range, in their frames [m].
        range_m: (M,) distances [m]; sigma_m: (M,) or scalar range sigma [m], None for unit weights.
        a_ins_sigma_m, a_point_keys, b_ins_sigma_m, b_point_keys: the INS-noise option per end
            (see :func:`add_reference_ranges`).
    """
    where = "add_link_ranges"
    _require_graph(graph, values, where)
    a_key, b_key = as_key(a_key, "a_key", where), as_key(b_key, "b_key", where)
    ranges = as_ranges(range_m, where)
    n = len(ranges)
    a_local, b_local = as_points(a_local_m, n, "a_local_m", where), as_points(b_local_m, n, "b_local_m", where)
    sigmas = None if sigma_m is None else _range_sigmas(sigma_m, n, where)
    a_sigma, a_keys = _point_sigmas(a_ins_sigma_m, a_point_keys, n, "a_ins_sigma_m", "a_point_keys")
    b_sigma, b_keys = _point_sigmas(b_ins_sigma_m, b_point_keys, n, "b_ins_sigma_m", "b_point_keys")
    a_var, b_var = a_sigma[:, 0] > 0, b_sigma[:, 0] > 0
    exact = ~(a_var | b_var)
    if exact.any():
        rows = np.flatnonzero(exact)
        graph.add(batch_pose_pose_range_factor(a_key, b_key, ranges[rows], None if sigmas is None else sigmas[rows], a_local[rows], b_local[rows]))
    added: set = set()
    for k in np.flatnonzero(~exact):
        if a_var[k]:
            _add_position_variable(graph, values, a_keys[k], a_local[k], a_sigma[k], added)
        if b_var[k]:
            _add_position_variable(graph, values, b_keys[k], b_local[k], b_sigma[k], added)
        graph.add(range_factor_with_point_variables(
            ranges[k], _range_noise(None if sigmas is None else sigmas[k]),
            a_pose_key=a_key, a_point_key=a_keys[k] if a_var[k] else None, a_point=None if a_var[k] else a_local[k],
            b_pose_key=b_key, b_point_key=b_keys[k] if b_var[k] else None, b_point=None if b_var[k] else b_local[k]))
