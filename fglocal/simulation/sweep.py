"""Monte Carlo sweeps over SNR, measurement count, trajectory kind and method.

A sweep is a grid of cells (kind x SNR x N x method) with ``trials`` random scenarios per
(kind, SNR, N). One *trial* draws one scenario and runs every method on it (so the methods are
compared on the same geometry and noise), plus, optionally, a brute-force search for the best
cost. Trials are independent and seeded from ``[seed, kind, N, trial]`` alone
(:func:`trial_seed`), so every trial gives the same numbers whether the sweep runs serially, on
a local process pool or on a Dask cluster, and whatever else is in the grid. The SNR is not part
of the seed: the same trial at 10, 20 and 30 dB has the same geometry and the same noise pattern,
scaled (common random numbers).

Results stream to a JSON-lines file as trials finish: a header line with the grid, then one line
per trial, keyed by its ``id``. Rerunning the same sweep on the same file skips the trials already
there (an interrupted sweep keeps what it did and resumes). :func:`summarize` groups the trials
by cell in a fixed order, so the summary does not depend on the order trials finished in.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from fglocal.core.drift_spec import DriftSpec
from fglocal.core.options import RobustLoss
from fglocal.core.parallel import check_dask_address
from fglocal.core.problem import MIN_UNIQUE_MEASUREMENTS, RangeProblem
from fglocal.core.so3 import random_rotation
from fglocal.drift.chain import solve_drift
from fglocal.errors import InputError, ProblemError, SolverError
from fglocal.simulation.scenario import FRAME_KINDS, MAX_SNR_DB, TRAJECTORY_KINDS, simulate

#: Methods a sweep can compare.
METHODS = {
    "sdp_lm": "the paper's pipeline: SDP relaxation, one rank-1 rounding, then gtsam Levenberg-Marquardt",
    "fglocal": "fglocal's default: SDP, the multi-hypothesis search, gtsam LM polish (solve_agent)",
    "sdp_gf": "SDP relaxation, then the paper's gradient flow on SO(3) x R^3",
    "naive_lm": "gtsam Levenberg-Marquardt from a naive start (R = I, centroids aligned)",
}
#: A method "reaches the best cost" when its cost (0.5 chi-square) is within these tolerances
#: of the lowest cost found for the trial by any method or the brute-force search.
BEST_COST_RELATIVE_TOL = 1e-6
BEST_COST_ABSOLUTE_TOL = 1e-3
#: The level of the waypoint regions and of the Gaussian ellipsoids whose coverage a sweep reports.
COVERAGE_LEVEL = 0.95
FORMAT_VERSION = 2
#: The methods that are the paper's pipeline (or its naive-start baseline): 6-DOF R and T, no range
#: calibration, least squares. Only ``fglocal`` takes another model, the calibration or a robust loss.
PAPER_METHODS = ("sdp_lm", "sdp_gf", "naive_lm")


@dataclasses.dataclass(frozen=True)
class MeasurementSpec:
    """What the trials' ranges are and what the solver estimates (issue 20: every model and range
    calibration in a sweep).

    Attributes:
        model: the pose model solved for (:data:`fglocal.models.MODEL_NAMES`); each scenario's true
            frame is projected onto it (the world trajectories kept), so the truth is one of its poses.
        estimate_bias, estimate_scale: the range calibration estimated (``--estimate-bias``/``--estimate-scale``).
        robust: a robust estimator (:class:`fglocal.core.options.RobustLoss` or its name) or None.
        true_bias_m, true_scale: the ranges' true calibration, d = (1 + k) |p - x| + b + noise.
        ins_drift: None, or the :class:`fglocal.core.drift_spec.DriftSpec` the trials are solved with
            (``--ins-drift``): the method fglocal runs the drift chain on each trial (the scenarios'
            frames are rigid, the chain's zero-drift special case), so the sweep measures what
            modelling drift costs and whether its marginals stay honest where the INS does not drift;
            the frame reported is the chain's at the first waypoint, and the CRLB column stays the
            rigid bound (the chain's is never below it).
    """

    model: str = "6dof"
    estimate_bias: bool = False
    estimate_scale: bool = False
    robust: str | None = None
    true_bias_m: float = 0.0
    true_scale: float = 0.0
    ins_drift: DriftSpec | None = None

    def __post_init__(self) -> None:
        from fglocal.core.calibration import PHYSICAL_SCALE_FACTOR

        if self.ins_drift is not None and not isinstance(self.ins_drift, DriftSpec):
            raise InputError(f"ins_drift must be None or a fglocal.DriftSpec (parse a spec with fglocal.DriftSpec.parse), got {type(self.ins_drift).__name__}")
        from fglocal.models import MODEL_NAMES

        if self.model not in MODEL_NAMES:
            raise InputError(f"--model {self.model!r} is unknown; use one of {', '.join(MODEL_NAMES)}")
        for name in ("estimate_bias", "estimate_scale"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.robust is not None:
            object.__setattr__(self, "robust", RobustLoss.parse(self.robust, "--robust"))
        low, high = PHYSICAL_SCALE_FACTOR
        if not (math.isfinite(self.true_bias_m) and abs(self.true_bias_m) <= 1e5):
            raise InputError(f"--range-bias {self.true_bias_m!r}: give a finite bias of at most 1e5 m")
        if not (math.isfinite(self.true_scale) and low < 1.0 + self.true_scale < high):
            raise InputError(f"--range-scale {self.true_scale!r}: 1 + k must lie in ({low:g}, {high:g}) for a ranging sensor")

    @property
    def is_paper(self) -> bool:
        """The paper's measurement model and estimator: 6 DOF, no calibration, least squares."""
        return self.model == "6dof" and not self.estimate_bias and not self.estimate_scale and self.robust is None and self.ins_drift is None

    def solve_params(self, **overrides):
        from fglocal.models import get_model
        from fglocal.pipeline.params import SolveParams

        return SolveParams(model=get_model(self.model), estimate_bias=self.estimate_bias, estimate_scale=self.estimate_scale, robust=self.robust,
                           ins_drift=self.ins_drift, **overrides)


@dataclasses.dataclass(frozen=True)
class SweepGrid:
    """The cells of a sweep and how each trial is drawn.

    Attributes:
        snr_db: SNR levels in the paper's definition [dB], finite.
        n: measurement counts per trial (>= 7).
        trials: random scenarios per (kind, SNR, N).
        seed: the sweep's root seed.
        kinds: trajectory kinds (:data:`fglocal.simulation.TRAJECTORY_KINDS`).
        methods: methods to compare (:data:`METHODS`).
        frame: local-frame kind, "so3" or "yaw".
        brute_force_starts: random-start LM runs per trial to find the best cost (0: off).
        measurement: the model, range calibration and loss (:class:`MeasurementSpec`; the paper's by default).
    """

    snr_db: tuple[float, ...]
    n: tuple[int, ...]
    trials: int
    seed: int = 1
    kinds: tuple[str, ...] = ("random_walk",)
    methods: tuple[str, ...] = ("fglocal",)
    frame: str = "so3"
    brute_force_starts: int = 0
    measurement: MeasurementSpec = MeasurementSpec()

    def __post_init__(self) -> None:
        object.__setattr__(self, "snr_db", tuple(float(s) for s in self.snr_db))
        object.__setattr__(self, "n", tuple(int(v) for v in self.n))
        object.__setattr__(self, "kinds", tuple(self.kinds))
        object.__setattr__(self, "methods", tuple(self.methods))
        if not self.snr_db or not all(math.isfinite(s) for s in self.snr_db):
            raise InputError(f"--snr {','.join(map(str, self.snr_db)) or '(empty)'}: give finite SNR levels in dB, e.g. --snr 10,20,30")
        if max(abs(s) for s in self.snr_db) > MAX_SNR_DB:
            raise InputError(f"--snr {','.join(f'{s:g}' for s in self.snr_db)}: give SNR levels from {-MAX_SNR_DB:g} to {MAX_SNR_DB:g} dB (a smaller noise is not physical)")
        if not self.n or min(self.n) < MIN_UNIQUE_MEASUREMENTS:
            raise InputError(f"--n {','.join(map(str, self.n)) or '(empty)'}: every measurement count must be >= {MIN_UNIQUE_MEASUREMENTS}, e.g. --n 7,10,30")
        if self.trials < 1:
            raise InputError(f"--trials {self.trials}: give at least 1 trial per cell")
        for kind in self.kinds:
            if kind not in TRAJECTORY_KINDS:
                raise InputError(f"--kind {kind!r} is unknown; use one of {', '.join(TRAJECTORY_KINDS)}")
        for method in self.methods:
            if method not in METHODS:
                raise InputError(f"--method {method!r} is unknown; use one of {', '.join(METHODS)}")
        if not self.kinds or not self.methods:
            raise InputError("--kind and --method need at least one value each")
        if self.frame not in FRAME_KINDS:
            raise InputError(f"--frame {self.frame!r} is unknown; use one of {', '.join(FRAME_KINDS)}")
        if self.brute_force_starts < 0:
            raise InputError(f"--brute-force {self.brute_force_starts}: give 0 (off) or a positive number of random starts")
        if not isinstance(self.measurement, MeasurementSpec):
            raise InputError(f"measurement must be a fglocal MeasurementSpec, got {type(self.measurement).__name__}")
        paper = [m for m in self.methods if m in PAPER_METHODS]
        if paper and not self.measurement.is_paper:
            raise InputError(f"--method {','.join(paper)}: the paper's pipeline lifts only R and T of a 6-DOF frame (16 unknowns) and fits least "
                             "squares, so it has no yaw-only parameters, range bias or scale unknowns, robust loss, or drifting frame; use --method "
                             "fglocal with --model, --estimate-bias, --estimate-scale, --robust or --ins-drift")
        if self.measurement.ins_drift is not None and self.brute_force_starts:
            raise InputError("--brute-force searches the 6 unknowns of one rigid frame, while --ins-drift solves one frame per waypoint; drop one of them")
        if self.measurement.robust is not None and self.brute_force_starts:
            raise InputError("--brute-force finds the least-squares minimum, which a --robust estimate does not minimise; drop one of them")
        if self.measurement.model != "6dof" and self.frame == "so3":
            raise InputError(f"--model {self.measurement.model} takes the local frame's roll and pitch as known (gravity-aligned): "
                             "draw such frames with --frame yaw")

    def config(self) -> dict:
        """The grid as JSON (written as the results file's header; resuming requires a match). The
        measurement spec appears only when it is not the paper's default, so that older results
        files of default sweeps still resume."""
        config = dataclasses.asdict(self) | {"snr_db": list(self.snr_db), "n": list(self.n), "kinds": list(self.kinds), "methods": list(self.methods)}
        if self.measurement == MeasurementSpec():
            del config["measurement"]
        return config

    def trials_specs(self) -> list[TrialSpec]:
        return [TrialSpec(kind, snr, n, trial, self.seed, self.methods, self.frame, self.brute_force_starts, self.measurement)
                for kind in self.kinds for snr in self.snr_db for n in self.n for trial in range(self.trials)]


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """One trial: a scenario of ``kind`` with ``n`` ranges at ``snr_db``, solved by each method."""

    kind: str
    snr_db: float
    n: int
    trial: int
    seed: int
    methods: tuple[str, ...]
    frame: str = "so3"
    brute_force_starts: int = 0
    measurement: MeasurementSpec = MeasurementSpec()

    @property
    def id(self) -> str:
        return f"{self.kind}|snr={self.snr_db:g}|n={self.n}|trial={self.trial}"


def trial_seed(seed: int, kind: str, n: int, trial: int) -> list[int]:
    """Entropy of one trial's scenario: independent of the SNR and of the rest of the grid."""
    return [int(seed), TRAJECTORY_KINDS.index(kind), int(n), int(trial)]


def _cost(problem: RangeProblem, world_R_local, world_t_local) -> float:
    from fglocal.pipeline.refine import whitened_cost

    return whitened_cost(problem, world_R_local, world_t_local, sigma_m=problem.sigma_m if problem.sigma_known else None)


def brute_force_best_cost(problem: RangeProblem, starts: int, rng: np.random.Generator, measurement: MeasurementSpec = MeasurementSpec()) -> float:
    """The lowest cost 0.5 sum(((r / sigma)^2) of the measurement model found by LM from ``starts``
    random starts: R uniform on SO(3) projected onto the model, the agent's centroid uniform in a
    ball of twice the mean range around the reference's centroid, the range calibration at 0 and
    free where estimated (least squares: the robust loss's minimum is not comparable)."""
    from fglocal.pipeline.refine import AgentGraph

    params = measurement.solve_params()
    graph = AgentGraph(problem, params.model, problem.sigma_m, calibration=params.calibration)
    ref_c = problem.ref_position_m.mean(axis=0)
    local_c = problem.local_position_m.mean(axis=0)
    radius = 2.0 * float(np.mean(problem.range_m))
    best = math.inf
    for _ in range(int(starts)):
        rot = random_rotation(rng)
        direction = rng.standard_normal(3)
        centre = ref_c + radius * rng.uniform() ** (1 / 3) * direction / np.linalg.norm(direction)
        refinement = graph.optimize(rot, centre - rot @ local_c)
        best = min(best, refinement.final_cost if not measurement.is_paper else _cost(problem, refinement.world_R_local, refinement.world_t_local))
    return best


def waypoint_coverage(result, truth_waypoints_m: np.ndarray, local_position_m: np.ndarray) -> tuple[float | None, float | None]:
    """Fractions of the true waypoints inside the result's 95 % regions and inside the 95 %
    ellipsoids of its Gaussian (gtsam marginal) waypoint covariances; None where not computed."""
    import gtsam
    from scipy import stats

    from fglocal.models import get_model
    from fglocal.pipeline.uncertainty import point_covariances_world

    region = None if result.region is None else float(np.mean(result.region.contains_waypoints(truth_waypoints_m)))
    gaussian = None
    if result.covariance is not None:
        if result.world_sigmas is not None:  # each waypoint's own covariance (a drift chain's is not the frame's propagated)
            covs = np.asarray(result.world_sigmas.waypoint_covariance_m2, dtype=float)
        else:
            pose = gtsam.Pose3(gtsam.Rot3(result.world_R_local), np.asarray(result.world_t_local, dtype=float))
            covs = point_covariances_world(pose, local_position_m, result.covariance)
        err = truth_waypoints_m - result.waypoints_world_m
        q = get_model(result.model).waypoint_dims  # 2 for the planar model: its covariances are flat in z
        if q == 3:
            m2 = np.einsum("ni,ni->n", err, np.linalg.solve(covs, err[..., None])[..., 0])
        else:
            m2 = np.einsum("ni,nij,nj->n", err, np.linalg.pinv(covs, rcond=1e-9, hermitian=True), err)
        gaussian = float(np.mean(m2 <= stats.chi2.ppf(COVERAGE_LEVEL, q)))
    return region, gaussian


def _method_record(result, truth, seconds: float, local_position_m: np.ndarray) -> dict:
    from fglocal.core.so3 import geodesic_angle_rad, wrap_angle
    from fglocal.models import get_model
    from fglocal.simulation.crlb import direction_error_rad, nees, pose_error_xi

    if result is not None and result.status.value == "unobservable":  # no pose is reported for these
        return {"status": "unobservable", "seconds": seconds}
    if result is None or result.world_R_local is None:
        return {"status": "failed", "seconds": seconds}
    record = {
        "status": result.status.value,
        "translation_error_m": float(np.linalg.norm(result.world_t_local - truth.world_t_local)),
        "rotation_error_deg": float(np.degrees(geodesic_angle_rad(truth.world_R_local, result.world_R_local))),
        "direction_error_deg": float(np.degrees(direction_error_rad(truth.world_t_local, result.world_t_local))),
        "cost": result.cost,
        "nees": None,
        "seconds": seconds,
    }
    if result.estimate_bias:
        record["range_bias_m"] = result.range_bias_m
    if result.estimate_scale:
        record["range_scale"] = result.range_scale
    model = get_model(result.model)
    truth_values = model.parameter_values(truth.world_R_local, truth.world_t_local)
    if truth_values is not None and result.model_covariance is not None:  # the model's own parameters ([yaw, T]): its covariance is full rank there
        err = model.parameter_values(result.world_R_local, result.world_t_local) - truth_values
        err[0] = wrap_angle(err[0])
        record["nees"], record["nees_dof"] = nees(err, result.model_covariance), len(err)
    elif truth_values is None and result.covariance is not None:
        err = pose_error_xi(truth.world_R_local, truth.world_t_local, result.world_R_local, result.world_t_local)
        record["nees"], record["nees_dof"] = nees(err, result.covariance), len(err)
    truth_waypoints = local_position_m @ np.asarray(truth.world_R_local).T + truth.world_t_local
    record["region_coverage"], record["gaussian_coverage"] = waypoint_coverage(result, truth_waypoints, local_position_m)
    return record


def run_trial(spec: TrialSpec) -> dict:
    """Draw the trial's scenario, run every method and the optional brute force; a JSON-ready dict."""
    from fglocal.initialization.sdp import InitialEstimate, sdp_initialize
    from fglocal.pipeline.solve import SolveParams, solve_rigid
    from fglocal.simulation.crlb import model_crlb, problem_crlb

    entropy = trial_seed(spec.seed, spec.kind, spec.n, spec.trial)
    scenario = simulate(spec.n, snr_db=spec.snr_db, seed=entropy, kind=spec.kind, frame=spec.frame)
    problem, truth = trial_problem(scenario, spec.measurement)
    m = spec.measurement
    if m.is_paper:
        bound = problem_crlb(problem, truth.world_R_local, truth.world_t_local)
    else:
        params = m.solve_params()
        bound = model_crlb(problem, truth.world_R_local, truth.world_t_local, params.model, params.calibration,
                           m.true_bias_m if m.estimate_bias else 0.0, m.true_scale if m.estimate_scale else 0.0)
    record: dict = {
        "id": spec.id, "kind": spec.kind, "snr_db": spec.snr_db, "n": spec.n, "trial": spec.trial,
        "sigma_m": scenario.sigma_m[problem.agent],
        "crlb": {
            "singular": bound.singular,
            "translation_var_m2": bound.translation_rms_m**2, "rotation_var_rad2": bound.rotation_rms_rad**2,
            "direction_var_rad2": bound.direction_rms_rad**2, "direction_mean_rad": bound.direction_mean_rad,
        },
        "methods": {},
    }
    sdp_initial, sdp_seconds = None, 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # solver chatter; statuses are recorded per method
        if any(m.startswith("sdp_") for m in spec.methods):
            start = time.perf_counter()
            try:
                sdp_initial = sdp_initialize(problem)
            except (SolverError, ProblemError):
                sdp_initial = None
            sdp_seconds = time.perf_counter() - start
        for method in spec.methods:
            start = time.perf_counter()
            result = None
            try:
                if method == "fglocal":
                    result = solve_rigid(problem, m.solve_params()) if m.ins_drift is None else solve_drift(problem, m.solve_params())
                elif method == "naive_lm":  # the comparison methods as published: the Gaussian marginal only
                    rot = np.eye(3)
                    naive = InitialEstimate(rot, problem.ref_position_m.mean(axis=0) - problem.local_position_m.mean(axis=0), "given")
                    result = solve_rigid(problem, SolveParams(refiner="lm", region=None), initial=naive)
                elif sdp_initial is not None:
                    refiner = "lm" if method == "sdp_lm" else "gradient_flow"
                    result = solve_rigid(problem, SolveParams(refiner=refiner, region=None), initial=sdp_initial)
            except (ProblemError, SolverError):
                result = None
            seconds = time.perf_counter() - start + (sdp_seconds if method.startswith("sdp_") else 0.0)  # fglocal runs its own SDP
            record["methods"][method] = _method_record(result, truth, seconds, problem.local_position_m)
        costs = [m["cost"] for m in record["methods"].values() if m.get("cost") is not None]
        brute = math.inf
        if spec.brute_force_starts > 0:
            rng = np.random.default_rng(entropy + [1])
            brute = brute_force_best_cost(problem, spec.brute_force_starts, rng, m)
        record["brute_force_cost"] = brute if math.isfinite(brute) else None
        best = min(costs + [brute])
        record["best_cost"] = best if math.isfinite(best) else None
        for m in record["methods"].values():
            if m.get("cost") is not None and record["best_cost"] is not None:
                m["reached_best"] = bool(m["cost"] <= best * (1 + BEST_COST_RELATIVE_TOL) + BEST_COST_ABSOLUTE_TOL)
    return _json_ready(record)


def trial_problem(scenario, measurement: MeasurementSpec):
    """(problem, truth) of a trial: the scenario's first agent, its true frame projected onto the
    measurement's model with the world trajectories kept (the INS points re-expressed), and the
    true range calibration applied, d = (1 + k) |p - x| + b + noise (the scenario's noise draw)."""
    problem, truth = scenario.problem(), scenario.truth_of()
    if measurement.model == "6dof" and measurement.true_bias_m == 0.0 and measurement.true_scale == 0.0:
        return problem, truth
    from fglocal.models import get_model

    rot, trans = get_model(measurement.model).project(truth.world_R_local, truth.world_t_local)
    local = (truth.world_position_m - trans) @ rot  # R^T (p_world - T), row-wise
    from fglocal.core.measurement import predicted

    measured = np.abs(predicted(truth.true_range_m, measurement.true_bias_m, measurement.true_scale) + truth.noise_m)
    problem = RangeProblem(problem.ref_position_m, local, measured, problem.sigma_m, problem.time_s, problem.agent)
    return problem, dataclasses.replace(truth, world_R_local=rot, world_t_local=trans, noise_m=measured - truth.true_range_m)


def _json_ready(value):
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


# ---------------------------------------------------------------------------------------------
# Results file


def _header(grid: SweepGrid) -> dict:
    return {"fglocal_sweep": FORMAT_VERSION, "config": grid.config()}


def load_results(path: str | Path, grid: SweepGrid | None = None) -> dict[str, dict]:
    """Trials already in a results file, by id. A truncated last line (an interrupted write) is
    dropped and the file rewritten without it (whole, :mod:`fglocal.io.atomic`).

    Raises:
        InputError: the file is not a sweep results file, holds a line that is not a trial
            record (named by its number), or was written for a different grid.
    """
    from fglocal.io.atomic import write_text_atomic

    path = Path(path)
    if not path.exists():
        return {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the results file ({getattr(exc, 'strerror', None) or exc}); pass another --out") from None
    records: dict[str, dict] = {}
    kept: list[str] = []
    header = None
    for number, line in enumerate(lines):
        try:
            item = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            if number == len(lines) - 1 and number > 0:
                continue  # torn write of an interrupted run
            item = None
        if number == 0:
            if not isinstance(item, dict) or "fglocal_sweep" not in item or not isinstance(item.get("config"), dict):
                raise InputError(f"{path} is not a fglocal sweep results file (line 1 is not its header); pass another --out")
            header = item
        elif not (isinstance(item, dict) and isinstance(item.get("id"), str) and isinstance(item.get("methods"), dict)):
            raise InputError(f"{path}: line {number + 1} is not a sweep trial record; delete that line, or pass another --out")
        else:
            records[item["id"]] = item
        kept.append(line)
    if header is not None and header.get("fglocal_sweep") != FORMAT_VERSION:
        raise InputError(f"{path} was written in sweep format {header.get('fglocal_sweep')} (this fglocal writes {FORMAT_VERSION}: the trials record more); "
                         "pass another --out or delete the file to start over")
    if grid is not None and header is not None and header["config"] != grid.config():
        raise InputError(f"{path} holds a sweep with a different grid ({header['config']}); pass another --out or delete the file to start over")
    if len(kept) != len(lines):
        write_text_atomic(path, "".join(line + "\n" for line in kept))
    return records


#: Grid fields that fix what a trial computes; two sweeps that agree on them compute identical
#: trials for the ids they share.
TRIAL_FIELDS = ("seed", "methods", "frame", "brute_force_starts", "measurement")


def import_trials(source: str | Path, grid: SweepGrid, results_path: str | Path) -> int:
    """Copy into a new results file for ``grid`` the trials of another sweep's file that ``grid``
    also has (same id, same :data:`TRIAL_FIELDS`): they would be computed identically.

    Returns the number of trials copied (0 when ``results_path`` already exists).

    Raises:
        InputError: ``source`` is not a sweep file or its trials are computed differently.
    """
    from fglocal.io.atomic import write_text_atomic

    target = Path(results_path)
    if target.exists():
        return 0
    lines = Path(source).read_text().splitlines() if Path(source).exists() else []
    header = json.loads(lines[0]) if lines else {}
    if "fglocal_sweep" not in header:
        raise InputError(f"{source} is not a fglocal sweep results file")
    theirs, ours = header["config"], grid.config()
    differ = [k for k in TRIAL_FIELDS if theirs.get(k) != ours.get(k)]
    if differ:
        raise InputError(f"{source} computes its trials with other {', '.join(differ)}; its trials cannot be reused for this grid")
    wanted = {spec.id for spec in grid.trials_specs()}
    records = load_results(source)
    kept = [records[i] for i in sorted(wanted & set(records))]
    write_text_atomic(target, json.dumps(_header(grid)) + "\n" + "".join(json.dumps(r) + "\n" for r in kept))
    return len(kept)


# ---------------------------------------------------------------------------------------------
# Executors


def _run_serial(specs: Sequence[TrialSpec]) -> Iterable[dict]:
    for spec in specs:
        yield run_trial(spec)


def _run_pool(specs: Sequence[TrialSpec], workers: int) -> Iterable[dict]:
    from concurrent.futures import as_completed

    from fglocal.core.parallel import process_pool

    with process_pool(workers) as pool:  # an interrupt terminates the workers (no orphans)
        futures = [pool.submit(run_trial, spec) for spec in specs]
        for future in as_completed(futures):
            yield future.result()


def _run_dask(specs: Sequence[TrialSpec], address: str, workers: int) -> Iterable[dict]:
    from fglocal.core.parallel import dask_client

    with dask_client(address, workers, timeout_s=5.0) as client:
        from distributed import as_completed

        futures = client.map(run_trial, list(specs), pure=False)
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            client.cancel(futures)


def run_sweep(grid: SweepGrid, results_path: str | Path, workers: int | None = None, dask: str | None = None,
              progress: bool = True, max_new_trials: int | None = None) -> dict[str, dict]:
    """Run the trials of ``grid`` not yet in ``results_path``, streaming each to it as it finishes.

    Args:
        grid: the sweep.
        results_path: JSON-lines results file (created, or resumed when it holds the same grid).
        workers: processes (default: every core); 1 runs serially in this process.
        dask: None for local processes, "local" for a fresh local Dask cluster, or the address of
            a running Dask scheduler ("tcp://host:8786").
        progress: show a tqdm progress bar on stderr.
        max_new_trials: stop after this many new trials (None: all); the rest resume later.

    Returns:
        Every trial of the grid in the file, by id.
    """
    from tqdm import tqdm

    from fglocal.io.atomic import write_text_atomic

    path = Path(results_path)
    if dask is not None:
        check_dask_address(dask)
    done = load_results(path, grid)
    specs = [spec for spec in grid.trials_specs() if spec.id not in done]
    if max_new_trials is not None:
        specs = specs[:max_new_trials]
    workers = workers or os.cpu_count() or 1
    if not path.exists() or path.stat().st_size == 0:
        write_text_atomic(path, json.dumps(_header(grid)) + "\n")
    if not specs:
        stream: Iterable[dict] = iter(())
    elif dask is not None:
        stream = _run_dask(specs, dask, workers)
    elif workers == 1 or len(specs) <= 1:
        stream = _run_serial(specs)
    else:
        stream = _run_pool(specs, workers)
    total = len(grid.trials_specs())
    with TrialLog(path) as log, tqdm(total=total, initial=len(done), disable=not progress or None, unit="trial", file=sys.stderr, desc="sweep") as bar:
        for record in stream:
            log.append(json.dumps(record) + "\n")
            done[record["id"]] = record
            bar.update(1)
    return done


class TrialLog:
    """The results file opened for appending whole trial lines.

    Resumable, so appended to rather than replaced: the lines already there are never rewritten;
    each new trial is one line written and flushed at once; a write that fails (a full disk) is cut
    back to the last whole line before its one-line error. An exclusive lock (``flock``) refuses a
    second sweep on the same file while this one runs (their lines would interleave)."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> TrialLog:
        from fglocal.io.atomic import write_error

        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        except OSError as exc:
            raise write_error(self.path, exc) from None
        try:
            import fcntl

            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # not on a POSIX system: no lock
            pass
        except OSError:
            os.close(self.fd)
            raise InputError(f"{self.path}: another sweep is writing this results file; wait for it, or pass another --out") from None
        return self

    def append(self, line: str) -> None:
        from fglocal.io.atomic import write_error

        data = line.encode("utf-8")
        size = os.fstat(self.fd).st_size
        try:
            while data:
                data = data[os.write(self.fd, data):]
        except OSError as exc:
            try:
                os.ftruncate(self.fd, size)  # no torn line is left behind
            except OSError:
                pass
            raise write_error(self.path, exc) from None

    def __exit__(self, *exc_info) -> None:
        os.close(self.fd)


# ---------------------------------------------------------------------------------------------
# Summary


def _stat(values: list[float], fn: Callable) -> float | None:
    return float(fn(values)) if values else None


def summarize(grid: SweepGrid, records: dict[str, dict]) -> list[dict]:
    """One summary per cell (kind, SNR, N, method), over the cell's trials found in ``records``.

    Errors are over the trials with an estimate; RMSEs and bounds over those whose bound is
    finite (not singular). RMSE = sqrt(mean error^2); CRLB = sqrt(mean per-trial bound
    variance), so the two are directly comparable; ``efficiency_*`` = sqrt(mean over trials of
    (error / that trial's bound)^2), 1 for an efficient estimator. NEES over trials with a
    covariance.
    """
    cells = []
    for kind in grid.kinds:
        for snr in grid.snr_db:
            for n in grid.n:
                trials = [records[i] for i in (f"{kind}|snr={snr:g}|n={n}|trial={t}" for t in range(grid.trials)) if i in records]
                for method in grid.methods:
                    cells.append(_summarize_cell(kind, snr, n, method, trials, grid.brute_force_starts > 0))
    return cells


def _summarize_cell(kind: str, snr: float, n: int, method: str, trials: list[dict], brute_force: bool) -> dict:
    rows = [(t, t["methods"][method]) for t in trials if method in t["methods"]]
    ok = [(t, m) for t, m in rows if m["status"] not in ("failed", "unobservable")]
    bounded = [(t, m) for t, m in ok if not t["crlb"]["singular"]]
    tr = [m["translation_error_m"] for _, m in ok]
    rot = [m["rotation_error_deg"] for _, m in ok]
    direction = [m["direction_error_deg"] for _, m in ok]
    nees_values = [m["nees"] for _, m in ok if m.get("nees") is not None]
    region_cov = [m["region_coverage"] for _, m in ok if m.get("region_coverage") is not None]
    gaussian_cov = [m["gaussian_coverage"] for _, m in ok if m.get("gaussian_coverage") is not None]
    rms = lambda values: math.sqrt(float(np.mean(np.square(values)))) if values else None  # noqa: E731
    crlb_t = rms([math.sqrt(t["crlb"]["translation_var_m2"]) for t, _ in bounded])
    crlb_r = rms([math.sqrt(t["crlb"]["rotation_var_rad2"]) for t, _ in bounded])
    crlb_d = rms([math.sqrt(t["crlb"]["direction_var_rad2"]) for t, _ in bounded])
    rmse_t = rms([m["translation_error_m"] for _, m in bounded])
    rmse_r = rms([m["rotation_error_deg"] for _, m in bounded])
    rmse_d = rms([m["direction_error_deg"] for _, m in bounded])
    deg = lambda v: None if v is None else math.degrees(v)  # noqa: E731
    ratio = lambda a, b: None if a is None or not b else a / b  # noqa: E731
    # Each trial's error in units of its own bound: sqrt(mean(e_i^2 / b_i^2)) is 1 for an
    # efficient estimator. Unlike RMSE / CRLB over the pooled trials, it is not dominated by the
    # few weakest geometries of a random-geometry cell.
    normalised = lambda key, var, unit: rms([m[key] * unit / math.sqrt(t["crlb"][var]) for t, m in bounded if t["crlb"][var]])  # noqa: E731
    reached = [m["reached_best"] for _, m in ok if "reached_best" in m]
    cell = {
        "kind": kind, "snr_db": snr, "n": n, "method": method, "trials": len(rows),
        "failed": sum(1 for _, m in rows if m["status"] == "failed"),
        "unobservable": sum(1 for _, m in rows if m["status"] == "unobservable"),
        "crlb_singular": sum(1 for t, _ in ok if t["crlb"]["singular"]),
        "translation_error_m_mean": _stat(tr, np.mean), "translation_error_m_median": _stat(tr, np.median),
        "rotation_error_deg_mean": _stat(rot, np.mean), "rotation_error_deg_median": _stat(rot, np.median),
        "direction_error_deg_mean": _stat(direction, np.mean), "direction_error_deg_median": _stat(direction, np.median),
        "rmse_translation_m": rmse_t, "crlb_translation_m": crlb_t, "rmse_over_crlb_translation": ratio(rmse_t, crlb_t),
        "rmse_rotation_deg": rmse_r, "crlb_rotation_deg": deg(crlb_r), "rmse_over_crlb_rotation": ratio(rmse_r, deg(crlb_r)),
        "efficiency_translation": normalised("translation_error_m", "translation_var_m2", 1.0),
        "efficiency_rotation": normalised("rotation_error_deg", "rotation_var_rad2", math.radians(1.0)),
        "rmse_direction_deg": rmse_d, "crlb_direction_deg": deg(crlb_d),
        "crlb_direction_deg_mean": _stat([math.degrees(t["crlb"]["direction_mean_rad"]) for t, _ in bounded], np.mean),
        "nees_mean": _stat(nees_values, np.mean), "nees_median": _stat(nees_values, np.median),
        # the NEES's degrees of freedom (its mean when the covariance is honest): the model's unknowns
        "nees_dof": max((m["nees_dof"] for _, m in ok if m.get("nees_dof") is not None), default=None),
        "region_coverage": _stat(region_cov, np.mean), "gaussian_coverage": _stat(gaussian_cov, np.mean),
        "best_cost_rate": (sum(reached) / len(reached) if reached else None) if brute_force else None,
        "seconds_per_solve": _stat([m["seconds"] for _, m in rows], np.mean),
    }
    return _json_ready(cell)


SUMMARY_COLUMNS = (
    ("kind", "kind", "{}"), ("method", "method", "{}"), ("snr_db", "SNR dB", "{:g}"), ("n", "N", "{}"),
    ("trials", "trials", "{}"), ("rmse_translation_m", "RMSE T m", "{:.3g}"), ("crlb_translation_m", "CRLB T m", "{:.3g}"),
    ("rmse_rotation_deg", "RMSE R deg", "{:.3g}"), ("crlb_rotation_deg", "CRLB R deg", "{:.3g}"),
    ("efficiency_translation", "eff T", "{:.2f}"), ("efficiency_rotation", "eff R", "{:.2f}"),
    ("direction_error_deg_mean", "dir mean deg", "{:.3g}"), ("direction_error_deg_median", "dir median deg", "{:.3g}"),
    ("nees_mean", "NEES mean", "{:.3g}"), ("region_coverage", "region 95%", "{:.1%}"), ("gaussian_coverage", "Gauss 95%", "{:.1%}"),
    ("best_cost_rate", "best cost", "{:.0%}"), ("seconds_per_solve", "s/solve", "{:.3f}"),
)


def format_table(cells: list[dict], markdown: bool = False) -> str:
    """The summary as an aligned text table (or a Markdown table)."""
    fmt = lambda spec, v: "-" if v is None else spec.format(v)  # noqa: E731
    header = [title for _, title, _ in SUMMARY_COLUMNS]
    body = [[fmt(spec, cell.get(key)) for key, _, spec in SUMMARY_COLUMNS] for cell in cells]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in body])
    widths = [max(len(r[i]) for r in [header] + body) for i in range(len(header))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in [header] + body)
