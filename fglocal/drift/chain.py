"""The INS drift chain: one agent's whole run as a chain of waypoint variables (``--ins-drift``).

A rigid transform cannot follow an INS that drifts: over a 32-minute run the dead reckoning of the
CMU Plaza robot is off by 10 m RMS under the best single transform. The chain gives the frame its
own pose at every waypoint and lets it move as much as the INS's drift allows:

1. **Seed.** The run is cut into consecutive windows of ``spec.window_s``; the rigid pipeline
   (:func:`fglocal.pipeline.solve.solve_rigid`, the same model and options) solves them in time
   order until one is ``ok``; its pose and range calibration start the chain.
2. **Waypoints.** A range starts a new waypoint when ``spec.waypoint_s`` has passed since the last
   one started; every range is tied to the latest waypoint at or before it by its INS lever arm
   (:mod:`fglocal.drift.factors`: the waypoint variable is the frame re-centred there).
3. **Factors.** Between consecutive waypoints, the INS displacement with the spec's noise
   (:class:`fglocal.core.drift_spec.DriftSpec`: growing with time and distance; in the INS body axes of
   ``local_yaw_deg`` / ``local_q*`` when given); per waypoint, the model's range factors (robust
   m-estimators per range with ``--robust``); the range bias and scale, when estimated, are single
   variables of the whole graph.
4. **Growth.** The seed window is solved in batch (LM) first; the chain then grows forward from it,
   then backward to the start of the run, ``spec.growth_s`` at a time, each new waypoint started
   from its neighbour's current estimate composed with the INS displacement and each step an
   iSAM2 update; finally one LM over the whole graph and gtsam marginals.
5. **Noise.** With sigma given it is used. Otherwise the chain is solved twice: at the seed
   window's sigma, then at 1.4826 MAD of that solution's range residuals (what makes the marginals
   honest on the Plaza runs, docs/field.md).

The result is an :class:`fglocal.pipeline.result.AgentResult`: ``world_R_local``,
``world_t_local`` and ``covariance`` are the frame at the first waypoint (in time), and
``waypoints_world_m`` / ``world_sigmas.waypoint_*`` each range's own world position on the chain
and its covariance; ``drift`` holds a :class:`DriftSummary`; ``region`` the chain's 95 % region
per range (:mod:`fglocal.drift.regions`: profile likelihood-ratio walks of the waypoint positions
on the re-optimised chain; None with ``SolveParams(region=None)``, ``--no-region``).
"""

from __future__ import annotations

import dataclasses
import time

import gtsam
import numpy as np

from fglocal.core.drift_spec import DriftSpec
from fglocal.core.findings import Code, Finding
from fglocal.core.keys import bias_key, scale_key, waypoint_key
from fglocal.core.measurement import residuals
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import rz, skew
from fglocal.drift.factors import between_noise, pose3_between_factor, yaw_between_factor
from fglocal.drift.regions import ChainView, DriftRegion, drift_region
from fglocal.errors import InputError, ProblemError
from fglocal.factors.model import model_range_factor, model_range_factors
from fglocal.models import Model, Pose6
from fglocal.pipeline.determination import weak_findings
from fglocal.pipeline.drift_summary import DriftSummary
from fglocal.pipeline.lm import RefineSettings, optimize_lm
from fglocal.pipeline.refine import Refinement
from fglocal.pipeline.result import AgentResult, CalibrationPart, DiagnosticsPart, FitPart, PosePart, Status, UncertaintyPart
from fglocal.pipeline.robust import is_outlier, robust_noise_model
from fglocal.pipeline.status import decide_status
from fglocal.pipeline.uncertainty import WorldSigmas

#: Normal-consistency factor of the median absolute deviation.
MAD_TO_SIGMA = 1.4826
#: iSAM2 relinearises a variable whose update exceeds this (its tangent units).
RELINEARIZE_THRESHOLD = 0.01
#: The final LM over the whole chain: relative cost decrease at which it stops, and its iteration cap.
FINAL_REL_TOL, FINAL_MAX_ITERATIONS = 1e-6, 100
#: LM on the seed segment before it enters iSAM2 (as gtsam's Plaza example initializes its batch).
SEED_REL_TOL = 1e-4


