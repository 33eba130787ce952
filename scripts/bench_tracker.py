"""Benchmark of fglocal.RangeTracker (issue 13): ranges one at a time against the batch pipeline.

Run:  python scripts/bench_tracker.py [--quick] [--sequences S] [--length L] [--seed SEED]

Per SNR (20, 30, 40, 50 dB), S seeded sequences of L ranges from ``fglocal.simulate`` (random-walk
flights, uniform random frames, sigma known), fed to one ``RangeTracker`` range by range:

(a) accuracy: the share of steps from the 8th range on where 2 x (tracker cost - best cost) <= 1,
    with fglocal's cost 0.5 sum((residual / sigma)^2); the best cost over the data so far is the
    least of a thorough batch solve (``solve_agent``, multi-start search, no region) of the prefix,
    gtsam LM from the previous prefix's best, and the tracker's own (a step without a pose counts
    as a miss, and is counted apart). Target >= 95 %.
(b) final = batch: ``finalize()`` against ``solve_agent`` on the whole sequence (status, rotation
    angle, translation, cost), and how far the last ``add`` (before finalize) is from it.
(c) speed: the median and 95th percentile of the ``add`` wall time from the 8th range on, as a ratio
    to one solve of the whole sequence by the paper's pipeline (cvxpy + Clarabel SDP compiled once,
    Procrustes, one gtsam LM: ``_paper_pipeline`` of scripts/bench_pipeline.py), measured in this
    process. Targets: median <= 0.05, p95 <= 1.0. The share of full solves is printed with them:
    on a doubling schedule it falls as the sequence grows, so p95 is a cheap step only when full
    solves are under 5 % of the steps. The cheap step's engine "gtsam" (gtsam LM on the batch
    factor) is timed on the first sequence of each SNR for comparison.

And the per-range linearisation time of the range factors: the Python ``fglocal.range_factor``
(CustomFactor) against ``fglocal.range_factor_to_point`` (gtsam's C++ RangeFactorWithTransform3D)
and the batch factor's per-range share. Nothing asserts on time; the machine's other work makes
absolute figures noisy, so read the ratios measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import timeit
import warnings
from pathlib import Path

import gtsam
import numpy as np

import fglocal
from fglocal.core import compiled
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.initialization.sdp import SdpSettings
from fglocal.pipeline.refine import AgentGraph

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pipeline import _paper_pipeline  # noqa: E402  (the paper's pipeline, reused: not copied)

FULL_SNRS = (20.0, 30.0, 40.0, 50.0)
FIRST_STEP = 8  # steps from the 8th range on are scored
TARGET_SHARE, TARGET_MEDIAN, TARGET_P95 = 0.95, 0.05, 1.0
#: Final = batch when the rotations agree to this [rad] and the translations to this [m].
FINAL_ROTATION_RAD, FINAL_TRANSLATION_M = 1e-6, 1e-3
PAPER = SdpSettings(solver="cvxpy")
BATCH = fglocal.SolveParams(region=None)


def sequence(snr_db: float, seed: int, index: int, length: int) -> fglocal.RangeProblem:
    return fglocal.simulate(length, snr_db=snr_db, seed=[seed, int(snr_db), index]).problem()


def track(problem: fglocal.RangeProblem, engine: str = "numpy") -> tuple[fglocal.RangeTracker, list]:
    tracker = fglocal.RangeTracker(engine=engine)
    steps = [tracker.add(problem.ref_position_m[k], problem.local_position_m[k], problem.range_m[k], t=problem.time_s[k],
                         sigma_m=problem.sigma_m[k]) for k in range(problem.num_measurements)]
    return tracker, steps


def best_costs(problem: fglocal.RangeProblem, steps: list) -> list[float]:
    """The least cost known on every prefix from FIRST_STEP ranges on."""
    out, previous = [], None
    for n in range(FIRST_STEP, problem.num_measurements + 1):
        prefix = problem.subset(np.arange(n))
        result = fglocal.solve_agent(prefix, BATCH)
        costs = [result.cost if result.cost is not None else np.inf]
        if previous is not None:  # LM continued from the previous prefix's best
            costs.append(AgentGraph(prefix, "6dof", prefix.sigma_m).optimize(previous.world_R_local, previous.world_t_local).final_cost)
        if steps[n - 1].cost is not None:
            costs.append(steps[n - 1].cost)
        out.append(float(min(costs)))
        previous = result.best_fit or previous
    return out


def paper_seconds(problem: fglocal.RangeProblem, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _paper_pipeline(problem, PAPER)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def final_check(tracker: fglocal.RangeTracker, problem: fglocal.RangeProblem, last_step) -> dict:
    final = tracker.finalize()["agent"]
    batch = fglocal.solve_agent(problem)
    row = {"status_final": final.status.value, "status_batch": batch.status.value, "cost_final": final.cost, "cost_batch": batch.cost,
           "last_add_cost_above_batch": None if last_step.cost is None else 2.0 * (last_step.cost - batch.cost)}
    if final.world_R_local is None or batch.world_R_local is None:
        row.update(equal=final.world_R_local is None and batch.world_R_local is None and final.status == batch.status, rotation_rad=None, translation_m=None)
        return row
    angle = geodesic_angle_rad(final.world_R_local, batch.world_R_local)
    shift = float(np.linalg.norm(final.world_t_local - batch.world_t_local))
    row.update(equal=bool(final.status == batch.status and angle <= FINAL_ROTATION_RAD and shift <= FINAL_TRANSLATION_M),
               rotation_rad=float(angle), translation_m=shift)
    return row


def linearisation_us(repeats: int) -> dict:
    """Per-range linearisation [us]: Python CustomFactor, C++ RangeFactorWithTransform3D, batch factor / N."""
    rng = np.random.default_rng(7)
    pose_key, point_key = gtsam.symbol("T", 0), gtsam.symbol("r", 0)
    ref, local = rng.normal(scale=500.0, size=3), rng.normal(scale=100.0, size=3)
    values = gtsam.Values()
    values.insert(pose_key, gtsam.Pose3(gtsam.Rot3.Rodrigues(0.1, 0.2, 0.3), np.array([100.0, 50.0, 20.0])))
    values.insert(point_key, ref)
    python = fglocal.range_factor(pose_key, 800.0, 2.0, local, ref)
    cpp = fglocal.range_factor_to_point(pose_key, point_key, 800.0, 2.0, local)
    n = 100
    batch = fglocal.batch_range_factor(pose_key, np.full(n, 800.0), 2.0, rng.normal(scale=100.0, size=(n, 3)), rng.normal(scale=500.0, size=(n, 3)))

    def per_call(factor, number):
        return 1e6 * min(timeit.repeat(lambda: factor.linearize(values), number=number, repeat=repeats)) / number

    return {"python_custom_factor": per_call(python, 500), "cpp_range_factor_with_transform": per_call(cpp, 5000),
            "batch_factor_per_range": per_call(batch, 200) / n}


def run(quick: bool = False, sequences: int | None = None, length: int | None = None, seed: int = 13, snrs=None) -> dict:
    """Run the benchmark, print the figures and return them.

    Args:
        quick: one short sequence per SNR at 30 and 50 dB (a few seconds; the tests run it).
        sequences: sequences per SNR (default 1 quick, 6 full).
        length: ranges per sequence (default 24 quick, 100 full).
        seed: seed of the sequences.
    """
    started = time.perf_counter()
    sequences = sequences or (1 if quick else 6)
    length = length or (24 if quick else 100)
    snrs = snrs or ((30.0, 50.0) if quick else FULL_SNRS)
    print(f"fglocal tracker benchmark ({'quick' if quick else 'full'}): SNR {', '.join(f'{s:g}' for s in snrs)} dB, {sequences} sequence(s) "
          f"of {length} ranges each, seed {seed}; {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        warm = sequence(30.0, seed, 999, 12)  # compile the SDP, the screen and gtsam before timing anything
        _paper_pipeline(warm, PAPER)
        track(warm)
        rows = {}
        for snr in snrs:
            hits = scored = no_pose = full = 0
            add_s, paper_s, finals, gaps, gtsam_cheap_s, numpy_cheap_s = [], [], [], [], [], []
            for index in range(sequences):
                problem = sequence(snr, seed, index, length)
                tracker, steps = track(problem)
                best = best_costs(problem, steps)
                for step, cost in zip(steps[FIRST_STEP - 1:], best):
                    scored += 1
                    full += step.full_solve
                    if step.cost is None:
                        no_pose += 1
                        continue
                    gap = 2.0 * (step.cost - cost)
                    gaps.append(gap)
                    hits += gap <= 1.0
                add_s += [s.update_s for s in steps[FIRST_STEP - 1:]]
                numpy_cheap_s += [s.update_s for s in steps[FIRST_STEP - 1:] if s.trigger == "cheap"]
                paper_s.append(paper_seconds(problem))
                finals.append(final_check(tracker, problem, steps[-1]))
                if index == 0:
                    _, gtsam_steps = track(problem, engine="gtsam")
                    gtsam_cheap_s += [s.update_s for s in gtsam_steps[FIRST_STEP - 1:] if s.trigger == "cheap"]
            paper = float(np.median(paper_s))
            rows[snr] = {"share": hits / scored, "scored": scored, "no_pose": no_pose, "full_share": full / scored,
                         "worst_gap": float(max(gaps)) if gaps else None, "final_equal": sum(f["equal"] for f in finals), "sequences": sequences,
                         "finals": finals, "paper_ms": 1e3 * paper, "add_median_ms": 1e3 * float(np.median(add_s)),
                         "add_p95_ms": 1e3 * float(np.percentile(add_s, 95)), "median_ratio": float(np.median(add_s)) / paper,
                         "p95_ratio": float(np.percentile(add_s, 95)) / paper,
                         "cheap_median_ms": {"numpy": 1e3 * float(np.median(numpy_cheap_s)) if numpy_cheap_s else None,
                                             "gtsam": 1e3 * float(np.median(gtsam_cheap_s)) if gtsam_cheap_s else None}}
    print("\n(a) within one chi-square unit of the best cost, steps from the 8th range on (target >= 95 %)")
    print(f"{'SNR':>4} | {'share':>7} {'steps':>6} {'no pose':>7} {'worst 2*gap':>11} | (b) final = batch | last add 2*(cost - batch)")
    for snr, r in rows.items():
        last = [f["last_add_cost_above_batch"] for f in r["finals"] if f["last_add_cost_above_batch"] is not None]
        print(f"{snr:4.0f} | {100 * r['share']:6.1f}% {r['scored']:6d} {r['no_pose']:7d} {r['worst_gap'] if r['worst_gap'] is not None else float('nan'):11.3g} | "
              f"{r['final_equal']:>6d} of {r['sequences']:<8d} | max {max(last) if last else float('nan'):.3g}")
    print("\n(c) add time from the 8th range on against one paper-pipeline solve of the whole sequence (targets: median <= 0.05, p95 <= 1.0)")
    print(f"{'SNR':>4} | {'paper ms':>8} | {'median ms':>9} {'ratio':>6} | {'p95 ms':>7} {'ratio':>6} | {'full solves':>11} | cheap step median ms: numpy / gtsam LM")
    for snr, r in rows.items():
        cheap = r["cheap_median_ms"]
        print(f"{snr:4.0f} | {r['paper_ms']:8.2f} | {r['add_median_ms']:9.3f} {r['median_ratio']:6.3f} | {r['add_p95_ms']:7.2f} {r['p95_ratio']:6.3f} | "
              f"{100 * r['full_share']:10.1f}% | {cheap['numpy'] or float('nan'):.3f} / {cheap['gtsam'] or float('nan'):.3f}")
    lin = linearisation_us(3 if quick else 7)
    print("\nper-range linearisation [us]: Python CustomFactor (range_factor) {python_custom_factor:.2f}, C++ RangeFactorWithTransform3D "
          "(range_factor_to_point) {cpp_range_factor_with_transform:.2f}, batch factor per range {batch_factor_per_range:.2f}".format(**lin))
    elapsed = time.perf_counter() - started
    print(f"\nbenchmark wall time {elapsed:.1f} s, load average {os.getloadavg()[0]:.2f} at end")
    return {"config": {"quick": quick, "sequences": sequences, "length": length, "seed": seed, "snrs": list(snrs)},
            "rows": rows, "linearisation_us": lin, "wall_s": elapsed}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one short sequence at 30 and 50 dB")
    parser.add_argument("--sequences", type=int, default=None, help="sequences per SNR (default 1 quick / 6 full)")
    parser.add_argument("--length", type=int, default=None, help="ranges per sequence (default 24 quick / 100 full)")
    parser.add_argument("--seed", type=int, default=13, help="sequence seed")
    args = parser.parse_args(argv)
    compiled.set_mode(os.environ.setdefault("FGLOCAL_COMPILED", "always"))  # time the compiled steady state (fglocal.core.compiled)
    run(quick=args.quick, sequences=args.sequences, length=args.length, seed=args.seed)


if __name__ == "__main__":
    main()
