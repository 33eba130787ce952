"""Does the region's exploration reach the truth where the truth is in the exact set? A cheap check
of completeness that needs no sampler (issue 21).

Run:  python scripts/bench_exploration.py [--quick] [--problems P] [--seed S]

A true waypoint lies in the exact waypoint region when its profile statistic (the statistic
minimised over every pose that puts that waypoint there: ``region_reference.waypoint_profile_statistics``,
a minimum over the rotation alone, taken from the true and the estimated rotations) is below the
waypoint threshold; such a true waypoint outside ``region_95`` is a miss of the exploration,
whatever the sampling. Problems come from scripts/bench_regions.py's generators (short arcs,
near-coplanar flights, the paper's kind at 15-30 dB, sigma estimated), each solved in this process
with three explorations: BEFORE (before issue 21's work: 24 random directions, no aimed walks, one
corrector step, the moment ellipsoid unfloored), LAST (the aimed walks, the floored moment and two
corrector steps, without step halving or branches) and the default (with them). Printed per cell
and setting: the miss (share of true waypoints in the exact region and outside region_95), the
truth's coverage over every problem with a region, the region stage's mean time; then the pooled
miss and the worst cell.

Nothing here asserts; ``run()`` returns the table (a test runs the quick mode).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_regions, region_reference

#: (family, model, N, noise, sigma known) as scripts/bench_regions.py's CELLS.
CELLS = (("arc", "6dof", 12, 1.5, True), ("arc", "6dof", 16, 1.5, True), ("arc", "6dof", 24, 1.5, True), ("arc", "6dof", 16, 1.5, False),
         ("arc", "4dof", 12, 1.5, True), ("flat", "6dof", 12, None, True), ("flat", "6dof", 30, None, True), ("paper", "6dof", 8, 30.0, True),
         ("paper", "6dof", 8, 15.0, True), ("paper", "6dof", 12, 20.0, False))
QUICK_CELLS = CELLS[1:2] + CELLS[4:5] + CELLS[7:8]
#: The exploration of before the aimed walks, the floored moment and the second corrector step.
BEFORE = {"num_directions": 24, "num_directions_secondary": 12, "waypoint_walks": 0, "corrector_steps": 1, "floor_moment": False,
          "step_halvings": 0, "branches": 0}
#: Last session's default: no step halving, no branches along the valleys.
LAST = {"step_halvings": 0, "branches": 0}


def run(quick: bool = False, problems: int | None = None, seed: int = 5150) -> dict:
    import bench_regions
    import region_reference

    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams
    from fglocal.pipeline.regions import RegionSettings

    problems = problems or (3 if quick else 20)
    settings = {"before": RegionSettings(**BEFORE), "last": RegionSettings(**LAST), "default": RegionSettings()}
    rows, totals = [], {name: [0, 0] for name in settings}
    start = time.perf_counter()
    print(f"{problems} problems per cell, seed {seed}; miss = true waypoints outside region_95 among those in the exact region (target 0)")
    print(f"{'family':>6} {'model':>5} {'N':>3} {'noise':>5} {'sigma':>5} | " + " | ".join(f"{name:>7}: miss %  cov %  ms" for name in settings))
    for c, (family, model, n, noise, known) in enumerate(QUICK_CELLS if quick else CELLS):
        row = {"family": family, "model": model, "n": n, "noise": noise, "sigma": "known" if known else "est"}
        for name, region in settings.items():
            miss = tested = covered = counted = 0
            seconds = 0.0
            for i in range(problems):
                problem, truth, (rot, _) = bench_regions.make_problem(np.random.default_rng([seed, c, i, n]), family, model, n, noise, known)
                result = solve_agent(problem, SolveParams(model=model, region=region))
                if result.region is None:
                    continue
                seconds += result.timings_s.get("region", 0.0)
                inside = result.region.contains_waypoints(truth)
                covered, counted = covered + int(inside.sum()), counted + n
                stats, threshold = region_reference.waypoint_profile_statistics(problem, model, truth, float(result.cost), [rot, result.world_R_local])
                exact = stats <= threshold
                miss, tested = miss + int((exact & ~inside).sum()), tested + int(exact.sum())
            row[name] = {"miss": miss / tested if tested else float("nan"), "tested": tested, "coverage": covered / counted if counted else float("nan"),
                         "region_ms": 1e3 * seconds / problems}
            totals[name][0] += miss
            totals[name][1] += tested
        rows.append(row)
        print(f"{family:>6} {model:>5} {n:3d} {str(noise):>5} {row['sigma']:>5} | "
              + " | ".join(f"{'':>7}  {100 * row[k]['miss']:5.1f} {100 * row[k]['coverage']:6.1f} {row[k]['region_ms']:4.1f}" for k in settings), flush=True)
    pooled = {name: (m / t if t else float("nan")) for name, (m, t) in totals.items()}
    tested_rows = [r for r in rows if r["default"]["tested"]]
    worst = max(tested_rows, key=lambda r: r["default"]["miss"]) if tested_rows else None
    print("pooled miss: " + ", ".join(f"{name} {100 * v:.2f} %" for name, v in pooled.items())
          + ("" if worst is None else f"; worst cell (default): {worst['family']} {worst['model']} N = {worst['n']} sigma {worst['sigma']}, "
             f"{100 * worst['default']['miss']:.1f} %") + f"; {time.perf_counter() - start:.0f} s")
    return {"config": {"quick": quick, "problems": problems, "seed": seed}, "rows": rows, "pooled_miss": pooled}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="3 cells, 3 problems each (a test runs it)")
    parser.add_argument("--problems", type=int, help="problems per cell (default 20)")
    parser.add_argument("--seed", type=int, default=5150)
    args = parser.parse_args(argv)
    run(args.quick, args.problems, args.seed)


if __name__ == "__main__":
    main()