def check_drift_input(problem: RangeProblem, params) -> None:
    """Refuse, before any work, what the drift chain cannot use (one line naming the field and the fix)."""
    spec, model = params.ins_drift, params.model
    agent = problem.agent
    if problem.time_s is None:
        raise InputError(f"agent {agent!r}: --ins-drift needs the time of every range; add a 't' column [s]")
    if problem.local_quaternion_wxyz is not None and model.ins_attitude != "quaternion":
        raise InputError(f"agent {agent!r}: the quaternion columns local_qw..local_qz give a 6-DOF attitude; use --model 6dof, or give "
                         "local_yaw_deg for --model " + model.name)
    if problem.local_yaw_deg is not None and model.ins_attitude != "yaw":
        raise InputError(f"agent {agent!r}: local_yaw_deg is an INS heading for --model planar or 4dof; for --model 6dof give the attitude "
                         "as local_qw, local_qx, local_qy, local_qz")
    if spec.lateral != 1.0 and problem.local_yaw_deg is None and problem.local_quaternion_wxyz is None:
        raise InputError(f"agent {agent!r}: --ins-drift lateral={spec.lateral:g} needs the INS body axes; add local_yaw_deg (planar, 4dof) or "
                         "local_qw..local_qz (6dof), or drop lateral")


# --- geometry of the chain ---------------------------------------------------------------------------------


def _translation_projector(model: Model) -> np.ndarray:
    """P with s(l) = P l: the part of an INS point the frame's translation absorbs (3x3 projector)."""
    b_t = model.basis(np.eye(3))[3:]
    return b_t @ np.linalg.pinv(b_t)


def _translation_dims(model: Model) -> int:
    basis = model.basis(np.eye(3))
    return int(sum(1 for j in range(model.dof) if not np.any(basis[:3, j])))


