"""Ranges one at a time: :class:`RangeTracker` keeps each agent's estimate current as ranges arrive.

Each agent of a star (keyed by its name) moves through three phases:

1. *buffering*: fewer ranges than the pipeline can solve (``check_solvable``: the model's
   ``min_solvable``, trajectories that move); the step reports ``buffering`` with that reason.
2. *full solve*: :func:`fglocal.pipeline.solve.solve_rigid` (SDP or yaw search, multi-start search,
   gtsam LM, alternatives, status) on every range so far. It runs on the first solvable range, when
   a range is surprising, when the likelihood-ratio verdict on the tracked minima could change, and
   on a schedule (each time N has grown by ``resolve_growth``).
3. *cheap update*: LM on the agent's batch cost, warm-started from the previous estimate (and
   from each alternative of an ``ambiguous`` solve): by default the search's compiled LM with the
   marginal from J^T W J (:mod:`fglocal.online.update`), or (``engine="gtsam"``, for comparison)
   gtsam LM on the batch factor and the gtsam marginal.

A range k is *surprising* when its normalised innovation at the current estimate,
nu = (d_k - d_hat_k) / sqrt(J_k Sigma J_k^T + sigma_k^2) (J_k the range's row of the paper's MLE
Jacobian, Sigma the pose marginal), exceeds ``surprise_sigma``. The status of a cheap update is
the status of the last full solve: an ``ambiguous`` solve stays ambiguous until a full solve says
otherwise (cheap updates never turn it ok), and an unobservable one reports no pose. Every step's
``status_reason`` is its own: a step that ran no full solve names the full solve (row, N) whose
verdict it carries and what it did itself (the likelihood-ratio p of its own cheap update).
``finalize`` runs the batch pipeline with the caller's parameters on all the data, so the final
result is the batch result; ``final_step`` gives it as the agent's last :class:`TrackStep`.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import gtsam
import numpy as np

from fglocal.core import measurement
from fglocal.core.checks import shown
from fglocal.core.measurement import range_geometry
from fglocal.core.normalization import Normalization
from fglocal.core.options import TrackerEngine
from fglocal.core.problem import MAX_ABS_COORDINATE_M, MIN_RELATIVE_SIGMA, RangeProblem
from fglocal.errors import InputError, ProblemError
from fglocal.factors.arguments import positive_number
from fglocal.online.update import Minimum, joint_covariance, pose_covariance, range_prediction_variance, refine_minima
from fglocal.pipeline.ambiguity import likelihood_ratio_close
from fglocal.pipeline.lm import RefineSettings
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.refine import AgentGraph
from fglocal.pipeline.result import AgentResult, Status
from fglocal.pipeline.search import same_minimum
from fglocal.pipeline.solve import check_solvable, solve_rigid

#: Default of ``surprise_sigma``: a range beyond this many predicted sigmas triggers a full solve
#: (two-sided Gaussian tail 6e-5: about one false alarm in 16,000 ranges).
SURPRISE_SIGMA = 4.0
#: Default of ``resolve_growth``: a full solve each time N has grown by this factor (doubling).
RESOLVE_GROWTH = 2.0
#: Default of ``unresolved_growth``: after a full solve without a pose (unobservable, failed), the
#: next full solve once N has grown by this factor (the geometry may change with every range).
UNRESOLVED_GROWTH = 1.25
#: Cheap updates: few LM iterations suffice from the previous estimate (one new range moves it little).
CHEAP_ITERATIONS = 20
#: gtsam's LM for ``engine="gtsam"`` (looser than the pipeline's: it starts at the previous minimum).
CHEAP_REFINE = RefineSettings(max_iterations=CHEAP_ITERATIONS, relative_error_tol=1e-6, absolute_error_tol=1e-4)

#: What made a step a full solve, or what the step was.
TRIGGERS = ("buffering", "first", "schedule", "surprise", "verdict", "held", "cheap", "final")


@dataclasses.dataclass(frozen=True)
class TrackStep:
    """The tracker's answer after one range.

    Attributes:
        agent: the agent the range belongs to.
        row: 0-based index of this range among every range added to the tracker.
        t: the range's time [s], or None.
        num_measurements: ranges of this agent so far.
        status: the verdict; that of the last full solve on a cheap update; ``buffering`` (too few
            ranges so far to attempt a solve) while buffering.
        status_reason: why, in one sentence about this step ("" when ok).
        buffering: True while there are too few ranges to solve.
        world_T_local: the estimate (``gtsam.Pose3``, p_world = R p_local + T), or None when no pose is determined.
        covariance: gtsam's 6x6 marginal of ``world_T_local`` (right tangent, [omega rad, v m] in the
            local frame: world_T_local * Exp(xi)), or None.
        cost: 0.5 * sum((residual / sigma)^2) over this agent's ranges at the estimate (unit sigma when
            unknown), or None.
        full_solve: True when this step ran the whole pipeline.
        trigger: one of :data:`TRIGGERS`: why this step was a full solve ("first", "schedule",
            "surprise", "verdict", "final") or what it was instead ("buffering", "cheap", "held": no pose yet).
        innovation_sigma: the new range's normalised innovation |nu| at the previous estimate, or None.
        update_s: wall time of this ``add`` [s].
        region: the 95 % likelihood-ratio region, on steps whose full solve computed one; else None.
        result: the full solve's :class:`fglocal.AgentResult` on full steps, else None.
        final: True on :meth:`RangeTracker.final_step` (the batch solve; ``row`` and ``t`` are then
            those of the agent's last range).
        range_bias_m, range_scale: the range calibration at the estimate (b [m], k [-]) where the
            tracker's params estimate it, else None.
    """

    agent: str
    row: int
    t: float | None
    num_measurements: int
    status: Status
    status_reason: str
    buffering: bool
    world_T_local: gtsam.Pose3 | None
    covariance: np.ndarray | None
    cost: float | None
    full_solve: bool
    trigger: str
    innovation_sigma: float | None
    update_s: float
    region: object | None = None
    result: AgentResult | None = None
    final: bool = False
    range_bias_m: float | None = None
    range_scale: float | None = None

    def as_dict(self) -> dict:
        """A JSON-ready record (rotation as 3x3 rows, translation [m], covariance 6x6 right tangent)."""
        pose = self.world_T_local
        return {"row": self.row, "t": self.t, "agent": self.agent, "n": self.num_measurements, "status": self.status.value,
                "status_reason": self.status_reason, "buffering": self.buffering,
                "rotation": None if pose is None else pose.rotation().matrix().tolist(),
                "translation": None if pose is None else np.asarray(pose.translation()).tolist(),
                "covariance": None if self.covariance is None else np.asarray(self.covariance).tolist(),
                "cost": self.cost, "full_solve": self.full_solve, "trigger": self.trigger,
                "innovation_sigma": self.innovation_sigma, "update_ms": 1e3 * self.update_s, "final": self.final,
                "range_bias_m": self.range_bias_m, "range_scale": self.range_scale}


class _Rows:
    """Growing (capacity-doubling) arrays of one agent's ranges: O(1) amortised per range."""

    def __init__(self):
        self.n, self.ref, self.local, self.ranges, self.sigma = 0, np.empty((8, 3)), np.empty((8, 3)), np.empty(8), np.empty(8)
        self.times: list[float | None] = []

    def append(self, ref: np.ndarray, local: np.ndarray, range_m: float, sigma: float, when: float | None) -> None:
        if self.n == len(self.ranges):
            grow = lambda a: np.concatenate([a, np.empty_like(a)])  # noqa: E731
            self.ref, self.local, self.ranges, self.sigma = grow(self.ref), grow(self.local), grow(self.ranges), grow(self.sigma)
        self.ref[self.n], self.local[self.n], self.ranges[self.n], self.sigma[self.n] = ref, local, range_m, sigma
        self.times.append(when)
        self.n += 1


class _AgentTrack:
    """One agent's ranges and what the tracker knows about them."""

    def __init__(self, agent: str, sigma_known: bool):
        self.agent, self.sigma_known = agent, sigma_known
        self.rows = _Rows()
        self.last: AgentResult | None = None  # the last full solve
        self.solved_at = 0  # N of the last full solve
        self.solved_row = -1  # its row
        self.last_row = -1  # the row of this agent's last range
        self.norm: Normalization | None = None  # the coordinates of the cheap updates, set at each full solve
        self.minima: list[Minimum] = []  # best first, then the alternatives of an ambiguous solve
        self.covariance: np.ndarray | None = None
        self.outliers: np.ndarray | None = None  # (robust) the rows the last full solve flagged, over its solved_at rows
        self.joint: np.ndarray | None = None  # the centred joint covariance of the model's unknowns and the calibration's

    def snapshot(self) -> tuple:
        """What an ``add`` may change (every field is replaced, never mutated, by the steps)."""
        return self.rows.n, self.last, self.solved_at, self.solved_row, self.last_row, self.norm, self.minima, self.covariance, self.outliers, self.joint

    def restore(self, saved: tuple) -> None:
        n, self.last, self.solved_at, self.solved_row, self.last_row, self.norm, self.minima, self.covariance, self.outliers, self.joint = saved
        self.rows.n = n
        del self.rows.times[n:]

    def problem(self) -> RangeProblem:
        rows, n = self.rows, self.rows.n
        times = None if any(t is None for t in rows.times) else np.array(rows.times, dtype=float)
        return RangeProblem(rows.ref[:n].copy(), rows.local[:n].copy(), rows.ranges[:n].copy(),
                            rows.sigma[:n].copy() if self.sigma_known else None, times, self.agent)

    def arrays(self):
        """The ranges of the cheap updates: every row but those the last (robust) full solve flagged
        as outliers; a later row is in unless its innovation made it a full solve's business."""
        n = self.rows.n
        keep = np.ones(n, bool)
        if self.outliers is not None:
            keep[:len(self.outliers)] = ~self.outliers
        sigma = self.rows.sigma[:n][keep] if self.sigma_known else None
        return self.rows.ref[:n][keep], self.rows.local[:n][keep], self.rows.ranges[:n][keep], sigma


def _point(value, name: str) -> np.ndarray:
    if isinstance(value, gtsam.Pose3):
        value = value.translation()
    try:
        point = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 3 numbers [m] (a gtsam.Point3 or a sequence), got {type(value).__name__}") from None
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise InputError(f"{name} must be 3 finite numbers [m], got {shown(value)}")
    return point


def _time(t) -> float | None:
    if t is None:
        return None
    if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, float, np.integer, np.floating)) or not np.isfinite(t):
        raise InputError(f"t must be a finite time [s] (a number) or None, got {shown(t)}")
    return float(t)


