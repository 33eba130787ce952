"""How complete is the reported 95 % region? The pipeline's region_95 against an independent
nested-sampling reference of the likelihood-ratio set (scripts/region_reference.py), on problems
chosen to be hard.

Run:  python scripts/bench_regions.py [--quick] [--problems P] [--workers W] [--seed S] [--convergence K] [--nlive L]

Scenario families (each a seeded generator below):
  paper    two UAVs 500-1500 m apart, smooth paths 100-2000 m across, uniform random frames
           (fglocal.network.simulation.random_pair), noise at SNR_dB = 20 log10(mean true
           distance / sigma); at 15 and 20 dB (N = 8, 12) and bench_coverage's cells at 30 and
           60 dB (N = 8, 30);
  arc      short arcs: the agent ranges every 1-3 s to one GPS reference UAV, both flying smooth
           loops (radius 50-300 m, 5-15 m/s, altitude waves of 5-30 m), 100-700 m apart; the first
           N = 8, 12, 16, 24 ranges of the flight, sigma 1.5 m;
  flat     near-coplanar flights: both agents' altitude spread <= 2 m (else as paper), N = 12, 30,
           SNR uniform in 20-30 dB (the reflection about the reference's plane nearly fits);
  ground   a ground robot (planar model): 4-8 beacons (the reference) in a 200 m square, heights
           0-10 m, a smooth robot path 50-200 m across at heights 0-2 m (given), a random yaw
           frame, sigma 1 m, N = 8, 16;
plus 4dof (a random yaw frame) on paper and arc, and sigma estimated (sigma_m None) on paper and arc.

Per problem: the default solve (``solve_agent(problem, SolveParams(model=model))``), then the
reference set with c_min the lower of the sampler's polished best and the pipeline's cost.
Printed per cell:
  status    the pipeline's statuses (counts);
  miss      completeness: the share of in-set reference sample-waypoints outside the reported
            region (pooled over problems), and the worst problem's share;
  truth     the fraction of true waypoints inside region_95 [95 % bootstrap over problems];
  exact     the fraction of problems whose true pose's statistic is below the waypoint threshold
            (every true waypoint is then in the exact set);
  gauss     the fraction of true waypoints inside the Gaussian 95 % ellipsoid (gtsam marginal);
  pipe s, ref s   median seconds of the solve and of the reference;
  lowr      problems where the pipeline's best cost is above the sampler's (a missed minimum:
            statistic gap > MISSED_GAP);
  lows      the converse: the sampler's polished best above the pipeline's (the reference missed
            the best basin; its set is then incomplete too);
  conv      with --convergence K, on the first K problems of the cell a second sampler seed: the
            median and worst of the max relative box half-width disagreement, and the least share
            of one run's in-set waypoints inside the other's boxes.
Targets (issue; printed, not asserted): miss <= 1 % in every cell; truth 93-97 %, none below 92 %.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # region_reference, also in spawned workers

#: A pipeline cost above the sampler's best by more than this statistic gap is a missed minimum.
MISSED_GAP = 0.01
TARGET_MISS = 0.01
TARGET_BAND = (0.93, 0.97)
TARGET_FLOOR = 0.92
#: (family, model, N, noise, sigma known): noise is SNR dB (paper, flat: None = uniform 20-30) or sigma m.
CELLS = (
    ("paper", "6dof", 8, 15.0, True), ("paper", "6dof", 12, 15.0, True), ("paper", "6dof", 8, 20.0, True), ("paper", "6dof", 12, 20.0, True),
    ("arc", "6dof", 8, 1.5, True), ("arc", "6dof", 12, 1.5, True), ("arc", "6dof", 16, 1.5, True), ("arc", "6dof", 24, 1.5, True),
    ("flat", "6dof", 12, None, True), ("flat", "6dof", 30, None, True),
    ("paper", "6dof", 8, 30.0, True), ("paper", "6dof", 30, 30.0, True), ("paper", "6dof", 8, 60.0, True), ("paper", "6dof", 30, 60.0, True),
    ("paper", "4dof", 12, 20.0, True), ("arc", "4dof", 12, 1.5, True),
    ("ground", "planar", 8, 1.0, True), ("ground", "planar", 16, 1.0, True),
    ("paper", "6dof", 12, 20.0, False), ("arc", "6dof", 16, 1.5, False),
)
FULL_NLIVE = 200
FULL_WALKS = 10
QUICK_NLIVE = 60
QUICK_WALKS = 8


def _frame(rng: np.random.Generator, model: str) -> np.ndarray:
    from fglocal.core.so3 import random_rotation_qr, rotation_from_yaw_pitch_roll_deg

    if model == "6dof":
        return random_rotation_qr(rng, negate=True)
    return rotation_from_yaw_pitch_roll_deg(float(rng.uniform(-180.0, 180.0)), 0.0, 0.0)


def _loop(rng: np.random.Generator, times: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """A smooth loop: radius 50-300 m at 5-15 m/s about ``centre``, an altitude wave of 5-30 m."""
    radius, speed = rng.uniform(50.0, 300.0), rng.uniform(5.0, 15.0)
    phase, turn = rng.uniform(0, 2 * np.pi), rng.choice([-1.0, 1.0])
    angle = phase + turn * speed / radius * times
    wave = rng.uniform(5.0, 30.0) * np.sin(2 * np.pi * times / rng.uniform(30.0, 120.0) + rng.uniform(0, 2 * np.pi))
    return centre + np.stack([radius * np.cos(angle), radius * np.sin(angle), wave], axis=1)


def make_problem(rng: np.random.Generator, family: str, model: str, n: int, noise, known: bool):
    """One seeded problem of a family: (problem, true world waypoints (N, 3), (true world_R_local, world_t_local))."""
    from fglocal import RangeProblem
    from fglocal.network.simulation import random_pair, smooth_path

    if family in ("paper", "flat"):
        ref, local, rot, trans = random_pair(rng, n)
        if model != "6dof":  # a yaw-only frame, the agent's centroid where random_pair put it
            yaw = _frame(rng, model)
            trans = trans + (rot - yaw) @ local.mean(axis=0)
            rot = yaw
        if family == "flat":  # altitude spread <= 2 m in the world for both agents
            ref[:, 2] = ref[0, 2] + rng.uniform(-1.0, 1.0, size=n)
            world = local @ rot.T + trans
            world[:, 2] = world.mean(axis=0)[2] + rng.uniform(-1.0, 1.0, size=n)
            local = (world - trans) @ rot
        truth = local @ rot.T + trans
        true_range = np.linalg.norm(truth - ref, axis=1)
        snr = rng.uniform(20.0, 30.0) if noise is None else noise
        sigma = float(np.mean(true_range)) / 10 ** (snr / 20.0)
    elif family == "arc":
        times = np.cumsum(rng.uniform(1.0, 3.0, size=n))
        centre = np.array([0.0, 0.0, rng.uniform(50.0, 150.0)])
        ref = _loop(rng, times, centre)
        gap = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
        truth = _loop(rng, times, centre + gap * rng.uniform(100.0, 700.0) / np.linalg.norm(gap))
        rot = _frame(rng, model)
        trans = rng.uniform(-1000.0, 1000.0, size=3)
        local = (truth - trans) @ rot
        true_range = np.linalg.norm(truth - ref, axis=1)
        sigma = float(noise)
    elif family == "ground":
        count = int(rng.integers(4, 9))
        beacons = np.column_stack([rng.uniform(-100.0, 100.0, size=(count, 2)), rng.uniform(0.0, 10.0, size=count)])
        ref = beacons[rng.integers(0, len(beacons), size=n)]
        path = smooth_path(rng, n, rng.uniform(50.0, 200.0), jitter=0.01)
        path[:, 2] = rng.uniform(0.0, 2.0, size=n)
        truth = path + np.array([*rng.uniform(-50.0, 50.0, size=2), 0.0])
        rot = _frame(rng, "planar")
        trans = np.array([*rng.uniform(-500.0, 500.0, size=2), 0.0])  # the planar model: T_z = 0, heights given
        local = (truth - trans) @ rot
        true_range = np.linalg.norm(truth - ref, axis=1)
        sigma = float(noise)
    else:
        raise ValueError(family)
    ranges = np.abs(true_range + sigma * rng.normal(size=n))
    return RangeProblem(ref, local, ranges, sigma_m=sigma if known else None), truth, (rot, trans)


def one_problem(args) -> dict:
    """Solve one seeded problem and sample its reference set; the cell's record."""
    import region_reference as rr

    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams
    from fglocal.simulation.sweep import waypoint_coverage

    cell_index, index, seed, nlive, walks, check = args
    family, model, n, noise, known = CELLS[cell_index]
    rng = np.random.default_rng([seed, cell_index, index])
    problem, truth, (rot, trans) = make_problem(rng, family, model, n, noise, known)
    start = time.perf_counter()
    result = solve_agent(problem, SolveParams(model=model))
    pipe_s = time.perf_counter() - start
    best = None if result.world_R_local is None else float(result.cost)
    ref = rr.reference_set(problem, model, seed=seed * 1000 + index, nlive=nlive, walks=walks, best_cost=best)
    record = {"status": result.status.value, "n": n, "pipe_s": pipe_s, "ref_s": ref.seconds, "in_set": int(ref.in_set.sum()), "region": result.region is not None}
    true_stat, threshold = rr.pose_statistic(problem, model, rot, trans, ref.c_min)
    record["exact"] = bool(true_stat <= threshold)
    # a missed minimum: the pipeline's best above the sampler's polished best
    gap = float("nan") if best is None else float(rr.pose_statistic(problem, model, result.world_R_local, result.world_t_local, ref.sampler_best)[0])
    record["missed_gap"] = gap
    # and the converse: the sampler's polished best above the pipeline's (the reference missed the basin)
    record["sampler_gap"] = float(rr.pose_statistic_of_cost(problem, model, ref.sampler_best, ref.c_min))
    if result.region is not None:
        inside = np.array([result.region.contains_waypoints(w) for w in ref.waypoints[ref.in_set]], dtype=bool).reshape(-1, n)
        record["outside"], record["tested"] = int((~inside).sum()), int(inside.size)
        hits, gaussian = waypoint_coverage(result, truth, problem.local_position_m)
        record["truth_hits"] = hits * n
        record["gauss_hits"] = None if gaussian is None else gaussian * n
    if check:
        second = rr.reference_set(problem, model, seed=seed * 1000 + index + 500, nlive=nlive, walks=walks, best_cost=best)
        record["conv"] = rr.compare(ref, second)
    return record


