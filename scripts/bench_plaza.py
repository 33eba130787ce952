"""Real-data benchmark: the CMU Plaza range-only runs (scenarios/plaza1.csv, plaza2.csv, from gtsam's data).

    python scripts/bench_plaza.py [--quick] [--json OUT]

The error of a method is the RMS over the range instants of |estimated position - RTK position|
(scenarios/plazaN_truth.csv, never an input). Printed:

* **120 s windows** (consecutive from each run's first range, the last partial one dropped: 16 + 3
  = 19), each solved on its own by the rigid pipeline: ``--model planar --estimate-bias`` (the
  issue's literal configuration), ``--model planar --estimate-bias --estimate-scale``; median and
  mean over the windows, how many are ``ok``, ms per solve. The floor is the best rigid fit of each
  window's dead reckoning to the truth itself (no method that moves the window rigidly can do better).
* **Whole runs**: one rigid planar + scale + bias transform; the drift chain (``--ins-drift``, its
  defaults, the same for both runs) with bias, and with scale + bias, each with ``--robust huber``
  off and on, and for the chain the share of RTK positions inside its 95 % ellipses and the NEES
  (the mean squared Mahalanobis distance, 2 when the covariance is honest); and a plain gtsam graph
  built here (:func:`plain_pose2`): gtsam's Plaza example structure (Pose2 poses chained by
  between-factors of the dead-reckoned displacements, RangeFactor2D to pinned beacon points,
  incremental iSAM2 then a batch LM) with the range bias removed by hand (2.5 m, the issue's) and
  its first pose from the first window's rigid planar + bias solve (no ground truth).

Plaza 1's DR heading is the RTK heading itself; scripts/import_plaza.py leaves it out of
plaza1.csv, so no method here sees it (and the plain graph uses positions only, not gtsam's DR.txt
heading increments, which are the truth's on Plaza 1).

``--quick`` (what the test runs): Plaza 2's first 150 s only, two windows, each method once.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gtsam
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WINDOW_S = 120.0
#: The issue's hand-set range bias of the plain gtsam graph [m] and its range sigma [m].
PLAIN_BIAS_M, PLAIN_SIGMA_M = 2.5, 1.0
#: The plain graph's odometry noise: per sqrt(s) of elapsed time, translation [m] and frame heading [rad].
PLAIN_ODOMETRY = (0.05, 0.01)
QUICK_SPAN_S = 150.0


def load(name: str, span_s: float | None = None):
    """(RangeProblem of the run, (N, 2) RTK truth at its rows); the first ``span_s`` seconds when given."""
    from fglocal import read_measurements_csv

    problem = read_measurements_csv(ROOT / "scenarios" / f"{name}.csv").agents[name]
    truth = np.loadtxt(ROOT / "scenarios" / f"{name}_truth.csv", delimiter=",", skiprows=2)
    if not np.allclose(truth[:, 0], problem.time_s, atol=1e-3):
        raise SystemExit(f"{name}: the truth rows do not match the measurement rows; re-run scripts/import_plaza.py")
    if span_s is not None:
        keep = problem.time_s < problem.time_s[0] + span_s
        problem, truth = problem.subset(keep), truth[keep]
    return problem, truth[:, 1:3]


def rms_error(world: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((world[:, :2] - truth) ** 2, axis=1))))


def windows(problem, window_s: float = WINDOW_S) -> list[np.ndarray]:
    t = problem.time_s
    index = np.floor((t - t[0]) / window_s).astype(int)
    full = int(np.floor((t[-1] - t[0]) / window_s))
    return [np.flatnonzero(index == k) for k in range(full)]


def rigid_floor(local: np.ndarray, truth: np.ndarray) -> float:
    """The best proper rigid 2-D fit of ``local`` onto ``truth`` (Procrustes with the determinant fix): its RMS."""
    a, b = local[:, :2] - local[:, :2].mean(0), truth - truth.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, d]) @ u.T
    return rms_error(a @ rotation.T + truth.mean(0), truth)


def honesty(result, truth: np.ndarray) -> tuple[float, float]:
    """(share of truth positions inside the 95 % ellipse, NEES) of a result's own waypoint covariances."""
    error = result.waypoints_world_m[:, :2] - truth
    cov = result.world_sigmas.waypoint_covariance_m2[:, :2, :2]
    m2 = np.einsum("ni,nij,nj->n", error, np.linalg.inv(cov), error)
    return float(np.mean(m2 < 5.991)), float(np.mean(m2))