def waypoint_starts(time_s: np.ndarray, spacing_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(rows that start a waypoint, the waypoint of every row) for time-sorted ``time_s``."""
    starts: list[int] = []
    attach = np.empty(len(time_s), dtype=int)
    for k, t in enumerate(time_s):
        if not starts or t - time_s[starts[-1]] >= spacing_s:
            starts.append(k)
        attach[k] = len(starts) - 1
    return np.array(starts), attach


def _body_axes(problem: RangeProblem, rows: np.ndarray) -> np.ndarray | None:
    """(len(rows), 3, 3) local_R_body at the rows, or None without orientation columns."""
    if problem.local_yaw_deg is not None:
        return np.array([rz(np.radians(problem.local_yaw_deg[k])) for k in rows])
    if problem.local_quaternion_wxyz is not None:
        return np.array([gtsam.Rot3.Quaternion(*problem.local_quaternion_wxyz[k]).matrix() for k in rows])
    return None


@dataclasses.dataclass
class _Chain:
    """The chain's fixed data: waypoints, lever arms, displacements and noise."""

    problem: RangeProblem  # time-sorted
    model: Model
    spec: DriftSpec
    starts: np.ndarray
    attach: np.ndarray
    lever: np.ndarray  # (N, 3) o_k = l_k - s(l_i)
    shift: np.ndarray  # (M, 3) s(l_i) of each waypoint
    world_centre: np.ndarray
    body: np.ndarray | None

    @property
    def time_s(self) -> np.ndarray:
        assert self.problem.time_s is not None  # checked by check_drift_input
        return self.problem.time_s

    @classmethod
    def build(cls, problem: RangeProblem, model: Model, spec: DriftSpec) -> _Chain:
        assert problem.time_s is not None  # checked by check_drift_input
        starts, attach = waypoint_starts(problem.time_s, spec.waypoint_s)
        projector = _translation_projector(model)
        shift = problem.local_position_m[starts] @ projector.T
        lever = problem.local_position_m - shift[attach]
        centre = projector @ problem.ref_position_m.mean(axis=0)
        return cls(problem, model, spec, starts, attach, lever, shift, centre, _body_axes(problem, starts))

    @property
    def size(self) -> int:
        return len(self.starts)

    def rows(self, i: int) -> np.ndarray:
        return np.flatnonzero(self.attach == i)

    def between(self, i: int) -> tuple[np.ndarray, float, float]:
        """(dl, dt [s], distance [m]) from waypoint i to i + 1."""
        a, b = self.starts[i], self.starts[i + 1]
        local = self.problem.local_position_m
        return self.shift[i + 1] - self.shift[i], float(self.time_s[b] - self.time_s[a]), float(np.linalg.norm(local[b] - local[a]))

    def between_factor(self, i: int):
        dl, dt, distance = self.between(i)
        sigma_t, sigma_r = self.spec.between_sigmas(dt, distance)
        dims = _translation_dims(self.model)
        noise = between_noise(sigma_r, self.model.dof - dims, sigma_t, dims, self.spec.lateral, None if self.body is None else self.body[i])
        if isinstance(self.model, Pose6):
            return pose3_between_factor(waypoint_key(i), waypoint_key(i + 1), dl, noise)
        return yaw_between_factor(waypoint_key(i), waypoint_key(i + 1), dl[:dims] if dims == 2 else dl, noise)


# --- one solve of the chain --------------------------------------------------------------------------------


@dataclasses.dataclass
class _Solved:
    values: gtsam.Values
    graph: gtsam.NonlinearFactorGraph
    iterations: int
    initial_cost: float
    final_cost: float
    converged: bool
    stop_reason: str
    seconds: dict


def _range_factors(chain: _Chain, i: int, sigma, robust: str | None, robust_k: float | None, keys: dict) -> list:
    rows = chain.rows(i)
    problem = chain.problem
    ref = problem.ref_position_m[rows] - chain.world_centre
    sigma_rows = np.broadcast_to(np.asarray(sigma, dtype=float), (problem.num_measurements,))[rows]
    if robust is None:
        return [model_range_factor(chain.model, waypoint_key(i), problem.range_m[rows], sigma_rows, chain.lever[rows], ref, **keys)]
    noises = [robust_noise_model(robust, s, robust_k) for s in sigma_rows]
    return model_range_factors(chain.model, waypoint_key(i), problem.range_m[rows], noises, chain.lever[rows], ref, **keys)


def _segments(chain: _Chain, seed_rows: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """(seed waypoints, forward segments, backward segments nearest first) of ``growth_s`` each."""
    t = chain.time_s[chain.starts]
    seed_wp = np.unique(chain.attach[seed_rows])
    first, last = seed_wp[0], seed_wp[-1]
    step = chain.spec.growth_s

    def group(index: np.ndarray, origin: float, sign: float) -> list[np.ndarray]:
        steps = np.floor(sign * (t[index] - origin) / step)
        return [index[steps == k] for k in np.unique(steps)]  # np.unique sorts: nearest the seed first

    return seed_wp, group(np.arange(last + 1, chain.size), t[last], 1.0), group(np.arange(first - 1, -1, -1), t[first], -1.0)


def _solve_chain(chain: _Chain, seed: AgentResult, seed_rows: np.ndarray, sigma: np.ndarray | float, params) -> _Solved:
    """Seed, grow (iSAM2), final LM: the chain's maximum-likelihood estimate at range noise ``sigma``."""
    model, calibration = chain.model, params.calibration
    keys = {"bias_key": bias_key(0) if calibration.bias else None, "scale_key": scale_key(0) if calibration.scale else None}
    assert seed.world_R_local is not None  # an ok seed has a pose
    rotation, translation = seed.world_R_local, np.asarray(seed.world_t_local, dtype=float)
    seconds: dict = {}
    started = time.perf_counter()
    graph = gtsam.NonlinearFactorGraph()
    isam_params = gtsam.ISAM2Params()
    isam_params.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
    isam = gtsam.ISAM2(isam_params)
    seed_wp, forward, backward = _segments(chain, seed_rows)

    # the seed window, from the rigid solution, in batch
    factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for name, key in (("bias", keys["bias_key"]), ("scale", keys["scale_key"])):
        if key is not None:
            values.insert(key, np.array([seed.range_bias_m if name == "bias" else seed.range_scale], dtype=float))
    for i in seed_wp:
        values.insert(waypoint_key(i), model.to_value(rotation, rotation @ chain.shift[i] + translation - chain.world_centre))
        for factor in _range_factors(chain, i, sigma, params.robust, params.robust_k, keys):
            factors.add(factor)
        if i > seed_wp[0]:
            factors.add(chain.between_factor(i - 1))
    values = optimize_lm(factors, values, RefineSettings(relative_error_tol=SEED_REL_TOL, absolute_error_tol=0.0)).values
    isam.update(factors, values)
    graph.push_back(factors)
    estimate = isam.calculateEstimate()
    seconds["seed_lm"] = time.perf_counter() - started

    # grow forward, then backward, one segment at a time
    grown = time.perf_counter()
    for direction, segments in ((1, forward), (-1, backward)):
        for segment in segments:
            factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for i in segment:
                neighbour = i - direction
                key = waypoint_key(neighbour)
                rot_n, t_n = model.from_values(values if values.exists(key) else estimate, key)
                dl = chain.between(min(i, neighbour))[0]
                values.insert(waypoint_key(i), model.to_value(rot_n, t_n + direction * (rot_n @ dl)))
                factors.add(chain.between_factor(min(i, neighbour)))
                for factor in _range_factors(chain, i, sigma, params.robust, params.robust_k, keys):
                    factors.add(factor)
            isam.update(factors, values)
            graph.push_back(factors)
            estimate = isam.calculateEstimate()
    seconds["grow"] = time.perf_counter() - grown

    final = time.perf_counter()
    outcome = optimize_lm(graph, estimate, RefineSettings(max_iterations=FINAL_MAX_ITERATIONS, relative_error_tol=FINAL_REL_TOL, absolute_error_tol=0.0))
    seconds["final_lm"] = time.perf_counter() - final
    return _Solved(outcome.values, graph, outcome.iterations, outcome.initial_cost, outcome.final_cost, outcome.converged, outcome.stop_reason, seconds)


def _positions(chain: _Chain, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rotations (M, 3, 3), translations (M, 3) of the waypoints, world position of every row (N, 3))."""
    model = chain.model
    rotations, translations = zip(*(model.from_values(values, waypoint_key(i)) for i in range(chain.size)))
    rotations, translations = np.array(rotations), np.array(translations)
    rot_rows = rotations[chain.attach]
    world = np.einsum("nij,nj->ni", rot_rows, chain.lever) + translations[chain.attach] + chain.world_centre
    return rotations, translations, world


def _residuals(chain: _Chain, world: np.ndarray, bias: float, scale: float) -> np.ndarray:
    dist = np.linalg.norm(world - chain.problem.ref_position_m, axis=1)
    return residuals(dist, bias, scale, chain.problem.range_m)


def _calibration_values(values: gtsam.Values, calibration) -> tuple[float, float]:
    bias = float(values.atVector(bias_key(0))[0]) if calibration.bias else 0.0
    scale = float(values.atVector(scale_key(0))[0]) if calibration.scale else 0.0
    return bias, scale


# --- the solve -------------------------------------------------------------------------------------------


def _seed(problem: RangeProblem, params) -> tuple[AgentResult | None, np.ndarray | None, int, int, int, list[str]]:
    """(the first ok window's rigid result - else the first weak one's: one minimum the chain's
    ranges may yet determine -, its rows, its index, windows, windows tried, the statuses seen)."""
    from fglocal.pipeline.solve import solve_rigid

    # the chain uses the seed's pose, not its region; the accuracy required is the chain's to meet
    rigid = dataclasses.replace(params, ins_drift=None, region=None, accuracy_m=None)
    t = problem.time_s
    assert t is not None  # checked by check_drift_input
    window = params.ins_drift.window_s
    index = np.floor((t - t[0]) / window).astype(int)
    windows = int(index[-1]) + 1
    tried, seen, weak = 0, [], None
    for w in np.unique(index):
        rows = np.flatnonzero(index == w)
        if len(rows) < rigid.min_unique:
            continue
        tried += 1
        try:
            result = solve_rigid(problem.subset(rows), rigid)
        except (InputError, ProblemError) as exc:  # a window the rigid pipeline refuses (a stationary agent)
            seen.append(f"window {w}: {str(exc).split(';')[0]}")
            continue
        if result.status == Status.OK:
            return result, rows, int(w), windows, tried, seen
        if result.status == Status.WEAK and weak is None:
            weak = (result, rows, int(w))
        seen.append(f"window {w}: {result.status.value}")
    if weak is not None:
        return weak[0], weak[1], weak[2], windows, tried, seen
    return None, None, -1, windows, tried, seen


def _known_seed(problem: RangeProblem, params, frame: tuple[np.ndarray, np.ndarray]):
    """``_seed``'s outputs for a frame known over the first window (its rows, window 0)."""
    t = problem.time_s
    assert t is not None  # checked by check_drift_input
    index = np.floor((t - t[0]) / params.ins_drift.window_s).astype(int)
    rows = np.flatnonzero(index == 0)
    rot, trans = np.asarray(frame[0], dtype=float), np.asarray(frame[1], dtype=float)
    seed = AgentResult.compose(problem.agent, Status.OK, "", num_measurements=len(rows), model=params.model.name, dof=params.dof,
                               pose=PosePart(rot, trans, problem.local_position_m[rows]),
                               calibration=CalibrationPart(params.estimate_bias, 0.0, None, params.estimate_scale, 0.0, None),
                               diagnostics=DiagnosticsPart(init_method="given"))
    return seed, rows, 0, int(index[-1]) + 1, 0, []


def solve_drift(problem: RangeProblem, params, known_frame: tuple[np.ndarray, np.ndarray] | None = None) -> AgentResult:
    """The agent's run as a drift chain (see the module docstring); ``params.ins_drift`` its spec.

    ``known_frame``: (R, T) of the frame over the first window when it is known (planning's assumed
    transform): the chain starts from it there instead of searching the windows for a seed."""
    started = time.perf_counter()
    check_drift_input(problem, params)
    spec: DriftSpec = params.ins_drift
    assert problem.time_s is not None  # checked by check_drift_input
    order = np.argsort(problem.time_s, kind="stable")
    sorted_problem = problem.subset(order)
    if known_frame is None:
        seed, seed_rows, seed_index, windows, tried, seen = _seed(sorted_problem, params)
    else:
        seed, seed_rows, seed_index, windows, tried, seen = _known_seed(sorted_problem, params, known_frame)
    if seed is None:
        reason = (f"no {spec.window_s:g} s window is solvable on its own ({'; '.join(seen[:4]) or 'every window has too few ranges'}), so the "
                  f"drift chain has nothing to start from; give longer windows (--ins-drift window=...) or solve without --ins-drift")
        return AgentResult.failed(problem.agent, reason, problem.num_measurements, timings_s={"total": time.perf_counter() - started},
                                  model=params.model.name, dof=params.dof, status=Status.UNOBSERVABLE,
                                  findings=(Finding(Code.NO_SEED_WINDOW, reason),))
    assert seed_rows is not None
    seed_seconds = time.perf_counter() - started
    chain = _Chain.build(sorted_problem, params.model, spec)
    try:
        return _solve_and_report(problem, params, chain, sorted_problem, seed, seed_rows, seed_index, windows, tried, order, started, seed_seconds)
    except RuntimeError as exc:  # gtsam: iSAM2's undamped step on a chain its ranges do not pin (seen: 6-DOF waypoints, one range each)
        detail = (str(exc).strip().splitlines() or ["indeterminant linear system"])[0]
        reason = (f"the drift chain's linear system is singular ({detail}): its ranges do not pin every waypoint; give more ranges per "
                  "waypoint (--ins-drift waypoint=... longer), tighter drift (time=..., heading=...), or solve without --ins-drift")
        return AgentResult.failed(problem.agent, reason, problem.num_measurements, timings_s={"total": time.perf_counter() - started},
                                  model=params.model.name, dof=params.dof, status=Status.UNOBSERVABLE,
                                  findings=(Finding(Code.SINGULAR_INFORMATION, reason),))


def _solve_and_report(problem, params, chain: _Chain, sorted_problem: RangeProblem, seed: AgentResult, seed_rows, seed_index, windows, tried,
                      order, started, seed_seconds) -> AgentResult:
    """Solve the chain at the range sigma given, or estimate it in a second pass (MAD of the first); then the result."""
    calibration = params.calibration
    sigma: np.ndarray | float
    if sorted_problem.sigma_m is not None:
        sigma, passes = sorted_problem.sigma_m, 1
        solved = _solve_chain(chain, seed, seed_rows, sigma, params)
    else:
        first = _solve_chain(chain, seed, seed_rows, seed.sigma_m if seed.sigma_m is not None else 1.0, params)
        _, _, world = _positions(chain, first.values)
        r = _residuals(chain, world, *_calibration_values(first.values, calibration))
        sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r)))), 1e-9 * float(np.mean(problem.range_m)))
        solved, passes = _solve_chain(chain, seed, seed_rows, sigma, params), 2
        solved.seconds = {k: solved.seconds.get(k, 0.0) + first.seconds.get(k, 0.0) for k in set(solved.seconds) | set(first.seconds)}
    return _result(problem, params, chain, solved, seed, seed_rows, seed_index, windows, tried, sigma, passes, order, started, seed_seconds)