def _pct(c) -> str:
    return f"{100 * c[0]:5.1f} [{100 * c[1]:5.1f}, {100 * c[2]:5.1f}]"


def _cell_name(cell) -> str:
    family, model, n, noise, known = cell
    level = "20-30dB" if noise is None else (f"{noise:g}dB" if family in ("paper", "flat") else f"{noise:g}m")
    return f"{family:>6} {model:>6} {n:3d} {level:>7} {'known' if known else 'est':>5}"


def run(quick: bool = False, problems: int | None = None, workers: int | None = None, seed: int = 2026, convergence: int = 0,
        nlive: int | None = None) -> dict:
    from fglocal.core.parallel import process_pool

    bootstrap = _load_bootstrap()
    problems = problems or (1 if quick else 5)
    nlive = nlive or (QUICK_NLIVE if quick else FULL_NLIVE)
    walks = QUICK_WALKS if quick else FULL_WALKS
    jobs = [(c, i, seed, nlive, walks, i < convergence) for c in range(len(CELLS)) for i in range(problems)]
    workers = workers or os.cpu_count() or 1
    start = time.perf_counter()
    if workers == 1:
        records = [one_problem(j) for j in jobs]
    else:
        with process_pool(workers) as pool:
            records = list(pool.map(one_problem, jobs, chunksize=1))
    wall = time.perf_counter() - start
    rng = np.random.default_rng(0)
    print(f"{problems} problems per cell, seed {seed}, nested sampling nlive {nlive} rwalk walks {walks}; targets: miss <= {TARGET_MISS:.0%} "
          f"per cell, truth {TARGET_BAND[0]:.0%}-{TARGET_BAND[1]:.0%} (none below {TARGET_FLOOR:.0%})")
    header = (f"{'family':>6} {'model':>6} {'N':>3} {'noise':>7} {'sigma':>5} | {'status':<24} | {'in-set':>6} | {'miss %':>6} {'worst':>6} | "
              f"{'truth % [95 % CI]':>21} | {'exact':>5} | {'gauss':>5} | {'pipe s':>6} {'ref s':>6} | {'lowr':>4} {'lows':>4} | {'conv rel med/max, cov':>21}")
    print(header)
    print("-" * len(header))
    rows = []
    for c, cell in enumerate(CELLS):
        chunk = records[c * problems:(c + 1) * problems]
        tested = [r for r in chunk if r["region"]]
        outside, count = sum(r["outside"] for r in tested), sum(r["tested"] for r in tested)
        worst = max((r["outside"] / r["tested"] for r in tested if r["tested"]), default=float("nan"))
        gauss = [r for r in tested if r["gauss_hits"] is not None]
        convs = [r["conv"] for r in chunk if "conv" in r and np.isfinite(r["conv"]["max_rel"])]
        row = {"cell": cell, "problems": len(chunk), "status": dict(Counter(r["status"] for r in chunk)),
               "in_set_median": float(np.median([r["in_set"] for r in chunk])),
               "miss": outside / count if count else float("nan"), "miss_worst": worst,
               "truth": bootstrap([r["truth_hits"] for r in tested], [r["n"] for r in tested], rng),
               "exact": float(np.mean([r["exact"] for r in chunk])),
               "gaussian": bootstrap([r["gauss_hits"] for r in gauss], [r["n"] for r in gauss], rng)[0],
               "pipe_s": float(np.median([r["pipe_s"] for r in chunk])), "ref_s": float(np.median([r["ref_s"] for r in chunk])),
               "missed_minima": sum(r["missed_gap"] > MISSED_GAP for r in chunk if np.isfinite(r["missed_gap"])),
               "missed_gap_max": max((r["missed_gap"] for r in chunk if np.isfinite(r["missed_gap"])), default=float("nan")),
               "sampler_missed": sum(r["sampler_gap"] > MISSED_GAP for r in chunk), "conv": convs}
        rows.append(row)
        status = " ".join(f"{k[:5]}{v}" for k, v in sorted(row["status"].items()))
        conv = (f"{np.median([v['max_rel'] for v in convs]):5.2f}/{max(v['max_rel'] for v in convs):4.2f}, "
                f"{100 * min(min(v['covered_ab'], v['covered_ba']) for v in convs):5.1f}%") if convs else "-"
        print(f"{_cell_name(cell)} | {status:<24} | {row['in_set_median']:6.0f} | {100 * row['miss']:6.2f} {100 * row['miss_worst']:6.2f} | "
              f"{_pct(row['truth'])} | {100 * row['exact']:5.1f} | {100 * row['gaussian']:5.1f} | {row['pipe_s']:6.2f} {row['ref_s']:6.2f} | "
              f"{row['missed_minima']:4d} {row['sampler_missed']:4d} | {conv:>21}", flush=True)
    finite = [r for r in rows if np.isfinite(r["miss"])]
    if finite:
        worst_miss = max(finite, key=lambda r: r["miss"])
        worst_cov = min(finite, key=lambda r: r["truth"][0])
        print(f"worst completeness: {_cell_name(worst_miss['cell']).split()} miss {100 * worst_miss['miss']:.2f} % of in-set sample-waypoints "
              f"(worst problem {100 * worst_miss['miss_worst']:.1f} %; target <= {TARGET_MISS:.0%})")
        print(f"lowest truth coverage: {_cell_name(worst_cov['cell']).split()} {_pct(worst_cov['truth'])} % (target {TARGET_BAND[0]:.0%}-{TARGET_BAND[1]:.0%})")
        print(f"cells with miss <= {TARGET_MISS:.0%}: {sum(r['miss'] <= TARGET_MISS for r in finite)} of {len(finite)}; truth coverage in band: "
              f"{sum(TARGET_BAND[0] <= r['truth'][0] <= TARGET_BAND[1] for r in finite)}, below {TARGET_FLOOR:.0%}: "
              f"{sum(r['truth'][0] < TARGET_FLOOR for r in finite)}; missed minima: {sum(r['missed_minima'] for r in rows)} problems (pipeline above the sampler), "
              f"{sum(r['sampler_missed'] for r in rows)} (sampler above the pipeline)")
    print(f"wall {wall:.0f} s on {workers} workers; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return {"config": {"quick": quick, "problems": problems, "seed": seed, "nlive": nlive, "walks": walks, "convergence": convergence}, "rows": rows,
            "wall_s": wall}


def _load_bootstrap():
    """bench_coverage's bootstrap over problems (one definition of the interval)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_coverage", Path(__file__).resolve().parent / "bench_coverage.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.bootstrap


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="every cell, one problem, a small sampler (a test runs it)")
    parser.add_argument("--problems", type=int, help="problems per cell (default 5; quick 1)")
    parser.add_argument("--workers", type=int, help="processes (default: every core)")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--convergence", type=int, default=0, help="a second sampler seed on the first K problems of every cell")
    parser.add_argument("--nlive", type=int, help=f"live points (default {FULL_NLIVE}; quick {QUICK_NLIVE})")
    args = parser.parse_args(argv)
    run(args.quick, args.problems, args.workers, args.seed, args.convergence, args.nlive)


if __name__ == "__main__":
    main()