def plain_pose2(problem, truth, start_pose: gtsam.Pose2, bias_m: float = PLAIN_BIAS_M, sigma_m: float = PLAIN_SIGMA_M, every: int = 25) -> dict:
    """A plain gtsam range-only graph in the manner of gtsam's RangeISAMExample_plaza2: one Pose2 per
    range row (its angle the dead-reckoning frame's yaw in the world), BetweenFactorPose2 of each
    dead-reckoned displacement (sigmas PLAIN_ODOMETRY per sqrt(s), a 1 cm / 1e-4 rad floor),
    RangeFactor2D to each beacon (a Point2 pinned by a 1 mm prior) with ``bias_m`` subtracted by
    hand, a prior (1 m, 1 m, 0.1 rad) on the first pose at ``start_pose``; iSAM2 every ``every``
    ranges, then a batch LM over the whole graph."""
    started = time.perf_counter()
    local, t = problem.local_position_m[:, :2], problem.time_s
    beacons = {tuple(b): j for j, b in enumerate(np.unique(problem.ref_position_m[:, :2], axis=0))}
    beacon_key = lambda j: gtsam.symbol("L", j)  # noqa: E731
    isam, full = gtsam.ISAM2(), gtsam.NonlinearFactorGraph()
    factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    factors.add(gtsam.PriorFactorPose2(0, start_pose, gtsam.noiseModel.Diagonal.Sigmas(np.array([1.0, 1.0, 0.1]))))
    values.insert(0, start_pose)
    for point, j in beacons.items():
        factors.add(gtsam.PriorFactorPoint2(beacon_key(j), np.array(point), gtsam.noiseModel.Isotropic.Sigma(2, 1e-3)))
        values.insert(beacon_key(j), np.array(point))
    range_noise = gtsam.noiseModel.Isotropic.Sigma(1, sigma_m)
    last, estimate = start_pose, None
    for k in range(problem.num_measurements):
        if k:
            dl, dt = local[k] - local[k - 1], max(float(t[k] - t[k - 1]), 0.0)
            sigma_t, sigma_h = np.hypot(PLAIN_ODOMETRY[0] * np.sqrt(dt), 0.01), np.hypot(PLAIN_ODOMETRY[1] * np.sqrt(dt), 1e-4)
            odometry = gtsam.Pose2(dl[0], dl[1], 0.0)
            factors.add(gtsam.BetweenFactorPose2(k - 1, k, odometry, gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_t, sigma_t, sigma_h]))))
            last = last.compose(odometry)
            values.insert(k, last)
        beacon = beacons[tuple(problem.ref_position_m[k, :2])]
        factors.add(gtsam.RangeFactor2D(k, beacon_key(beacon), float(problem.range_m[k] - bias_m), range_noise))
        if (k + 1) % every == 0 or k == problem.num_measurements - 1:
            isam.update(factors, values)
            full.push_back(factors)
            estimate = isam.calculateEstimate()
            last = estimate.atPose2(k)
            factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    estimate = gtsam.LevenbergMarquardtOptimizer(full, estimate, gtsam.LevenbergMarquardtParams()).optimize()
    world = np.array([[estimate.atPose2(k).x(), estimate.atPose2(k).y()] for k in range(problem.num_measurements)])
    return {"rms_m": rms_error(world, truth), "seconds": time.perf_counter() - started}


def _solve(problem, **options):
    from fglocal import SolveParams, solve_agent

    started = time.perf_counter()
    result = solve_agent(problem, SolveParams(model="planar", **options))
    return result, time.perf_counter() - started


def bench_windows(runs: dict, max_windows: int | None) -> dict:
    """Every 120 s window of every run under planar + bias and planar + scale + bias."""
    rows: dict = {"floor": [], "planar+bias": [], "planar+scale+bias": []}
    status: dict = {"planar+bias": [], "planar+scale+bias": []}
    seconds: dict = {"planar+bias": 0.0, "planar+scale+bias": 0.0}
    labels = []
    for name, (problem, truth) in runs.items():
        for k, index in enumerate(windows(problem)[:max_windows]):
            window, window_truth = problem.subset(index), truth[index]
            labels.append(f"p{name[-1]}w{k:02d}")
            rows["floor"].append(rigid_floor(window.local_position_m, window_truth))
            for label, options in (("planar+bias", {"estimate_bias": True}), ("planar+scale+bias", {"estimate_bias": True, "estimate_scale": True})):
                result, spent = _solve(window, **options)
                seconds[label] += spent
                status[label].append(result.status.value)
                rows[label].append(np.nan if result.waypoints_world_m is None else rms_error(result.waypoints_world_m, window_truth))
    n = len(labels)
    summary = {label: {"median_m": float(np.nanmedian(v)), "mean_m": float(np.nanmean(v)), "per_window_m": v} for label, v in rows.items()}
    for label in status:
        summary[label].update(ok=status[label].count("ok"), windows=n, ms_per_solve=1e3 * seconds[label] / max(n, 1))
    summary["labels"] = labels
    return summary