def _check_row(track: _AgentTrack | None, agent: str, ref: np.ndarray, local: np.ndarray, range_m: float, sigma: float | None) -> None:
    """The checks :class:`RangeProblem` makes, for one new row: magnitudes, and a sigma that is a
    physical noise level for the agent's mean range with this row (so the rows kept always form a
    valid problem)."""
    for name, value in (("ref_position", ref), ("local_position", local), ("range_m", np.array([range_m]))):
        if np.max(np.abs(value)) > MAX_ABS_COORDINATE_M:
            raise InputError(f"agent {agent!r}: {name} is {np.max(np.abs(value)):.3g} m, beyond {MAX_ABS_COORDINATE_M:.0e} m; "
                             "give positions and ranges in metres in a local or UTM frame (the range was not added)")
    if sigma is None:
        return
    n = 0 if track is None else track.rows.n
    ranges = np.append(track.rows.ranges[:n], range_m) if track is not None else np.array([range_m])
    sigmas = np.append(track.rows.sigma[:n], sigma) if track is not None else np.array([sigma])
    floor = MIN_RELATIVE_SIGMA * float(np.mean(ranges))
    if float(np.min(sigmas)) < floor:
        raise InputError(f"agent {agent!r}: sigma_m = {float(np.min(sigmas)):.3g} m is below {MIN_RELATIVE_SIGMA:g} of the mean range "
                         f"({float(np.mean(ranges)):.3g} m), not a physical range noise; give the sensor's standard deviation in metres "
                         "(the range was not added)")


