"""Seeded simulation of distance-only localization scenarios (paper Sec. IV).

A scenario is one reference (GPS) trajectory in world coordinates, one or more GPS-denied agents
with their true world trajectories, each agent's unknown local (INS) frame ``world_T_local``,
and the noisy ranges between the reference and each agent at the same instants.

Everything is drawn from ``numpy.random.default_rng(seed)`` in a fixed order, so the same seed
gives the same scenario on any machine and in any process. The noise is drawn as standard
normal variates and only then scaled by sigma: two scenarios that differ only in SNR share their
geometry and their noise pattern (common random numbers across an SNR sweep).

Noise level, exactly as the paper defines it (Sec. IV-A)::

    SNR_dB = 20 log10(A_signal / A_noise),

with A_signal the mean true distance between the agents and A_noise the RMS amplitude of the
added white Gaussian noise, i.e. its standard deviation: sigma = mean(d) / 10^(SNR_dB / 20).

Geometry defaults (realistic for the UAVs of the paper's flight trial): each trajectory spans
100-2000 m, the agents fly 500-1500 m from the reference, a measurement every 10 s.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

import numpy as np

from fglocal.core.checks import as_real, shown
from fglocal.core.problem import MIN_UNIQUE_MEASUREMENTS, RangeProblem, StarProblem
from fglocal.core.so3 import axis_angle, random_rotation, rz
from fglocal.errors import InputError

TRAJECTORY_KINDS = ("smooth", "random_walk", "parallel_lines", "coplanar", "circle", "figure_eight")
FRAME_KINDS = ("so3", "yaw")

#: Across-size of each trajectory is drawn uniformly from this range [m].
DEFAULT_EXTENT_M = (100.0, 2000.0)
#: Distance between the reference's and each agent's trajectory centres [m].
DEFAULT_SEPARATION_M = (500.0, 1500.0)
#: The local frame's origin is the agent's first position shifted by up to this much per axis [m].
DEFAULT_ORIGIN_OFFSET_M = 1000.0
#: Seconds between measurements.
DEFAULT_PERIOD_S = 10.0
#: Altitude standard deviation of "coplanar" flight, as a fraction of the extent (1 m at 500 m).
COPLANAR_ALTITUDE_FRACTION = 0.002
#: Circles and figure-eights are tilted by an angle drawn from this range [deg] about a random
#: horizontal axis: level circles of two aircraft lie in parallel planes, which admits an exact
#: mirror solution (paper Sec. IV-C); the tilt keeps these kinds generic.
LOOP_TILT_DEG = (10.0, 30.0)
#: Altitude span of "smooth" flight as a fraction of its horizontal span. Smooth flights come
#: close to parallel planes, where a mirror solution nearly fits (paper Sec. IV-C): at 60 dB and
#: N = 30, a few of 200 smooth trials still land in another basin (mean NEES 1620 against a median
#: of 5.6 with this value; 307 against 5.8 with 1/4), so the sweeps default to random_walk.
SMOOTH_ALTITUDE_FRACTION = 0.5
#: Each loop flight covers a number of turns drawn from this range during the measurements.
#: Two circles flown at the same angular rate are degenerate whatever their tilt: d^2(theta)
#: then holds only harmonics 0, 1 and 2 of theta, five numbers for six unknowns (the Fisher
#: information has rank 5), so every flight gets its own rate.
LOOP_TURNS = (0.6, 1.4)


#: The largest finite SNR [dB] simulated: sigma = mean(d) / 10^(SNR / 20) is then 1e-8 of the mean
#: distance, ten times the floor a RangeProblem accepts as a physical noise (MIN_RELATIVE_SIGMA,
#: 1e-9: 180 dB); ``inf`` simulates noiseless ranges.
MAX_SNR_DB = 160.0


def sigma_from_snr(true_range_m: np.ndarray, snr_db: float) -> float:
    """Range noise standard deviation [m] for the paper's SNR: mean(d) / 10^(SNR_dB / 20).

    ``snr_db = inf`` gives 0 (noiseless).
    """
    snr = float(snr_db)
    if math.isnan(snr):
        raise InputError("snr_db is NaN; give the signal-to-noise ratio in dB, e.g. 30")
    if snr == math.inf:
        return 0.0
    if snr > MAX_SNR_DB:
        raise InputError(f"snr_db = {snr:g} dB is above {MAX_SNR_DB:g} dB, where the noise falls below the physical floor; "
                         f"give an SNR up to {MAX_SNR_DB:g} dB, or inf for noiseless")
    return float(np.mean(true_range_m)) / 10.0 ** (snr / 20.0)


def snr_db_of(true_range_m: np.ndarray, noise_m: np.ndarray) -> float:
    """The paper's SNR of a noise realisation: 20 log10(mean true distance / RMS noise) [dB]."""
    rms = float(np.sqrt(np.mean(np.asarray(noise_m) ** 2)))
    return math.inf if rms == 0 else 20.0 * math.log10(float(np.mean(true_range_m)) / rms)