def _result(problem, params, chain: _Chain, solved: _Solved, seed: AgentResult, seed_rows, seed_index, windows, tried, sigma, passes,
            order, started, seed_seconds) -> AgentResult:
    model, calibration = chain.model, params.calibration
    rotations, translations, world_sorted = _positions(chain, solved.values)
    bias, scale = _calibration_values(solved.values, calibration)
    findings: list[Finding] = []
    converged, reason = solved.converged, solved.stop_reason
    if not converged:
        findings.append(Finding(Code.REFINEMENT_CAP, f"the drift chain's final LM {reason}"))
    marginals_started = time.perf_counter()
    per_waypoint, joint, bias_var, scale_var = None, None, None, None
    try:
        marginals = gtsam.Marginals(solved.graph, solved.values)
        per_waypoint = [marginals.marginalCovariance(waypoint_key(i)) for i in range(chain.size)]
        keys = [waypoint_key(0)] + [k for k, free in ((bias_key(0), calibration.bias), (scale_key(0), calibration.scale)) if free]
        joint = marginals.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
        extra = dict(zip(calibration.names, np.diagonal(joint)[model.dof:]))
        bias_var, scale_var = extra.get("bias"), extra.get("scale")
    except RuntimeError as exc:  # gtsam: indeterminant linear system
        detail = (str(exc).strip().splitlines() or ["indeterminant linear system"])[0]
        findings.append(Finding(Code.SINGULAR_INFORMATION, f"the drift chain's information matrix is numerically singular ({detail}); "
                                "the ranges do not pin every waypoint: loosen --ins-drift or give more ranges"))
    marginals_seconds = time.perf_counter() - marginals_started
    status, status_reason = decide_status(findings)
    determined = status != Status.UNOBSERVABLE
    inverse = np.empty_like(order)
    inverse[order] = np.arange(len(order))
    world = world_sorted[inverse]
    residuals = _residuals(chain, world_sorted, bias, scale)[inverse]
    # the frame at the first waypoint: T_0 = t_0 + c_w - R_0 s(l_0); its covariance through the re-centring map
    r0 = rotations[0]
    t0 = translations[0] + chain.world_centre - r0 @ chain.shift[0]
    model_cov = covariance = sigmas = region = None
    region_seconds = 0.0
    if per_waypoint is not None and determined:
        transform = model.world_parameter_map(r0, chain.shift[0])
        model_cov = transform @ per_waypoint[0] @ transform.T
        covariance = model.pose_covariance(r0, model_cov)
        sigmas = _world_sigmas(chain, rotations, per_waypoint, covariance, r0, inverse)
        region_started = time.perf_counter()
        if params.region is not None:
            region = _region(chain, solved, per_waypoint, sigmas, order, inverse, world_sorted, sigma, bias, scale, params, problem.sigma_known, findings)
        region_seconds = time.perf_counter() - region_started
        # determined well enough? on the region (or the per-waypoint marginals without one)
        findings += weak_findings(region, sigmas, problem, model.waypoint_dims, model.heights_known, params.accuracy_m)
        status, status_reason = decide_status(findings)
    sigma_ref = np.asarray(sigma, dtype=float)
    outliers = None
    if params.robust is not None:
        limit = params.outlier_sigma * (sigma_ref[inverse] if sigma_ref.ndim else sigma_ref)
        outliers = tuple(bool(x) for x in is_outlier(residuals, limit, params.one_sided))
    timings = {"seed": seed_seconds, **{k: v for k, v in solved.seconds.items()}, "marginals": marginals_seconds, "region": region_seconds,
               "total": time.perf_counter() - started}
    t_sorted = chain.time_s
    summary = DriftSummary(chain.spec, seed_index, (float(t_sorted[seed_rows[0]]), float(t_sorted[seed_rows[-1]])), seed.status.value, windows, tried,
                           chain.size, float(np.mean(sigma_ref)), passes,
                           "local_yaw_deg" if problem.local_yaw_deg is not None else ("quaternion" if problem.local_quaternion_wxyz is not None else None),
                           solved.iterations, converged, timings)
    refinement = Refinement(r0, t0, f"{model.lm_method}_drift", solved.iterations, solved.initial_cost, solved.final_cost, converged, reason,
                            timings["final_lm"], bias, scale)
    unit = sigma_ref if problem.sigma_known else 1.0
    return AgentResult.compose(
        problem.agent, status, status_reason, num_measurements=problem.num_measurements, model=model.name, dof=params.dof,
        pose=PosePart(r0, t0, problem.local_position_m, world), drift=summary,
        fit=FitPart(residuals, np.broadcast_to(unit, (problem.num_measurements,))[inverse], float(np.mean(sigma_ref)), not problem.sigma_known, outliers),
        calibration=CalibrationPart(params.estimate_bias, bias, bias_var, params.estimate_scale, scale, scale_var),
        uncertainty=UncertaintyPart(covariance, model_cov, sigmas, region),
        diagnostics=DiagnosticsPart(tuple(findings), initial=seed.initial, refinement=refinement, timings_s=timings, num_starts=seed.num_starts,
                                    init_method=f"drift seed ({seed.init_method})", robust=params.robust, robust_k_sigma=params.robust_k_sigma))


