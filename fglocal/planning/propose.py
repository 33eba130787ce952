"""Where to fly next: the K waypoints that best turn an ambiguous or weak flight into a determined one.

From the ranges flown so far (a :class:`fglocal.core.problem.RangeProblem` with times), the
normal pipeline (:func:`fglocal.localize.solve_agent`) gives the status now and the hypotheses
the data still allow: the estimate, the other minima (its alternatives and the region's other
parts) and ``REGION_SAMPLES`` poses of the 95 % region (``region_95``'s samples, chosen by
farthest-point selection weighted by sqrt(likelihood)). Candidate continuations (the current
velocity held, straight legs over a grid of headings and climb rates, constant-rate turns, and
seeded varied walks), each within every limit (speed, climb, altitude band; K waypoints spaced
dt), are scored by the ranges each hypothesis predicts (:mod:`fglocal.core.measurement`, the one
measurement model). The criterion (docs/planning.md, "Where to fly next", with its derivation):

* lambda_ij = min over j's pose of sum over all ranges (flown and new) of (d_i - d_j)^2 / sigma^2:
  the expected likelihood-ratio statistic that separates hypothesis j, re-fitted (damped
  Gauss-Newton, :func:`refit`), from a true i (the noncentrality of the statistic);
* the chance that the ambiguity test rejects a re-fitted j that lies beyond i's predicted
  ellipsoids: P(chi'^2_1(lambda_ij) > chi2_dof(0.95)); one within them is i's own basin and widens
  i's predicted region when it may lie inside (:data:`INSIDE_CHANCE`);
* i's predicted region: the Cramer-Rao ellipsoids of all ranges at i (chi2_3(0.95)), widened as
  ``Region.waypoint_extents_m`` widens by its parts; P(not weak) from its median waypoint
  half-width against WEAK_EXTENT_FRACTION of the median range, with a log-normal spread;
* p_ok = sum over the truths i (the minima and the first ``TRUTH_SAMPLES`` samples) weighted by
  their flown likelihood exp(-stat_i / 2) of P(every other solution rejected | i) P(not weak | i);
* the proposal maximises p_ok; among candidates within ``P_OK_TIE`` of the best, the smallest
  predicted half-width. Two stages bound the time: every candidate with the minima as truths,
  then the ``SHORTLIST`` best (and the hold) with the samples as truths too;
* the chosen continuation and the hold are reported with the pipeline's own 95 % region
  (:func:`fglocal.pipeline.regions.compute_region`) on the noise-free ranges the likeliest minima
  predict (:func:`region_prediction`), its weak factor recomputed from that half-width.

Frames: ``move="agent"`` moves the GPS-denied agent in its LOCAL (INS) frame, the only one it
can fly in, while the reference follows a given plan; ``move="reference"`` moves the reference in
the WORLD frame while the agent continues its last (local) velocity. The climb limit and the
altitude band apply to the z coordinate of the frame the waypoints are given in.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy import special

from fglocal.core import measurement
from fglocal.core.checks import as_array, as_count, as_positive, shown
from fglocal.core.options import ProposeMove
from fglocal.core.problem import RangeProblem, StarProblem
from fglocal.core.so3 import exp_map, rotate_rows, skew
from fglocal.errors import InputError, ProblemError
from fglocal.models import Model, Pose6, get_model
from fglocal.pipeline.determination import LEVEL, WEAK_EXTENT_FRACTION
from fglocal.pipeline.result import AgentResult, Status

#: Most waypoints one proposal may hold.
MAX_WAYPOINTS = 50
#: Headings of the straight-leg candidates (evenly spaced over 360 deg).
HEADINGS = 16
#: Climb rates of the straight legs, as fractions of the climb limit.
CLIMB_FRACTIONS = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: Turns through these angles over the K waypoints [deg], each way, at three climb rates.
TURN_DEG = (90.0, 180.0)
#: Seeded walks (a heading and climb rate drawn per step, at full speed) among the candidates:
#: varied geometry that straight legs and turns do not cover.
RANDOM_WALKS = 24
CANDIDATE_SEED = 2024
#: Candidates whose p_ok is within this of the best are compared by their predicted half-width.
P_OK_TIE = 0.02
#: Spread of ln(realised / predicted half-width) assumed when judging ``weak`` (docs/planning.md).
LOG_WIDTH_SPREAD = 0.35
#: Poses sampled from the region as hypotheses (the farthest-spread first).
REGION_SAMPLES = 24
#: Damped Gauss-Newton steps of a hypothesis's re-fit to another's predicted ranges.
REFIT_ITERATIONS = 5
#: Candidates re-scored with region samples as the truth too (the best of the first stage).
SHORTLIST = 12
#: A re-fitted hypothesis within the truth's basin widens the predicted region when its chance of
#: lying inside the realised one, P(chi'^2_1(lambda) < chi2_3(0.95)), is at least this: the
#: realised extent is a maximum over many such chances, above the extent of the median case.
INSIDE_CHANCE = 0.2
#: Minima (the most likely) whose noise-free ranges the reported region is computed on.
REGION_TRUTHS = 3
#: Region samples also tried as the truth (each costs one batched re-fit of every hypothesis).
TRUTH_SAMPLES = 6
#: Most minima kept as hypotheses (the best by their flown statistic).
MAX_MINIMA = 6
#: Two hypotheses whose waypoints differ by less than this fraction of the median range (RMS) are one.
SAME_HYPOTHESIS = 1e-3
#: Steps are built at this fraction of the limits, so that round-off never exceeds them.
INSIDE = 1.0 - 1e-12


@dataclasses.dataclass(frozen=True)
class ReferencePlan:
    """Where the reference will be while the agent flies the proposal (``move="agent"``).

    Attributes:
        time_s: (M,) increasing times [s] (the flown file's clock).
        position_m: (M, 3) reference positions in the world frame [m]; linearly interpolated at the
            proposal's waypoint times, which must lie within [time_s[0], time_s[-1]].
    """

    time_s: np.ndarray
    position_m: np.ndarray

    def __post_init__(self) -> None:
        t = as_array(self.time_s, "reference_plan.time_s", (None,), "times [s]")
        p = as_array(self.position_m, "reference_plan.position_m", (None, 3), "metres (x, y, z)")
        if len(t) != len(p):
            raise InputError(f"reference_plan: {len(t)} times but {len(p)} positions; give one time per reference position")
        if len(t) == 0:
            raise InputError("reference_plan is empty; give the reference's planned positions (t, ref_x, ref_y, ref_z)")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise InputError(f"reference_plan.time_s must increase: row {k + 1} ({t[k + 1]:g} s) is not after row {k} ({t[k]:g} s); sort the plan by t")
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "position_m", p)

    def at(self, times: np.ndarray) -> np.ndarray:
        """(K, 3) the reference at ``times`` (linear interpolation); InputError when outside the plan."""
        if times[0] < self.time_s[0] - 1e-9 or times[-1] > self.time_s[-1] + 1e-9:
            raise InputError(f"--reference-plan covers t = {self.time_s[0]:g}..{self.time_s[-1]:g} s but the proposal needs "
                             f"t = {times[0]:g}..{times[-1]:g} s; extend the plan or shorten --propose/--dt")
        if len(self.time_s) == 1:
            return np.repeat(self.position_m, len(times), axis=0)
        return np.stack([np.interp(times, self.time_s, self.position_m[:, a]) for a in range(3)], axis=1)


@dataclasses.dataclass(frozen=True)
class ProposeParams:
    """What a proposal may do.

    Attributes:
        waypoints: K, the number of waypoints proposed (1 to ``MAX_WAYPOINTS``).
        dt_s: their spacing [s]; the first is dt after the last flown range.
        max_speed_mps: the mover's largest speed [m/s] (|step| <= max_speed dt).
        max_climb_mps: the largest vertical speed [m/s] (|dz| <= max_climb dt), or None (the speed only).
        altitude_band_m: (lo, hi) z the mover must stay within [m], or None. The mover's last
            flown z must lie within it.
        move: ``"agent"`` (the agent in its local frame; needs ``reference_plan``) or ``"reference"``
            (the reference in the world frame; the agent continues its last velocity).
        reference_plan: the reference's plan while the agent moves (:class:`ReferencePlan`).
        model: the pose model the flight is solved with.
        sigma_m: range noise [m] of the new ranges; None: the flown file's (or the solve's estimate).
        region_samples: poses sampled from the 95 % region as hypotheses.
    """

    waypoints: int
    dt_s: float
    max_speed_mps: float
    max_climb_mps: float | None = None
    altitude_band_m: tuple[float, float] | None = None
    move: ProposeMove | str = ProposeMove.AGENT
    reference_plan: ReferencePlan | None = None
    model: Model = Pose6()  # or its name
    sigma_m: float | None = None
    region_samples: int = REGION_SAMPLES

    def __post_init__(self) -> None:
        object.__setattr__(self, "model", get_model(self.model))
        object.__setattr__(self, "move", ProposeMove.parse(self.move, "move"))
        k = as_count(self.waypoints, "--propose (waypoints)", f"a whole number of waypoints from 1 to {MAX_WAYPOINTS}")
        if k > MAX_WAYPOINTS:
            raise InputError(f"--propose (waypoints) must be a whole number of waypoints from 1 to {MAX_WAYPOINTS}, got {k}")
        object.__setattr__(self, "waypoints", k)
        object.__setattr__(self, "dt_s", as_positive(self.dt_s, "--dt (dt_s)", "a positive waypoint spacing in seconds"))
        object.__setattr__(self, "max_speed_mps", as_positive(self.max_speed_mps, "--max-speed (max_speed_mps)", "a positive speed in m/s"))
        if self.max_climb_mps is not None:
            object.__setattr__(self, "max_climb_mps", as_positive(self.max_climb_mps, "--max-climb (max_climb_mps)", "a positive vertical speed in m/s"))
        if self.altitude_band_m is not None:
            band = as_array(self.altitude_band_m, "--altitude-band (altitude_band_m)", (2,), "metres (lo, hi)")
            if not band[0] < band[1]:
                raise InputError(f"--altitude-band (altitude_band_m) {band[0]:g},{band[1]:g}: give LO,HI with LO < HI [m]")
            object.__setattr__(self, "altitude_band_m", (float(band[0]), float(band[1])))
        if self.move == ProposeMove.AGENT and self.reference_plan is None:
            raise InputError("moving the agent needs the reference's plan: give --reference-plan REF.csv (columns t, ref_x, ref_y, ref_z), "
                             "or --move reference to move the reference instead")
        if self.move == ProposeMove.REFERENCE and self.reference_plan is not None:
            raise InputError("--move reference moves the reference itself: drop --reference-plan, or drop --move reference to move the agent")
        if self.reference_plan is not None and not isinstance(self.reference_plan, ReferencePlan):
            raise InputError(f"reference_plan must be a fglocal.planning.propose.ReferencePlan, got {shown(self.reference_plan)}")
        if self.sigma_m is not None:
            object.__setattr__(self, "sigma_m", as_positive(self.sigma_m, "sigma_m", "a positive range noise in metres"))
        object.__setattr__(self, "region_samples", as_count(self.region_samples, "region_samples", "a whole number >= 0", low=0))

    @property
    def frame(self) -> str:
        return "local" if self.move == ProposeMove.AGENT else "world"

    @property
    def climb_limit_mps(self) -> float:
        return self.max_speed_mps if self.max_climb_mps is None else min(self.max_climb_mps, self.max_speed_mps)


@dataclasses.dataclass(frozen=True)
class Prediction:
    """What a continuation is predicted to give when the whole pipeline solves all ranges.

    Attributes:
        status: "ok", "ambiguous" or "weak" (the most likely verdict).
        p_ok: the predicted probability of ``ok`` (see the module docstring).
        p_unambiguous: the probability that every other minimum is rejected.
        region_half_width_m: (3,) median over waypoints (flown and new) of the predicted 95 %
            half-width along world x, y, z [m] (as ``fglocal plan``'s ``waypoint_half_width_m``).
            For the proposal and the hold, the pipeline's own region on noise-free ranges
            (:func:`region_prediction`, with ``p_ok`` and ``status`` recomputed from it); for the
            other candidates the criterion's linearised width, the geometric mean over the truths.
        discrimination: the smallest expected likelihood-ratio statistic lambda between two
            minima further apart than the predicted ellipsoids (inf when there are none).
    """

    status: str
    p_ok: float
    p_unambiguous: float
    region_half_width_m: np.ndarray
    discrimination: float

    def as_dict(self) -> dict:
        return {"status": self.status, "p_ok": float(self.p_ok), "p_unambiguous": float(self.p_unambiguous),
                "region_half_width_m": [float(v) for v in self.region_half_width_m],
                "discrimination": None if not np.isfinite(self.discrimination) else float(self.discrimination)}


@dataclasses.dataclass(frozen=True)
class Proposal:
    """One agent's proposal.

    Attributes:
        agent: the agent's name.
        status_now: the pipeline's verdict on the flown ranges; ``status_now_reason`` why.
        frame: "local" (the agent's INS frame) or "world" (the reference's).
        time_s: (K,) the waypoint times [s].
        waypoints_m: (K, 3) the waypoints in ``frame`` [m]; ``held_waypoints_m`` the current velocity held.
        predicted: the prediction for the proposal; ``held``: for the current velocity held.
        resolves: one sentence saying what the move is predicted to resolve.
        hypotheses: (minima, region samples) used.
        candidates: continuations evaluated.
        seconds: time of the proposal, the flown solve included [s]; ``solve_seconds`` that solve's.
        result_now: the flown solve's :class:`AgentResult`.
    """

    agent: str
    status_now: Status
    status_now_reason: str
    frame: str
    time_s: np.ndarray
    waypoints_m: np.ndarray
    held_waypoints_m: np.ndarray
    predicted: Prediction
    held: Prediction
    resolves: str
    hypotheses: tuple[int, int]
    candidates: int
    seconds: float
    solve_seconds: float
    result_now: AgentResult

    def as_dict(self) -> dict:
        """The JSON contract's per-agent entry (docs/planning.md)."""
        return {"status_now": self.status_now.value, "status_now_reason": self.status_now_reason,
                "proposal": {"frame": self.frame, "waypoints": [[float(t), *(float(v) for v in p)] for t, p in zip(self.time_s, self.waypoints_m)],
                             "predicted": self.predicted.as_dict(), "held": self.held.as_dict(), "resolves": self.resolves,
                             "hypotheses": {"minima": self.hypotheses[0], "region_samples": self.hypotheses[1]},
                             "candidates": self.candidates, "seconds": round(self.seconds, 3)}}


# ---------------------------------------------------------------- candidates


def last_state(positions: np.ndarray, times: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(last position, last velocity) of a flown track [m, m/s]: the velocity over the last two rows with distinct times."""
    distinct = np.nonzero(times < times[-1] - 1e-9)[0]
    if len(distinct) == 0:
        raise ProblemError(f"the {what}'s last velocity needs two flown rows at different times; the file's t column holds one time")
    k = int(distinct[-1])
    return positions[-1].copy(), (positions[-1] - positions[k]) / (times[-1] - times[k])


def _band_clip(paths: np.ndarray, band: tuple[float, float] | None) -> np.ndarray:
    """Clip every waypoint's z into the band; a clipped step only loses vertical motion, so the
    speed and climb limits still hold (the start is inside the band)."""
    if band is not None:
        paths[..., 2] = np.clip(paths[..., 2], band[0], band[1])
    return paths


def candidate_paths(start_m: np.ndarray, velocity_mps: np.ndarray, params: ProposeParams) -> tuple[np.ndarray, list[str]]:
    """(C, K, 3) continuations from ``start_m`` within every limit, and their names; the first is
    the current velocity held (its speed and climb clipped to the limits)."""
    k, dt, speed, climb = params.waypoints, params.dt_s, params.max_speed_mps * INSIDE, params.climb_limit_mps * INSIDE
    steps = np.arange(1, k + 1, dtype=float)[:, None]
    velocities, names = [], []
    held = np.asarray(velocity_mps, dtype=float).copy()
    held[2] = np.clip(held[2], -climb, climb)
    if np.linalg.norm(held) > speed:
        held *= speed / np.linalg.norm(held)
    heading0 = float(np.arctan2(velocity_mps[1], velocity_mps[0])) if np.linalg.norm(velocity_mps[:2]) > 1e-9 else 0.0
    paths = [start_m + steps * dt * held]
    names.append("hold")
    for fraction in CLIMB_FRACTIONS:
        w = fraction * climb
        horizontal = np.sqrt(max(speed**2 - w**2, 0.0))
        for h in range(HEADINGS):
            psi = heading0 + 2 * np.pi * h / HEADINGS
            velocities.append(np.array([horizontal * np.cos(psi), horizontal * np.sin(psi), w]))
            names.append(f"leg heading {np.degrees(psi) % 360:.0f} deg, climb {w:+.2g} m/s")
    paths += [start_m + steps * dt * v for v in velocities]
    for turn in TURN_DEG:
        for sign in (-1.0, 1.0):
            for fraction in (-1.0, 0.0, 1.0):
                w = fraction * climb
                horizontal = np.sqrt(max(speed**2 - w**2, 0.0))
                rate = sign * np.radians(turn) / k  # per step
                psi = heading0 + rate * np.arange(1, k + 1)
                step = np.stack([horizontal * np.cos(psi), horizontal * np.sin(psi), np.full(k, w)], axis=1) * dt
                paths.append(start_m + np.cumsum(step, axis=0))
                names.append(f"turn {sign * turn:+.0f} deg, climb {w:+.2g} m/s")
    walks = np.random.default_rng([CANDIDATE_SEED, k])  # fixed: the proposal is deterministic
    for m in range(RANDOM_WALKS):
        rates = walks.uniform(-climb, climb, size=k)
        bearings = walks.uniform(-np.pi, np.pi, size=k)
        level = np.sqrt(np.maximum(speed**2 - rates**2, 0.0))
        step = np.stack([level * np.cos(bearings), level * np.sin(bearings), rates], axis=1) * dt
        paths.append(start_m + np.cumsum(step, axis=0))
        names.append(f"varied walk {m}")
    return _band_clip(np.stack(paths), params.altitude_band_m), names


# ---------------------------------------------------------------- hypotheses


@dataclasses.dataclass(frozen=True)
class Hypotheses:
    """Poses the flown data still allow: rotations (H, 3, 3), translations (H, 3), which are minima
    (the first is the estimate), and the flown likelihood-ratio statistic of each against the best."""

    rotations: np.ndarray
    translations: np.ndarray
    is_minimum: np.ndarray
    stat: np.ndarray


def _pose_of(result: AgentResult) -> tuple[np.ndarray, np.ndarray] | None:
    if result.world_R_local is not None and result.world_t_local is not None:
        return np.asarray(result.world_R_local, dtype=float), np.asarray(result.world_t_local, dtype=float)
    fit = result.best_fit
    if fit is not None and fit.world_R_local is not None:
        return np.asarray(fit.world_R_local, dtype=float), np.asarray(fit.world_t_local, dtype=float)
    return None


def hypotheses(problem: RangeProblem, result: AgentResult, samples: int) -> Hypotheses:
    """The estimate, the other minima (alternatives, the region's other parts) and ``samples``
    region poses, spread by farthest-point selection on their waypoints weighted by sqrt(likelihood) (deterministic)."""
    pose = _pose_of(result)
    if pose is None:
        raise ProblemError(f"agent {problem.agent!r}: the flown ranges give no pose to plan from ({result.status.value}: {result.status_reason}); "
                           "fly on and try again with more ranges")
    local = problem.local_position_m
    scale = float(np.median(problem.range_m))
    rots, trans, stats = [pose[0]], [pose[1]], [0.0]
    candidates = []
    if result.region is not None:
        candidates += [(m["rot"], m["t"], float(m["stat"])) for m in result.region.minima]
    candidates += [(a.world_R_local, a.world_t_local, max(2.0 * (a.cost - float(result.cost or 0.0)), 0.0)) for a in result.alternatives]
    for rot, t, stat in candidates:
        w = rotate_rows(rot, local) + t
        if all(np.sqrt(np.mean(np.sum((w - (rotate_rows(r, local) + tt)) ** 2, axis=1))) > SAME_HYPOTHESIS * scale for r, tt in zip(rots, trans)):
            rots.append(np.asarray(rot, dtype=float))
            trans.append(np.asarray(t, dtype=float))
            stats.append(stat)
    keep = np.argsort(stats, kind="stable")[:MAX_MINIMA]
    rots, trans, stats = [rots[i] for i in keep], [trans[i] for i in keep], [stats[i] for i in keep]
    minima = len(rots)
    if result.region is not None and samples > 0 and len(result.region.samples_t):
        s_rot = exp_map(result.region.samples_rotvec)
        s_t = np.asarray(result.region.samples_t, dtype=float)
        s_way = np.einsum("sij,nj->sni", s_rot, local) + s_t[:, None, :]
        chosen_way = np.stack([rotate_rows(r, local) + t for r, t in zip(rots, trans)])
        gap = np.min(np.sqrt(np.mean(np.sum((s_way[:, None] - chosen_way[None]) ** 2, axis=-1), axis=-1)), axis=1)
        # farthest-point selection weighted by the square root of each sample's flown likelihood,
        # so that the poses chosen spread over the region where its mass is, not only its rim
        weight = np.exp(-0.25 * np.asarray(result.region.samples_stat, dtype=float))
        for _ in range(min(samples, len(s_t))):
            i = int(np.argmax(gap * weight))
            if gap[i] <= SAME_HYPOTHESIS * scale:
                break
            rots.append(s_rot[i])
            trans.append(s_t[i])
            stats.append(float(result.region.samples_stat[i]))
            gap = np.minimum(gap, np.sqrt(np.mean(np.sum((s_way - s_way[i]) ** 2, axis=-1), axis=-1)))
    is_minimum = np.arange(len(rots)) < minima
    return Hypotheses(np.stack(rots), np.stack(trans), is_minimum, np.asarray(stats, dtype=float))


# ---------------------------------------------------------------- the criterion


def predicted_ranges(rotation: np.ndarray, translation: np.ndarray, ref_m: np.ndarray, local_m: np.ndarray, model: Model) -> tuple[np.ndarray, np.ndarray]:
    """(d (.., M), Jacobian (.., M, dof)) of the ranges between ``ref_m`` and ``local_m`` (M, 3)
    (or (C, M, 3) each) under one pose: the measurement layer's model and rows (no calibration)."""
    shape = np.broadcast_shapes(np.shape(ref_m), np.shape(local_m))
    ref = np.broadcast_to(ref_m, shape).reshape(-1, 3)
    local = np.broadcast_to(local_m, shape).reshape(-1, 3)
    diff, dist = measurement.range_geometry(rotation, translation, ref, local)
    rows = model.jacobian(rotation, local, diff, dist)
    return measurement.predicted(dist, 0.0, 0.0).reshape(shape[:-1]), rows.reshape(shape[:-1] + (rows.shape[-1],))


def waypoint_jacobian(rotation: np.ndarray, local_m: np.ndarray, model: Model) -> np.ndarray:
    """(M, 3, dof) d(R l + T)/d delta in the model's chart: [-R [l]x, I] times the model's basis
    (the full chart is omega local, dt world, as :func:`fglocal.core.measurement.full_jacobian`)."""
    full = np.concatenate([-np.einsum("ij,mjk->mik", rotation, skew(local_m)), np.broadcast_to(np.eye(3), (len(local_m), 3, 3))], axis=2)
    return np.matmul(full, model.basis(rotation))


def refit(rotation: np.ndarray, translation: np.ndarray, target: np.ndarray, ref_m: np.ndarray, local_m: np.ndarray, weights: np.ndarray,
          model: Model, iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hypothesis j re-fitted to the ranges ``target`` (B, M) [m] another hypothesis predicts:
    damped Gauss-Newton in the model's chart from (rotation, translation) ((3, 3) and (3,), or one
    per batch element), a step kept only when it lowers the cost, batched over the B elements
    (candidates x hypotheses). Returns (statistic sum w (d_j - target)^2 (C,),
    rotations (C, 3, 3), translations (C, 3)): the expected likelihood-ratio statistic lambda that
    separates j from the hypothesis that predicted ``target`` (noise-free: the noncentrality)."""
    c = len(target)
    rot = np.broadcast_to(rotation, (c, 3, 3)).copy()
    t = np.broadcast_to(translation, (c, 3)).copy()
    weights = np.broadcast_to(weights, np.shape(target))

    def cost_and_rows(r, tt, rows: bool):
        diff, dist = measurement.range_geometry(r, tt, ref_m, local_m)
        res = measurement.residuals(dist, 0.0, 0.0, target) * weights
        return np.sum(res * res, axis=1), res, (model.jacobian(r, local_m, diff, dist) * weights[..., None] if rows else None)

    cost, res, jac = cost_and_rows(rot, t, True)
    damping = np.full(c, 1e-6)
    for _ in range(iterations):
        assert jac is not None
        jtj = np.einsum("cmd,cme->cde", jac, jac)
        scale = np.einsum("cdd->cd", jtj) + 1e-12
        step = -np.linalg.solve(jtj + (damping[:, None] * scale)[:, :, None] * np.eye(model.dof), np.einsum("cmd,cm->cd", jac, res)[..., None])[..., 0]
        rot_new, t_new = model.retract(rot, t, step)
        cost_new, res_new, jac_new = cost_and_rows(rot_new, t_new, True)
        better = cost_new < cost
        rot, t = np.where(better[:, None, None], rot_new, rot), np.where(better[:, None], t_new, t)
        cost, res = np.where(better, cost_new, cost), np.where(better[:, None], res_new, res)
        assert jac_new is not None
        jac = np.where(better[:, None, None], jac_new, jac)
        damping = np.where(better, damping * 0.1, damping * 10.0)
    return cost, rot, t


def evaluate(problem: RangeProblem, hyp: Hypotheses, new_ref: np.ndarray, new_local: np.ndarray, sigma_flown: np.ndarray, sigma_new: float,
             model: Model, truth_samples: int = 0) -> list[Prediction]:
    """The prediction of every candidate: ``new_ref`` and ``new_local`` (C, K, 3) each (broadcast).

    For each minimum i taken as the truth (weighted by its flown likelihood exp(-stat_i / 2)):
    lambda_ij against every other hypothesis j, the chance that every other minimum further away
    than i's predicted ellipsoids is rejected, and i's predicted region (its CRLB ellipsoids over
    all ranges, widened by every hypothesis j with lambda_ij below its threshold); see the module
    docstring and docs/planning.md."""
    c = max(np.shape(new_ref)[0] if np.ndim(new_ref) == 3 else 1, np.shape(new_local)[0] if np.ndim(new_local) == 3 else 1)
    k = np.shape(new_ref)[-2]
    new_ref = np.broadcast_to(new_ref, (c, k, 3))
    new_local = np.broadcast_to(new_local, (c, k, 3))
    n, dof = problem.num_measurements, model.dof
    weights = np.concatenate([np.broadcast_to(1.0 / sigma_flown, (n,)), np.full(k, 1.0 / sigma_new)])
    local_all = np.concatenate([np.broadcast_to(problem.local_position_m, (c, n, 3)), new_local], axis=1)
    ref_all = np.concatenate([np.broadcast_to(problem.ref_position_m, (c, n, 3)), new_ref], axis=1)
    ranges, jacs, ways = [], [], []
    for rot, t in zip(hyp.rotations, hyp.translations):
        d_old, j_old = predicted_ranges(rot, t, problem.ref_position_m, problem.local_position_m, model)
        d_new, j_new = predicted_ranges(rot, t, new_ref, new_local, model)
        ranges.append(np.concatenate([np.broadcast_to(d_old, (c, n)), d_new], axis=1) * weights)
        jacs.append(np.concatenate([np.broadcast_to(j_old, (c, n, dof)), j_new], axis=1) * weights[:, None])
        ways.append(rotate_rows(rot, local_all.reshape(-1, 3)).reshape(c, n + k, 3) + t)
    h = len(ranges)
    threshold_alt = float(special.chdtri(dof, 1.0 - LEVEL))  # the ambiguity test's (likelihood_ratio_close) at 95 %
    threshold_wp = float(special.chdtri(3, 1.0 - LEVEL))  # the waypoint region's
    truths = min(h, int(hyp.is_minimum.sum()) + truth_samples)  # the minima and the first region samples
    prior = np.exp(-0.5 * (hyp.stat[:truths] - hyp.stat[:truths].min()))  # the flown likelihood of each as the truth
    prior /= prior.sum()
    p_ok, p_unamb, log_width, sep = np.zeros(c), np.zeros(c), np.zeros((c, 3)), np.full(c, np.inf)
    for i in range(h):
        others = [j for j in range(h) if j != i]
        if i >= truths:  # a sample is a hypothesis, not tried as the truth (the time bound)
            continue
        # separating every other j (re-fitted, one batch of candidates x hypotheses) from a true i
        count = len(others)
        stat_j, rot_j, t_j = refit(np.repeat(hyp.rotations[others], c, axis=0), np.repeat(hyp.translations[others], c, axis=0),
                                   np.tile(ranges[i] / weights, (count, 1)), np.tile(ref_all, (count, 1, 1)), np.tile(local_all, (count, 1, 1)),
                                   weights, model, REFIT_ITERATIONS)
        moved = (np.einsum("bij,bmj->bmi", rot_j, np.tile(local_all, (count, 1, 1))) + t_j[:, None, :]).reshape(count, c, n + k, 3)
        lam = {j: stat_j.reshape(count, c)[q] for q, j in enumerate(others)}
        refitted = {j: moved[q] for q, j in enumerate(others)}
        cov = np.linalg.pinv(np.einsum("cmd,cme->cde", jacs[i], jacs[i]), hermitian=True)  # the CRLB of all ranges at i
        g = waypoint_jacobian(hyp.rotations[i], local_all.reshape(-1, 3), model).reshape(c, n + k, 3, dof)
        half = np.sqrt(threshold_wp * np.maximum(np.einsum("cmad,cde,cmae->cma", g, cov, g), 0.0))  # (C, N + K, 3)
        reach = np.sqrt(np.sum(half**2, axis=2))  # (C, N + K)
        extent = half.copy()
        reject = np.ones(c)
        for j, value in lam.items():
            # a re-fit within i's predicted ellipsoids is i's own basin after the move: it widens i's
            # region if not rejected; one further away is another solution: it must be rejected
            apart = np.median(np.linalg.norm(refitted[j] - ways[i], axis=2) / np.maximum(reach, 1e-300), axis=1) > 1.0
            kept = special.chndtr(threshold_wp, 1, value) >= INSIDE_CHANCE  # j may lie inside the realised region
            extent = np.where((kept & ~apart)[:, None, None], np.maximum(extent, np.abs(refitted[j] - ways[i]) + half), extent)
            reject *= np.where(apart, 1.0 - special.chndtr(threshold_alt, 1, value), 1.0)
            if hyp.is_minimum[i] and hyp.is_minimum[j]:
                sep = np.where(apart, np.minimum(sep, value), sep)
        widest = np.median(extent.max(axis=2), axis=1)
        limit = WEAK_EXTENT_FRACTION * np.median(ranges[i] / weights, axis=1)
        p_strong = special.ndtr((np.log(limit) - np.log(np.maximum(widest, 1e-300))) / LOG_WIDTH_SPREAD)
        p_ok += prior[i] * reject * p_strong
        p_unamb += prior[i] * reject
        log_width += prior[i] * np.log(np.maximum(np.median(extent, axis=1), 1e-300))
    width = np.exp(log_width)
    out = []
    for m in range(c):
        status = "ok" if p_ok[m] >= 0.5 else ("ambiguous" if p_unamb[m] < 0.5 else "weak")
        out.append(Prediction(status, float(p_ok[m]), float(p_unamb[m]), width[m], float(sep[m])))
    return out


def choose(predictions: list[Prediction]) -> int:
    """The index of the best prediction: the largest p_ok, and among those within ``P_OK_TIE`` of
    it the smallest predicted half-width (its largest axis); the first on a tie (deterministic)."""
    best = max(p.p_ok for p in predictions)
    close = [i for i, p in enumerate(predictions) if p.p_ok >= best - P_OK_TIE]
    return min(close, key=lambda i: (float(np.max(predictions[i].region_half_width_m)), i))


def _resolves(now: Status, predicted: Prediction, held: Prediction, minima: int) -> str:
    gain = f"p_ok {predicted.p_ok:.2f} against {held.p_ok:.2f} holding the current velocity"
    if now == Status.AMBIGUOUS or minima > 1:
        what = (f"separates the {minima} minima the flown ranges allow (smallest expected likelihood-ratio statistic "
                f"{predicted.discrimination:.1f})" if minima > 1 else "adds the ranges a unique solution needs")
    elif now == Status.WEAK:
        what = "shrinks the 95 % region that makes the estimate weak"
    else:
        what = "keeps the estimate determined and shrinks its 95 % region"
    width = ", ".join(f"{v:.3g}" for v in predicted.region_half_width_m)
    return f"{what}: predicted {predicted.status} ({gain}), 95 % half-width [{width}] m"


def region_prediction(problem: RangeProblem, hyp: Hypotheses, new_ref: np.ndarray, new_local: np.ndarray, sigma_flown: np.ndarray, sigma_new: float,
                      model: Model) -> np.ndarray:
    """(3,) the predicted 95 % half-width of one continuation by the pipeline's own region
    (:func:`fglocal.pipeline.regions.compute_region`, the likelihood-ratio walks and their ellipsoids)
    on the noise-free ranges that each of the ``REGION_TRUTHS`` most likely minima predicts over all
    rows, the other minima supplied too: the median over waypoints per world axis, the geometric
    mean over those truths weighted by their flown likelihood."""
    from fglocal.pipeline.regions import RegionSettings, compute_region

    ref = np.vstack([problem.ref_position_m, new_ref])
    local = np.vstack([problem.local_position_m, new_local])
    sigma = np.concatenate([np.broadcast_to(sigma_flown, (problem.num_measurements,)), np.full(len(new_local), sigma_new)])
    minima = [int(i) for i in np.argsort(np.where(hyp.is_minimum, hyp.stat, np.inf), kind="stable")[:REGION_TRUTHS] if hyp.is_minimum[i]]
    weights = np.exp(-0.5 * (hyp.stat[minima] - hyp.stat[minima].min()))
    log_width = np.zeros(3)
    for w, i in zip(weights / weights.sum(), minima):
        ranges, _ = predicted_ranges(hyp.rotations[i], hyp.translations[i], ref, local, model)
        supplied = [(hyp.rotations[i], hyp.translations[i])] + [(hyp.rotations[j], hyp.translations[j]) for j in np.nonzero(hyp.is_minimum)[0] if j != i]
        region = compute_region(RangeProblem(ref, local, ranges, sigma_m=sigma, agent=problem.agent), model, supplied, RegionSettings())
        log_width += w * np.log(np.maximum(np.median(region.waypoint_extents_m(), axis=0), 1e-300))
    return np.exp(log_width)


def _reported(prediction: Prediction, width: np.ndarray, problem: RangeProblem, new_ranges_m: np.ndarray) -> Prediction:
    """The prediction with the region's half-width, its ``weak`` factor recomputed from it (as the criterion's, 4.)."""
    limit = WEAK_EXTENT_FRACTION * float(np.median(np.concatenate([problem.range_m, new_ranges_m])))
    p_strong = float(special.ndtr((np.log(limit) - np.log(max(float(np.max(width)), 1e-300))) / LOG_WIDTH_SPREAD))
    p_ok = prediction.p_unambiguous * p_strong
    status = "ok" if p_ok >= 0.5 else ("ambiguous" if prediction.p_unambiguous < 0.5 else "weak")
    return dataclasses.replace(prediction, status=status, p_ok=p_ok, region_half_width_m=np.asarray(width, dtype=float))


def propose(problem: RangeProblem | StarProblem, params: ProposeParams, result_now: AgentResult | None = None):
    """Propose the next waypoints for one agent (a :class:`Proposal`) or every agent of a star
    problem (a dict of them).

    Args:
        problem: the ranges flown so far, with their times (a measurement CSV's rows).
        params: the limits and the move (:class:`ProposeParams`).
        result_now: the flown solve, when the caller has it already (the tracker); solved here otherwise.

    Raises:
        InputError: a bad parameter, or a problem without times.
        ProblemError: the flown ranges give no pose to plan from.
    """
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams

    if isinstance(problem, StarProblem):
        return {name: propose(agent, params) for name, agent in problem.agents.items()}
    if not isinstance(problem, RangeProblem):
        raise InputError(f"propose takes a RangeProblem or StarProblem (the flown ranges), got {shown(problem)}")
    if not isinstance(params, ProposeParams):
        raise InputError(f"params must be a fglocal.ProposeParams, got {shown(params)}")
    if problem.time_s is None:
        raise InputError(f"agent {problem.agent!r}: a proposal needs the flown ranges' times: add the t column [s] to the measurement CSV")
    start = time.perf_counter()
    model = params.model
    if result_now is None:
        result_now = solve_agent(problem, SolveParams(model=model))
    solved = time.perf_counter() - start
    hyp = hypotheses(problem, result_now, params.region_samples)
    times = problem.time_s
    order = np.argsort(times, kind="stable")
    t_last = float(times[order[-1]])
    new_times = t_last + params.dt_s * np.arange(1, params.waypoints + 1)
    if params.move == ProposeMove.AGENT:
        start_m, velocity = last_state(problem.local_position_m[order], times[order], "agent")
    else:
        start_m, velocity = last_state(problem.ref_position_m[order], times[order], "reference")
    band = params.altitude_band_m
    if band is not None and not band[0] - 1e-9 <= start_m[2] <= band[1] + 1e-9:
        raise InputError(f"--altitude-band {band[0]:g},{band[1]:g}: the {'agent' if params.frame == 'local' else 'reference'}'s last flown "
                         f"z is {start_m[2]:.4g} m ({params.frame} frame), outside the band; widen the band to include it")
    paths, _names = candidate_paths(start_m, velocity, params)
    if params.move == ProposeMove.AGENT:
        assert params.reference_plan is not None  # checked by ProposeParams
        new_ref, new_local = params.reference_plan.at(new_times), paths
    else:
        agent_start, agent_velocity = last_state(problem.local_position_m[order], times[order], "agent")
        new_ref, new_local = paths, agent_start + (new_times - t_last)[:, None] * agent_velocity
    sigma_flown = np.asarray(problem.sigma_m if problem.sigma_m is not None else result_now.sigma_m or 1.0, dtype=float)
    sigma_new = params.sigma_m if params.sigma_m is not None else float(np.mean(sigma_flown))
    # two stages (the time bound): every candidate with the minima as the truth, then the shortlist
    # (and the hold) with the first region samples as the truth too; the choice is among the shortlist
    first = evaluate(problem, hyp, new_ref, new_local, sigma_flown, sigma_new, model)
    ranked = sorted(range(len(first)), key=lambda i: (-round(first[i].p_ok / P_OK_TIE), float(np.max(first[i].region_half_width_m)), i))
    shortlist = sorted({0, *ranked[:SHORTLIST]})
    pick = (lambda a: a[shortlist] if np.ndim(a) == 3 else a)  # noqa: E731
    second = evaluate(problem, hyp, pick(new_ref), pick(new_local), sigma_flown, sigma_new, model, TRUTH_SAMPLES)
    predictions = [first[i] for i in range(len(first))]
    for q, i in enumerate(shortlist):
        predictions[i] = second[q]
    best = shortlist[choose(second)]
    # the chosen continuation and the hold reported with the pipeline's own region on noise-free ranges
    for i in sorted({best, 0}):
        ref_i, local_i = (new_ref, paths[i]) if params.move == ProposeMove.AGENT else (paths[i], new_local)
        width = region_prediction(problem, hyp, ref_i, local_i, sigma_flown, sigma_new, model)
        d_new, _ = predicted_ranges(hyp.rotations[0], hyp.translations[0], ref_i, local_i, model)
        predictions[i] = _reported(predictions[i], width, problem, d_new)
    minima = int(hyp.is_minimum.sum())
    return Proposal(problem.agent, result_now.status, result_now.status_reason, params.frame, new_times, paths[best], paths[0], predictions[best],
                    predictions[0], _resolves(result_now.status, predictions[best], predictions[0], minima),
                    (minima, len(hyp.rotations) - minima), len(paths), time.perf_counter() - start, solved, result_now)