class RangeTracker:
    """Keep ``world_T_local`` current for every GPS-denied agent of a star as ranges arrive.

    Args:
        sigma_m: default range standard deviation [m] of every range; None: estimated from the
            residuals (then every range of an agent must omit ``sigma_m``).
        model: the pose model ("6dof", "4dof", "planar" or a :class:`fglocal.Model`); overrides ``params.model``.
        params: the pipeline's options for the full solves and ``finalize`` (a rigid frame:
            ``ins_drift`` is refused). With ``robust``, the full solves flag outliers (consensus,
            m-estimator, refit on the inliers) and the cheap updates leave those rows out; a new
            NLOS range is surprising (its innovation beyond ``surprise_sigma``) and so goes to a
            full solve, which flags it.
        surprise_sigma: a new range whose normalised innovation exceeds this triggers a full solve.
        resolve_growth: a full solve each time an agent's N has grown by this factor since the last one.
        unresolved_growth: the same after a full solve that gave no pose.
        stream_region: compute the likelihood-ratio region in the full solves during the stream too
            (it costs about as much as the rest of a solve); ``finalize`` always uses ``params``.
        engine: the cheap update's LM on the batch cost: "numpy" (:mod:`fglocal.online.update`,
            the default) or "gtsam" (gtsam's LM on the batch factor, ``AgentGraph.optimize``); the same
            minimum, ``scripts/bench_tracker.py`` measures both.
    """

    def __init__(self, sigma_m: float | None = None, model=None, params: SolveParams | None = None, *,
                 surprise_sigma: float = SURPRISE_SIGMA, resolve_growth: float = RESOLVE_GROWTH,
                 unresolved_growth: float = UNRESOLVED_GROWTH, stream_region: bool = False, engine: str = "numpy"):
        params = SolveParams() if params is None else params
        if not isinstance(params, SolveParams):
            raise InputError(f"params must be a fglocal.SolveParams, got {type(params).__name__}")
        if model is not None:
            params = dataclasses.replace(params, model=model)
        if params.ins_drift is not None:
            raise InputError("RangeTracker: a drifting INS adds a pose variable with every waypoint, so each range changes the unknowns "
                             "that the tracker's O(1) update holds fixed (one rigid frame and its calibration); drop params.ins_drift, or solve the ranges so far with "
                             "solve_agent(problem, SolveParams(ins_drift=...))")
        engine = TrackerEngine.parse(engine, "engine")
        self.sigma_m = None if sigma_m is None else positive_number(sigma_m, "sigma_m", "a positive range standard deviation [m], or None")
        self.params = params
        self.stream_params = params if stream_region else dataclasses.replace(params, region=None)
        self.surprise_sigma = positive_number(surprise_sigma, "surprise_sigma", "a positive number of sigmas")
        self.resolve_growth = positive_number(resolve_growth, "resolve_growth", "a growth factor > 1")
        self.unresolved_growth = positive_number(unresolved_growth, "unresolved_growth", "a growth factor > 1")
        if self.resolve_growth <= 1 or self.unresolved_growth <= 1:
            raise InputError("resolve_growth and unresolved_growth must be growth factors > 1 (2 re-solves at every doubling of N)")
        self.engine = engine
        self.agents: dict[str, _AgentTrack] = {}
        self.rows = 0

    # --- the public steps ------------------------------------------------------------------------------

    def add(self, ref_position, local_position, range_m, t: float | None = None, sigma_m: float | None = None,
            agent: str = "agent") -> TrackStep:
        """Add one range and return the current estimate of ``agent``.

        Args:
            ref_position: the reference's position in world coordinates [m] (3 numbers or a ``gtsam.Point3``).
            local_position: the agent's INS position in its local frame [m] (3 numbers, a
                ``gtsam.Point3``, or a ``gtsam.Pose3`` whose translation is taken: only the position ranges).
            range_m: the measured distance [m], > 0.
            t: the range's time [s] (optional; ranges are taken in the order they are added).
            sigma_m: this range's standard deviation [m]; default the tracker's ``sigma_m``.
            agent: the agent's name (one tracker follows every agent of a star).
        """
        started = time.perf_counter()
        if not isinstance(agent, str) or not agent:
            raise InputError(f"agent must be a non-empty name (str), got {shown(agent)}")
        ref, local = _point(ref_position, "ref_position"), _point(local_position, "local_position")
        measured = positive_number(range_m, "range_m", "a positive distance [m]")
        sigma = self.sigma_m if sigma_m is None else positive_number(sigma_m, "sigma_m", "a positive range standard deviation [m]")
        when = _time(t)
        track = self.agents.get(agent)
        if track is not None and (sigma is not None) != track.sigma_known:
            raise InputError(f"agent {agent!r}: give sigma_m for every range or for none (the earlier ranges had "
                             f"{'a' if track.sigma_known else 'no'} sigma); or set RangeTracker(sigma_m=...)")
        _check_row(track, agent, ref, local, measured, sigma)
        # One transaction: a range refused anywhere below (or an interrupt) leaves the tracker as it was.
        created = track is None
        if track is None:
            track = self.agents[agent] = _AgentTrack(agent, sigma is not None)
        saved = track.snapshot()
        try:
            innovation = self._innovation(track, ref, local, measured, sigma)
            track.rows.append(ref, local, measured, np.nan if sigma is None else sigma, when)
            track.last_row = self.rows
            step = self._step(track, self.rows, when, innovation, started)
        except BaseException:
            if created:
                del self.agents[agent]
            else:
                track.restore(saved)
            raise
        self.rows += 1
        return step

    def finalize(self, agent: str | None = None) -> dict[str, AgentResult]:
        """The batch pipeline (``solve_agent`` with the tracker's ``params``) on every range of each
        agent (or of ``agent``): the final results, equal to a batch solve of the same data.
        Agents still buffering are left out."""
        names = list(self.agents) if agent is None else [agent]
        out = {}
        for name in names:
            track = self._track(name)
            problem = track.problem()
            try:
                check_solvable(problem, self.params)
            except ProblemError:
                continue
            out[name] = self._full(track, problem, self.params)
        return out

    def final_step(self, agent: str = "agent") -> TrackStep | None:
        """:meth:`finalize` of ``agent`` as its last step: ``final`` and ``trigger`` "final", ``row``
        and ``t`` of its last range, the batch result under ``result``; None while still buffering."""
        started = time.perf_counter()
        track = self._track(agent)
        done = self.finalize(agent).get(agent)
        if done is None:
            return None
        when = track.rows.times[-1]
        return TrackStep(agent=agent, row=track.last_row, t=when, num_measurements=done.num_measurements, status=done.status,
                         status_reason=done.status_reason, buffering=False, world_T_local=done.world_T_local, covariance=done.covariance,
                         cost=done.cost, full_solve=True, trigger="final", innovation_sigma=None, update_s=time.perf_counter() - started,
                         region=done.region, result=done, final=True, range_bias_m=done.range_bias_m, range_scale=done.range_scale)

    def problem(self, agent: str = "agent") -> RangeProblem:
        """Every range of ``agent`` so far, as a :class:`fglocal.RangeProblem`."""
        return self._track(agent).problem()

    # --- the steps ---------------------------------------------------------------------------------------

    def _track(self, agent: str) -> _AgentTrack:
        if agent not in self.agents:
            raise InputError(f"no ranges of agent {agent!r} were added; the agents are {', '.join(self.agents) or '(none)'}")
        return self.agents[agent]

    def _step(self, track: _AgentTrack, row: int, when, innovation: float | None, started: float) -> TrackStep:
        n = track.rows.n
        if track.last is None:
            try:
                check_solvable(track.problem(), self.params)
            except ProblemError as exc:
                return TrackStep(agent=track.agent, row=row, t=when, num_measurements=n, status=Status.BUFFERING, status_reason=f"buffering: {exc}",
                                 buffering=True, world_T_local=None, covariance=None, cost=None, full_solve=False, trigger="buffering",
                                 innovation_sigma=None, update_s=time.perf_counter() - started)
            trigger = "first"
        elif track.minima and innovation is not None and innovation > self.surprise_sigma:
            trigger = "surprise"
        elif n >= (self.resolve_growth if track.minima else self.unresolved_growth) * track.solved_at:
            trigger = "schedule"
        elif not track.minima:  # the last full solve gave no pose: hold its verdict until the next one
            held = track.last
            due = int(np.ceil(self.unresolved_growth * track.solved_at))
            reason = (f"no full solve at n = {n} (the next at n = {due}); the last, at row {track.solved_row} "
                      f"(n = {track.solved_at}), gave no pose: {held.status_reason}")
            return TrackStep(agent=track.agent, row=row, t=when, num_measurements=n, status=held.status, status_reason=reason, buffering=False,
                             world_T_local=None, covariance=None, cost=None, full_solve=False, trigger="held", innovation_sigma=innovation,
                             update_s=time.perf_counter() - started)
        else:
            trigger = self._cheap(track)
        result = None
        if trigger != "cheap":
            result = self._full(track, track.problem(), self.stream_params, row)
        last, best = track.last, (track.minima[0] if track.minima else None)
        assert last is not None  # a full solve ran on this or an earlier step
        reason = last.status_reason if result is not None else self._cheap_reason(track)
        pose = None if best is None else gtsam.Pose3(gtsam.Rot3(best.rotation), best.translation)
        calibration = self.params.calibration
        return TrackStep(agent=track.agent, row=row, t=when, num_measurements=n, status=last.status, status_reason=reason, buffering=False,
                         world_T_local=pose, covariance=track.covariance, cost=None if best is None else best.cost, full_solve=result is not None,
                         trigger=trigger, innovation_sigma=innovation, update_s=time.perf_counter() - started,
                         region=None if result is None else result.region, result=result,
                         range_bias_m=best.bias_m if best is not None and calibration.bias else None,
                         range_scale=best.scale if best is not None and calibration.scale else None)

    def _cheap_reason(self, track: _AgentTrack) -> str:
        """A cheap step's own reason: the verdict it carries, from which full solve, and (ambiguous)
        the likelihood-ratio p of the alternatives at this step's minima."""
        last = track.last
        assert last is not None
        if last.status == Status.OK:
            return ""
        origin = f"the full solve at row {track.solved_row} (n = {track.solved_at})"
        best, others, n = track.minima[0], track.minima[1:], len(track.arrays()[2])
        if last.status == Status.AMBIGUOUS and others:
            p = [likelihood_ratio_close(best.cost, m.cost, n, not track.sigma_known, self.params.search.confidence, self.params.dof)[1]
                 for m in others]
            return (f"{len(others)} other solution(s) still fit statistically as well at n = {n} (likelihood-ratio p = "
                    f"{', '.join(f'{v:.2f}' for v in p)}, cheap update); ambiguous since {origin}")
        return f"as found by {origin}: {last.status_reason}"

    def _full(self, track: _AgentTrack, problem: RangeProblem, params: SolveParams, row: int | None = None) -> AgentResult:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # solver chatter; anything unclean is in the result's warnings
            result = solve_rigid(problem, params)
        track.last, track.solved_at = result, problem.num_measurements
        track.solved_row = track.last_row if row is None else row
        track.covariance = result.covariance
        track.outliers = None if result.outliers is None else np.array(result.outliers, dtype=bool)
        track.norm = params.model.normalization(problem)
        if result.world_R_local is None:
            track.minima = []
            return result
        fits = [(result.world_R_local, result.world_t_local, result.range_bias_m, result.range_scale, result.cost or 0.0)]
        fits += [(a.world_R_local, a.world_t_local, a.range_bias_m, a.range_scale, a.cost) for a in result.alternatives]
        track.minima = [Minimum(np.asarray(r, dtype=float), np.asarray(t, dtype=float), b or 0.0, k or 0.0, float(c)) for r, t, b, k, c in fits]
        track.joint = None
        if result.covariance is not None:  # the innovation's covariance, in the cheap steps' coordinates
            ref, local, _, sigma = track.arrays()
            scale = 1.0 if track.sigma_known else (result.sigma_m or 0.0) ** 2
            track.joint = joint_covariance(params.model, params.calibration, track.norm, track.minima[0], ref, local, sigma, scale) if scale else None
        return result

    def _cheap(self, track: _AgentTrack) -> str:
        """Warm-started LM of every tracked minimum on all the agent's ranges; "verdict" when the
        likelihood-ratio test on them could change the status (an alternative now fits better, no
        longer fits statistically as well, or has converged onto another tracked minimum), else
        "cheap" with the estimate and its marginal updated."""
        params, norm = self.params, track.norm
        assert norm is not None  # set by the full solve that gave the minima
        ref, local, ranges, sigma = track.arrays()
        n = len(ranges)
        if self.engine == "gtsam":
            refined = [self._gtsam_lm(track, m) for m in track.minima]
        else:
            refined = refine_minima(params.model, params.calibration, norm, track.minima, ref, local, ranges, sigma, CHEAP_ITERATIONS)
        best, others = refined[0], refined[1:]
        for k, other in enumerate(others):
            if any(same_minimum(other.rotation, other.translation, m.rotation, m.translation, norm.scale_m, params.search) for m in refined[:k + 1]):
                return "verdict"  # merged minima (their costs then differ by round-off): only a full solve may say ok
            if other.cost < best.cost:
                return "verdict"  # an alternative is now the better fit: the pipeline decides again
            close, _ = likelihood_ratio_close(best.cost, other.cost, n, not track.sigma_known, params.search.confidence, params.dof)
            if not close:
                return "verdict"  # the ambiguity may be resolved: only a full solve may say ok
        track.minima = refined
        if track.sigma_known:
            variance_scale: float | None = 1.0
        else:  # sigma_hat^2 = SSR / (N - dof) for unit weights
            variance_scale = 2.0 * best.cost / (n - params.dof) if n > params.dof else None
        track.joint = None if variance_scale is None else joint_covariance(params.model, params.calibration, norm, best, ref, local, sigma, variance_scale)
        track.covariance = pose_covariance(params.model, norm, best, track.joint)
        return "cheap"

    def _gtsam_lm(self, track: _AgentTrack, start: Minimum) -> Minimum:
        """The cheap update by gtsam's LM on the batch factor (``engine="gtsam"``, for comparison)."""
        ref, local, ranges, sigma = track.arrays()
        problem = RangeProblem(ref.copy(), local.copy(), ranges.copy(), None if sigma is None else sigma.copy(), agent=track.agent)
        graph = AgentGraph(problem, self.params.model, problem.sigma_m, calibration=self.params.calibration)
        r = graph.optimize(start.rotation, start.translation, start.bias_m, CHEAP_REFINE, scale=start.scale)
        return Minimum(r.world_R_local, np.asarray(r.world_t_local), r.bias_m, r.scale, r.final_cost)

    def _innovation(self, track: _AgentTrack, ref, local, measured: float, sigma: float | None) -> float | None:
        """|nu| of a new range at the current best estimate (paper eq. MLE, linearised):
        nu = (d - d_hat) / sqrt(j^T C j + sigma^2), j the range's row (the model's basis, and with a
        range calibration its columns, 1 for b and |p - x| for k) and C the step's joint covariance
        of the model's unknowns and the calibration (:func:`fglocal.online.update.range_prediction_variance`)."""
        if not track.minima or track.joint is None or track.norm is None:
            return None
        if sigma is None:
            sigma = track.last.sigma_m if track.last is not None else None
            if sigma is None:
                return None
        best = track.minima[0]
        predicted = range_prediction_variance(self.params.model, self.params.calibration, track.norm, best, track.joint, ref, local)
        _, dist = range_geometry(best.rotation, best.translation, ref[None, :], local[None, :])
        residual = abs(float(measurement.residuals(dist, best.bias_m, best.scale, measured)[0]))
        variance = predicted + sigma**2
        if not variance > 0.0:  # a noise-free fit (sigma estimated as 0): only a range it does not explain is surprising
            return 0.0 if residual <= 1e-9 * max(float(measured), 1.0) else float("inf")
        return residual / float(np.sqrt(variance))