def _region(chain: _Chain, solved: _Solved, per_waypoint, sigmas, order, inverse, world_sorted, sigma, bias, scale, params, sigma_known: bool,
            findings: list) -> DriftRegion | None:
    """The chain's region_95 (:mod:`fglocal.drift.regions`), its non_gaussian finding; a numerical failure is a warning, no region."""
    from fglocal.pipeline.solve import non_gaussian_finding

    view = _view(chain, solved, per_waypoint, sigmas, order, inverse, world_sorted, sigma, bias, scale, params.calibration)
    try:
        region = drift_region(view, params.region.level, not sigma_known)
    except (RuntimeError, np.linalg.LinAlgError) as exc:  # gtsam: an indeterminant reduced chain; a covariance not positive
        detail = (str(exc).strip().splitlines() or ["numerical failure"])[0]
        findings.append(Finding(Code.REGION_FAILED, f"the drift chain's 95 % region could not be computed ({detail}); quote the marginal ellipses "
                                "(waypoints[].sigma_m) or solve with --no-region"))
        return None
    finding = non_gaussian_finding(region)
    if finding is not None:
        findings.append(finding)
    return region


def _view(chain: _Chain, solved: _Solved, per_waypoint, sigmas: WorldSigmas, order, inverse, world_sorted, sigma, bias, scale, calibration) -> ChainView:
    """What :func:`fglocal.drift.regions.drift_region` needs of the solved chain (rows time-sorted)."""
    problem = chain.problem
    los = world_sorted - problem.ref_position_m
    keys = tuple(k for k, free in ((bias_key(0), calibration.bias), (scale_key(0), calibration.scale)) if free)
    return ChainView(chain.model, solved.graph, solved.values, chain.size, chain.attach, chain.time_s[chain.starts], chain.world_centre, chain.shift[0],
                     keys, per_waypoint, sigmas.waypoint_covariance_m2[order], world_sorted, len(keys),
                     los / np.linalg.norm(los, axis=1, keepdims=True), np.broadcast_to(np.asarray(sigma, dtype=float), (problem.num_measurements,)),
                     bias, scale, inverse)