RUN_METHODS = {  # label -> options of the planar pipeline
    "rigid planar+scale+bias": {"estimate_bias": True, "estimate_scale": True},
    "drift planar+bias": {"estimate_bias": True, "drift": True},
    "drift planar+bias huber": {"estimate_bias": True, "robust": "huber", "drift": True},
    "drift planar+scale+bias": {"estimate_bias": True, "estimate_scale": True, "drift": True},
    "drift planar+scale+bias huber": {"estimate_bias": True, "estimate_scale": True, "robust": "huber", "drift": True},
}


def bench_runs(runs: dict) -> dict:
    from fglocal.drift import DriftSpec

    out: dict = {}
    for name, (problem, truth) in runs.items():
        out[name] = {}
        for label, options in RUN_METHODS.items():
            options = dict(options)
            drift = options.pop("drift", False)
            result, spent = _solve(problem, ins_drift=DriftSpec() if drift else None, **options)
            row = {"rms_m": rms_error(result.waypoints_world_m, truth), "seconds": spent, "status": result.status.value,
                   "bias_m": result.range_bias_m, "scale": result.range_scale}
            if drift:
                row["in_95"], row["nees"] = honesty(result, truth)
            out[name][label] = row
        first = problem.subset(windows(problem)[0] if windows(problem) else np.arange(problem.num_measurements))
        seed, _ = _solve(first, estimate_bias=True)
        start = gtsam.Pose2(*(seed.world_R_local[:2, :2] @ problem.local_position_m[0, :2] + seed.world_t_local[:2]),
                            float(np.arctan2(seed.world_R_local[1, 0], seed.world_R_local[0, 0])))
        out[name]["plain gtsam Pose2, bias 2.5 m by hand"] = plain_pose2(problem, truth, start)
    return out


def run(quick: bool = False, json_path: str | None = None) -> dict:
    """Run the benchmark (``quick``: Plaza 2's first 150 s) and print the tables; returns the figures."""
    started = time.perf_counter()
    names = ("plaza2",) if quick else ("plaza1", "plaza2")
    runs = {name: load(name, QUICK_SPAN_S if quick else None) for name in names}
    window_figures = bench_windows(runs, 2 if quick else None)
    run_figures = bench_runs(runs)
    figures = {"config": {"quick": quick, "window_s": WINDOW_S, "datasets": list(names)}, "windows": window_figures, "runs": run_figures,
               "seconds": time.perf_counter() - started}
    print(format_tables(figures))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(figures, indent=1, default=float) + "\n")
    return figures


def format_tables(figures: dict) -> str:
    w = figures["windows"]
    n = len(w["labels"])
    lines = [f"CMU Plaza, {figures['config']['window_s']:.0f} s windows ({n}): RMS position error against RTK per window",
             "method                 median [m]  mean [m]  ok     ms/solve"]
    lines.append(f"{'floor (rigid fit to RTK)':22s} {w['floor']['median_m']:10.3f} {w['floor']['mean_m']:9.3f}  -      -")
    for label in ("planar+bias", "planar+scale+bias"):
        row = w[label]
        lines.append(f"{label:22s} {row['median_m']:10.3f} {row['mean_m']:9.3f}  {row['ok']:2d}/{row['windows']:<2d} {row['ms_per_solve']:8.0f}")
    runs = figures["runs"]
    names = list(runs)
    lines += ["", "whole runs: RMS position error against RTK [m] (95 %-ellipse share, NEES) and seconds",
              f"{'method':40s}" + "".join(f"{name:>28s}" for name in names)]
    for label in runs[names[0]]:
        cells = []
        for name in names:
            row = runs[name][label]
            extra = f" ({row['in_95']:.2f}, {row['nees']:.2f})" if "nees" in row else ""
            cells.append(f"{row['rms_m']:.3f}{extra} {row['seconds']:.1f} s")
        lines.append(f"{label:40s}" + "".join(f"{c:>28s}" for c in cells))
    lines.append(f"total {figures['seconds']:.0f} s")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="Plaza 2's first 150 s only (the test's mode)")
    parser.add_argument("--json", metavar="OUT", help="write the figures as JSON")
    args = parser.parse_args()
    run(args.quick, args.json)


if __name__ == "__main__":
    main()