def random_frame(kind: str, rng: np.random.Generator) -> np.ndarray:
    """``world_R_local`` of a local frame: "so3" uniform on SO(3), "yaw" gravity-aligned (Rz only)."""
    if kind == "so3":
        return random_rotation(rng)
    if kind == "yaw":
        return rz(rng.uniform(-math.pi, math.pi))
    raise InputError(f"unknown frame kind {kind!r}; use one of {', '.join(FRAME_KINDS)}")


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _scale_to_extent(points: np.ndarray, extent_m: float) -> np.ndarray:
    """Centre ``points`` and scale them so their largest bounding-box side is ``extent_m``."""
    centred = points - points.mean(axis=0)
    size = float(np.max(np.ptp(centred, axis=0)))
    return centred * (extent_m / size) if size > 0 else centred


def _tilted(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    tilt = math.radians(rng.uniform(*LOOP_TILT_DEG))
    heading = rng.uniform(0, 2 * math.pi)
    axis = np.array([math.cos(heading), math.sin(heading), 0.0])
    return points @ (axis_angle(axis, tilt) @ rz(rng.uniform(0, 2 * math.pi))).T


def trajectory(kind: str, n: int, extent_m: float, rng: np.random.Generator, direction: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) positions of one flight, centred on the origin, ``extent_m`` across [m].

    Kinds:
        smooth: random smooth flight, three random harmonics per axis, altitude span
            ``SMOOTH_ALTITUDE_FRACTION`` of the horizontal one.
        random_walk: cumulative sum of isotropic Gaussian steps.
        parallel_lines: a straight line along ``direction`` (a random unit vector if None); give
            every agent of a scenario the same direction to make the lines parallel.
        coplanar: smooth horizontal flight with altitude variations of
            ``COPLANAR_ALTITUDE_FRACTION * extent_m`` (nearly coplanar, like the real flight).
        circle, figure_eight: ``LOOP_TURNS`` turns of a loop (lemniscate of Gerono for the
            eight), tilted by ``LOOP_TILT_DEG``, starting at a random phase.
    """
    s = np.linspace(0.0, 1.0, n)
    if kind in ("smooth", "coplanar"):
        harmonics = np.arange(1, 4)
        amp = rng.standard_normal((3, 3)) / harmonics[None, :]  # (axis, harmonic), 1/k roll-off
        phase = rng.uniform(0, 2 * math.pi, (3, 3))
        points = np.stack([np.sum(amp[a] * np.sin(np.pi * harmonics * s[:, None] + phase[a]), axis=1) for a in range(3)], axis=1)
        if kind == "coplanar":
            flat = _scale_to_extent(points * [1.0, 1.0, 0.0], extent_m)
            flat[:, 2] = rng.standard_normal(n) * COPLANAR_ALTITUDE_FRACTION * extent_m
            return flat
        horizontal = _scale_to_extent(points * [1.0, 1.0, 0.0], extent_m)
        vertical = _scale_to_extent(points[:, 2:3], extent_m * SMOOTH_ALTITUDE_FRACTION)
        return np.hstack([horizontal[:, :2], vertical])
    if kind == "random_walk":
        return _scale_to_extent(np.cumsum(rng.standard_normal((n, 3)), axis=0), extent_m)
    if kind == "parallel_lines":
        d = _unit(rng) if direction is None else np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        return _scale_to_extent((s[:, None] - 0.5) * d[None, :], extent_m)
    if kind in ("circle", "figure_eight"):
        turns = rng.uniform(*LOOP_TURNS)
        angle = 2 * math.pi * turns * s + rng.uniform(0, 2 * math.pi)
        if kind == "circle":
            flat = np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
        else:
            flat = np.stack([np.sin(angle), np.sin(angle) * np.cos(angle), np.zeros(n)], axis=1)
        return _scale_to_extent(_tilted(flat, rng), extent_m)
    raise InputError(f"unknown trajectory kind {kind!r}; use one of {', '.join(TRAJECTORY_KINDS)}")


@dataclasses.dataclass(frozen=True)
class AgentTruth:
    """Ground truth of one GPS-denied agent.

    Attributes:
        world_R_local: the true rotation of the agent's local frame (p_world = R p_local + T).
        world_t_local: the true translation T [m].
        world_position_m: (N, 3) the agent's true world positions [m].
        true_range_m: (N,) noiseless distances to the reference [m].
        noise_m: (N,) measured minus true range [m]: sigma times a standard normal draw, except
            that a range that would come out negative is folded back to its absolute value.
    """

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    world_position_m: np.ndarray
    true_range_m: np.ndarray
    noise_m: np.ndarray

    @property
    def world_T_local(self):
        import gtsam

        return gtsam.Pose3(gtsam.Rot3(self.world_R_local), np.asarray(self.world_t_local, dtype=float))


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A simulated star problem and its ground truth.

    Attributes:
        star: the measurements, as :func:`fglocal.io.csv_files.read_measurements_csv` would return
            them (sigma per row unless noiseless).
        truth: each agent's :class:`AgentTruth`, keyed like ``star.agents``.
        kind: trajectory kind (see :data:`TRAJECTORY_KINDS`).
        frame: local-frame kind (see :data:`FRAME_KINDS`).
        snr_db: the paper's SNR [dB] that set sigma (None when sigma was given directly).
        sigma_m: per-agent range noise standard deviation [m] (0 when noiseless).
        seed: the seed it was drawn from (an int or a list of ints).
    """

    star: StarProblem
    truth: Mapping[str, AgentTruth]
    kind: str
    frame: str
    snr_db: float | None
    sigma_m: Mapping[str, float]
    seed: object

    def __post_init__(self) -> None:
        object.__setattr__(self, "truth", MappingProxyType(dict(self.truth)))
        object.__setattr__(self, "sigma_m", MappingProxyType(dict(self.sigma_m)))

    def problem(self, agent: str | None = None) -> RangeProblem:
        """One agent's problem (the first agent by default)."""
        return self.star.agents[agent or next(iter(self.star.agents))]

    def truth_of(self, agent: str | None = None) -> AgentTruth:
        return self.truth[agent or next(iter(self.truth))]


def _check_choice(value: str, choices: tuple[str, ...], option: str) -> None:
    if value not in choices:
        raise InputError(f"{option} {shown(value)} is not a known kind; use one of {', '.join(choices)}")


def simulate(n: int, snr_db: float | None = None, sigma_m: float | None = None, seed=0, agents: int = 1,
             kind: str = "random_walk", frame: str = "so3", extent_m: tuple[float, float] = DEFAULT_EXTENT_M,
             separation_m: tuple[float, float] = DEFAULT_SEPARATION_M, period_s: float = DEFAULT_PERIOD_S) -> Scenario:
    """Draw one scenario.

    Args:
        n: measurements per agent (>= 7 for a unique solution, paper Sec. II-B).
        snr_db: the paper's SNR [dB] per agent (``inf`` for noiseless); exclusive with ``sigma_m``.
        sigma_m: range noise standard deviation [m] instead of an SNR (0 for noiseless).
        seed: anything ``numpy.random.default_rng`` accepts (int, list of ints, SeedSequence).
        agents: number of GPS-denied agents, each ranging to the one reference.
        kind: trajectory kind of every flight (:data:`TRAJECTORY_KINDS`).
        frame: "so3" (uniform local-frame rotation) or "yaw" (gravity-aligned INS frame).
        extent_m: range of each trajectory's across-size [m].
        separation_m: range of the distance between the reference's and an agent's centres [m].
        period_s: time between measurements [s].

    Raises:
        InputError: a bad size, noise level or kind (the message names the option and the fix).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < MIN_UNIQUE_MEASUREMENTS:
        raise InputError(f"n = {shown(n)}: give at least {MIN_UNIQUE_MEASUREMENTS} measurements per agent (fewer do not determine R and T uniquely)")
    if not isinstance(agents, (int, np.integer)) or agents < 1:
        raise InputError(f"agents = {shown(agents)}: give a positive number of GPS-denied agents")
    _check_choice(kind, TRAJECTORY_KINDS, "kind")
    _check_choice(frame, FRAME_KINDS, "frame")
    if (snr_db is None) == (sigma_m is None):
        raise InputError("give exactly one of snr_db (the paper's SNR in dB) and sigma_m (noise in metres)")
    if snr_db is not None:
        snr_db = as_real(snr_db, "snr_db", "the SNR in dB, e.g. 30") if snr_db != math.inf else math.inf
        if not -MAX_SNR_DB <= snr_db <= MAX_SNR_DB and snr_db != math.inf:
            raise InputError(f"snr_db = {snr_db:g}: give an SNR from {-MAX_SNR_DB:g} to {MAX_SNR_DB:g} dB, or inf for noiseless")
    if sigma_m is not None:
        sigma_m = as_real(sigma_m, "sigma_m", "a noise standard deviation in metres")
    if sigma_m is not None and not (math.isfinite(float(sigma_m)) and float(sigma_m) >= 0):
        raise InputError(f"sigma_m = {shown(sigma_m)}: give a finite, non-negative noise standard deviation in metres")

    rng = np.random.default_rng(seed)
    n = int(n)
    direction = _unit(rng)  # shared by every flight of a parallel_lines scenario
    ref_world = trajectory(kind, n, rng.uniform(*extent_m), rng, direction) + rng.uniform(-1e3, 1e3, 3) * [1, 1, 0] + [0, 0, rng.uniform(200, 500)]
    time_s = period_s * np.arange(n)
    problems: dict[str, RangeProblem] = {}
    truths: dict[str, AgentTruth] = {}
    sigmas: dict[str, float] = {}
    for index in range(int(agents)):
        name = f"uav{index + 2}"  # the reference is UAV1, as in the paper's trial
        offset = _unit(rng) * [1.0, 1.0, 0.3]
        offset *= rng.uniform(*separation_m) / np.linalg.norm(offset)
        agent_world = trajectory(kind, n, rng.uniform(*extent_m), rng, direction) + ref_world.mean(axis=0) + offset
        world_R_local = random_frame(frame, rng)
        world_t_local = agent_world[0] + rng.uniform(-DEFAULT_ORIGIN_OFFSET_M, DEFAULT_ORIGIN_OFFSET_M, 3)
        local = (agent_world - world_t_local) @ world_R_local  # R^T (p_world - T), row-wise
        true_range = np.linalg.norm(agent_world - ref_world, axis=1)
        unit_noise = rng.standard_normal(n)  # drawn before sigma is known: common random numbers
        sigma = sigma_from_snr(true_range, snr_db) if snr_db is not None else float(sigma_m or 0.0)
        # A range sensor reports a distance, never a negative number: at low SNR (sigma near the
        # distance itself; 10 dB is sigma = 0.32 mean(d)) a draw below zero is folded back, so
        # the noise that was really added is recorded as measured - true.
        measured = np.abs(true_range + sigma * unit_noise)
        noise = measured - true_range
        problems[name] = RangeProblem(ref_world, local, measured, np.full(n, sigma) if sigma > 0 else None, time_s, name)
        truths[name] = AgentTruth(world_R_local, world_t_local, agent_world, true_range, noise)
        sigmas[name] = sigma
    seed_record = seed.entropy if isinstance(seed, np.random.SeedSequence) else seed
    return Scenario(StarProblem(problems, source="simulated"), truths, kind, frame, None if snr_db is None else float(snr_db), sigmas, _jsonable_seed(seed_record))


def _jsonable_seed(seed):
    if isinstance(seed, (int, np.integer)):
        return int(seed)
    if isinstance(seed, (list, tuple, np.ndarray)):
        return [int(s) for s in seed]
    return repr(seed)


def truth_document(scenario: Scenario) -> dict:
    """The ground truth as a JSON-ready dict (what ``fglocal simulate`` writes beside the CSV)."""
    snr = scenario.snr_db
    return {
        "kind": scenario.kind,
        "frame": scenario.frame,
        "snr_db": None if snr is None or not math.isfinite(snr) else snr,
        "noiseless": all(s == 0 for s in scenario.sigma_m.values()),
        "seed": scenario.seed,
        "conventions": "p_world = rotation @ p_local + translation (world_T_local); lengths in metres",
        "agents": {
            name: {
                "rotation": truth.world_R_local.tolist(),
                "translation": truth.world_t_local.tolist(),
                "sigma_m": scenario.sigma_m[name],
                "world_position_m": truth.world_position_m.tolist(),
                "true_range_m": truth.true_range_m.tolist(),
            }
            for name, truth in scenario.truth.items()
        },
    }


def truth_path_for(csv_path: str | Path) -> Path:
    """``scenario.csv`` -> ``scenario.truth.json`` (beside it)."""
    path = Path(csv_path)
    return path.with_name(path.stem + ".truth.json")


def write_scenario(csv_path: str | Path, scenario: Scenario) -> tuple[Path, Path]:
    """Write the measurements (the CSV ``fglocal solve`` reads) and the truth JSON beside them:
    both paths are checked before either is written, and both are replaced together or not at
    all (:func:`fglocal.io.atomic.atomic_outputs`)."""
    from fglocal.io.atomic import atomic_outputs, check_output_path
    from fglocal.io.csv_files import write_measurements

    csv_path = check_output_path(csv_path, "the scenario CSV")
    truth = check_output_path(truth_path_for(csv_path), "the truth file")
    with atomic_outputs([csv_path, truth], newline="") as (csv_handle, truth_handle):
        write_measurements(csv_handle, scenario.star)
        truth_handle.write(json.dumps(truth_document(scenario), indent=1) + "\n")
    return csv_path, truth


def read_truth(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read a truth JSON: agent -> (world_R_local, world_t_local)."""
    try:
        document = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read the truth JSON ({exc}); give the file fglocal simulate wrote") from None
    return {name: (np.array(a["rotation"]), np.array(a["translation"])) for name, a in document["agents"].items()}