def _world_sigmas(chain: _Chain, rotations, per_waypoint, covariance, r0, inverse) -> WorldSigmas:
    """World-axis sigmas: T and the rotation of the first waypoint's frame; each row's own position.

    Row k on waypoint i: p_k = R_i o_k + t_i, and a step delta of the waypoint's parameters moves it by
    (-R_i [o_k]x B_omega + B_t) delta (B the model's basis), so C_k = J C_i J^T.
    """
    model = chain.model
    cov_t = r0 @ covariance[3:, 3:] @ r0.T
    cov_r = r0 @ covariance[:3, :3] @ r0.T
    rows = np.empty((chain.problem.num_measurements, 3, 3))
    for i in range(chain.size):
        index = chain.rows(i)
        basis = model.basis(rotations[i])
        jac = -np.einsum("ij,njk,kl->nil", rotations[i], skew(chain.lever[index]), basis[:3]) + basis[3:][None]
        rows[index] = np.einsum("nij,jk,nlk->nil", jac, per_waypoint[i], jac)
    rows = rows[inverse]
    diag = lambda c: np.sqrt(np.maximum(np.diagonal(c, axis1=-2, axis2=-1), 0.0))  # noqa: E731
    return WorldSigmas(diag(cov_t), np.degrees(diag(cov_r)), diag(rows), rows)
