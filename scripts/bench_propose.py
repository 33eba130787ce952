"""Does flying the proposal turn ambiguous and weak flights into determined ones? (issue 24)

Run:  python scripts/bench_propose.py [--quick] [--flights F] [--seed S]

Flights (seeded; scripts/bench_regions.py's loop generator, imported): the agent ranges every
dt = 2 s to one GPS reference UAV, both flying smooth loops (radius 50-300 m, 5-15 m/s),
100-700 m apart, sigma 1.5 m, in a random frame (6dof: any rotation; 4dof: a yaw):
  arc    the first N = 8 or 12 ranges of the loops (altitude waves of 5-30 m);
  flat   the same with both agents' altitude held within 1 m (near coplanar: the mirror about the
         reference's plane nearly fits).
A drawn flight is kept when the pipeline calls it ``ambiguous`` or ``weak`` (the others are
redrawn, at most MAX_DRAWS per flight). Each kept flight is continued by K = 6 waypoints, dt 2 s,
within max speed 15 m/s and max climb 5 m/s (the agent moving in its local frame, the reference
continuing its loop, which is the reference plan given to the proposal):
  (a) propose  fglocal.propose's waypoints;
  (b) hold     the agent's loop continued (the current pattern held), clipped to the limits;
  (c) random   a random walk: every step a random heading and climb rate at full speed;
  (d) climb    the rule of thumb: the last horizontal velocity held, climbing at the limit.
Each continuation is flown in simulation (the true ranges plus noise, the flown ranges kept) and
the whole pipeline solves all N + K ranges. Printed per cell (family, model, N) and pooled:
  success   status ok AND every true waypoint (flown and new) inside region_95 [%];
  status    counts of the statuses after the proposal;
  width x2  the share of proposals whose predicted region half-width (its largest axis, the median
            over waypoints) is within a factor 2 of the realised one;
  time      the proposal's seconds (the flown solve included): median and max.
Targets (issue; printed, not asserted): proposal success >= 85 % and >= 25 points above the best
of (b)-(d); width within x2 in >= 80 %; a proposal in <= 2 s for K = 6. ``run()`` returns the
table (a test runs the quick mode).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_regions

#: (family, model, N)
CELLS = (("arc", "6dof", 8), ("arc", "6dof", 12), ("flat", "6dof", 12), ("arc", "4dof", 8), ("flat", "4dof", 12))
QUICK_CELLS = (("flat", "6dof", 12), ("arc", "4dof", 8))
STRATEGIES = ("propose", "hold", "random", "climb")
K, DT, MAX_SPEED, MAX_CLIMB, SIGMA = 6, 5.0, 15.0, 5.0, 1.5
#: The flown ranges' spacing [s] (the continuation's is DT).
FLOWN_DT = 2.0
#: Draws per kept flight before giving up on finding an ambiguous or weak one.
MAX_DRAWS = 40


def make_flight(rng: np.random.Generator, family: str, model: str, n: int) -> dict:
    """One seeded flight of N + K rows (the last K the held pattern): ref, truth (world), local, rot, trans, times."""
    import bench_regions

    times = np.concatenate([FLOWN_DT * np.arange(n, dtype=float), FLOWN_DT * (n - 1) + DT * np.arange(1, K + 1)])
    centre = np.array([0.0, 0.0, rng.uniform(50.0, 150.0)])
    ref = bench_regions._loop(rng, times, centre)
    gap = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
    truth = bench_regions._loop(rng, times, centre + gap * rng.uniform(100.0, 700.0) / np.linalg.norm(gap))
    if family == "flat":
        ref[:, 2] = centre[2] + rng.uniform(-0.5, 0.5, size=n + K)
        truth[:, 2] = truth[0, 2] + rng.uniform(-0.5, 0.5, size=n + K)
    rot = bench_regions._frame(rng, model)
    trans = rng.uniform(-1000.0, 1000.0, size=3)
    local = (truth - trans) @ rot
    return {"times": times, "ref": ref, "truth": truth, "local": local, "rot": rot, "trans": trans}


def flown_problem(flight: dict, n: int, rng: np.random.Generator):
    from fglocal import RangeProblem

    true_range = np.linalg.norm(flight["truth"][:n] - flight["ref"][:n], axis=1)
    return RangeProblem(flight["ref"][:n], flight["local"][:n], np.abs(true_range + SIGMA * rng.normal(size=n)), sigma_m=SIGMA,
                        time_s=flight["times"][:n], agent="uav2")


def _limited(start: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Waypoints from per-step displacements (K, 3), each clipped to the climb and speed limits."""
    steps = steps.copy()
    steps[:, 2] = np.clip(steps[:, 2], -MAX_CLIMB * DT, MAX_CLIMB * DT)
    norm = np.linalg.norm(steps, axis=1, keepdims=True)
    steps = np.where(norm > MAX_SPEED * DT, steps * (MAX_SPEED * DT / np.maximum(norm, 1e-300)), steps)
    return start + np.cumsum(steps, axis=0)


def continuation(strategy: str, flight: dict, problem, n: int, rng: np.random.Generator, params) -> tuple[np.ndarray, object]:
    """(K, 3) local waypoints of a strategy, and the proposal (for propose) or None."""
    from fglocal.planning.propose import last_state, propose

    local = flight["local"]
    if strategy == "propose":
        proposal = propose(problem, params)
        return proposal.waypoints_m, proposal
    if strategy == "hold":
        return _limited(local[n - 1], np.diff(local[n - 1:], axis=0)), None  # the loop continued at the proposal's times
    start, velocity = last_state(local[:n], flight["times"][:n], "agent")
    if strategy == "random":
        psi = rng.uniform(-np.pi, np.pi, size=K)
        w = rng.uniform(-MAX_CLIMB, MAX_CLIMB, size=K) * (1 - 1e-12)
        h = np.sqrt(MAX_SPEED**2 - w**2) * (1 - 1e-12)
        return _limited(start, np.stack([h * np.cos(psi), h * np.sin(psi), w], axis=1) * DT), None
    if strategy == "climb":
        step = np.array([velocity[0], velocity[1], 0.0])
        horizontal = min(np.linalg.norm(step), np.sqrt(MAX_SPEED**2 - MAX_CLIMB**2))
        step = step / max(np.linalg.norm(step), 1e-12) * horizontal
        step[2] = MAX_CLIMB * (1 - 1e-12)
        return _limited(start, np.tile(step * DT, (K, 1))), None
    raise ValueError(strategy)


def fly(flight: dict, problem, n: int, waypoints: np.ndarray, model: str, rng: np.random.Generator):
    """Fly the continuation in simulation and solve all ranges: (result, true world waypoints (N + K, 3))."""
    from fglocal import RangeProblem
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams

    world_new = waypoints @ flight["rot"].T + flight["trans"]
    ref_new = flight["ref"][n:n + K]
    ranges_new = np.abs(np.linalg.norm(world_new - ref_new, axis=1) + SIGMA * rng.normal(size=K))
    all_problem = RangeProblem(np.vstack([problem.ref_position_m, ref_new]), np.vstack([problem.local_position_m, waypoints]),
                               np.concatenate([problem.range_m, ranges_new]), sigma_m=SIGMA,
                               time_s=np.concatenate([problem.time_s, flight["times"][n:n + K]]), agent=problem.agent)
    truth = np.vstack([flight["truth"][:n], world_new])
    return solve_agent(all_problem, SolveParams(model=model)), truth


def run(quick: bool = False, flights: int | None = None, seed: int = 2424) -> dict:
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams
    from fglocal.planning.propose import ProposeParams, ReferencePlan

    flights = flights or (2 if quick else 20)
    cells = QUICK_CELLS if quick else CELLS
    start = time.perf_counter()
    print(f"{flights} ambiguous or weak flights per cell, seed {seed}; K = {K}, dt {DT:g} s, max speed {MAX_SPEED:g} m/s, max climb {MAX_CLIMB:g} m/s, "
          f"sigma {SIGMA:g} m; success = ok and every true waypoint in region_95")
    print(f"{'family':>6} {'model':>5} {'N':>3} | " + " ".join(f"{s:>8}" for s in STRATEGIES) + " | statuses after propose | width x2 | propose s (median, max)")
    rows, pooled, seconds_all, width_all = [], Counter(), [], []
    for c, (family, model, n) in enumerate(cells):
        wins, statuses, seconds, within, kept, draws = Counter(), Counter(), [], [], 0, 0
        for i in range(flights):
            for d in range(MAX_DRAWS):
                rng = np.random.default_rng([seed, c, i, d])
                flight = make_flight(rng, family, model, n)
                problem = flown_problem(flight, n, rng)
                draws += 1
                now = solve_agent(problem, SolveParams(model=model))
                if now.status.value in ("ambiguous", "weak"):
                    break
            else:
                continue
            kept += 1
            plan = ReferencePlan(flight["times"][n:n + K], flight["ref"][n:n + K])
            params = ProposeParams(K, DT, MAX_SPEED, MAX_CLIMB, reference_plan=plan, model=model)
            for s, strategy in enumerate(STRATEGIES):
                srng = np.random.default_rng([seed, c, i, 1000 + s])
                waypoints, proposal = continuation(strategy, flight, problem, n, srng, params)
                result, truth = fly(flight, problem, n, waypoints, model, srng)
                success = result.status.value == "ok" and result.region is not None and bool(np.all(result.region.contains_waypoints(truth)))
                wins[strategy] += success
                if proposal is not None:
                    statuses[result.status.value] += 1
                    seconds.append(proposal.seconds)
                    if result.region is not None:
                        realised = float(np.max(np.median(result.region.waypoint_extents_m(), axis=0)))
                        predicted = float(np.max(proposal.predicted.region_half_width_m))
                        within.append(0.5 <= predicted / realised <= 2.0)
                    else:
                        within.append(False)
        rate = {s: wins[s] / kept if kept else float("nan") for s in STRATEGIES}
        row = {"family": family, "model": model, "n": n, "kept": kept, "draws": draws, "success": rate, "statuses": dict(statuses),
               "width_within_2": float(np.mean(within)) if within else float("nan"),
               "seconds_median": float(np.median(seconds)) if seconds else float("nan"), "seconds_max": float(np.max(seconds)) if seconds else float("nan")}
        rows.append(row)
        pooled.update({s: wins[s] for s in STRATEGIES})
        pooled["kept"] += kept
        seconds_all += seconds
        width_all += within
        print(f"{family:>6} {model:>5} {n:3d} | " + " ".join(f"{100 * rate[s]:7.0f}%" for s in STRATEGIES)
              + f" | {', '.join(f'{k} {v}' for k, v in sorted(statuses.items())):<22} | {100 * row['width_within_2']:7.0f}% | "
              f"{row['seconds_median']:.2f}, {row['seconds_max']:.2f}  ({kept} kept of {draws} drawn)", flush=True)
    total = pooled["kept"]
    pooled_rate = {s: pooled[s] / total if total else float("nan") for s in STRATEGIES}
    best_baseline = max(pooled_rate[s] for s in STRATEGIES[1:])
    summary = {"success": pooled_rate, "margin": pooled_rate["propose"] - best_baseline, "width_within_2": float(np.mean(width_all)) if width_all else float("nan"),
               "seconds_median": float(np.median(seconds_all)) if seconds_all else float("nan"),
               "seconds_max": float(np.max(seconds_all)) if seconds_all else float("nan"), "flights": total}
    worst = min(rows, key=lambda r: r["success"]["propose"] if r["kept"] else 2.0)
    print("pooled   | " + " ".join(f"{100 * pooled_rate[s]:7.0f}%" for s in STRATEGIES)
          + f" | margin over the best baseline {100 * summary['margin']:+.0f} points | width x2 {100 * summary['width_within_2']:.0f}% | "
          f"{summary['seconds_median']:.2f}, {summary['seconds_max']:.2f} s ({total} flights)")
    print(f"worst cell (propose): {worst['family']} {worst['model']} N = {worst['n']}: {100 * worst['success']['propose']:.0f}% "
          f"(best baseline there {100 * max(worst['success'][s] for s in STRATEGIES[1:]):.0f}%); {time.perf_counter() - start:.0f} s")
    return {"config": {"quick": quick, "flights": flights, "seed": seed}, "rows": rows, "pooled": summary, "worst": worst}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="2 cells, 2 flights each (a test runs it)")
    parser.add_argument("--flights", type=int, help="kept flights per cell (default 20)")
    parser.add_argument("--seed", type=int, default=2424)
    args = parser.parse_args(argv)
    run(args.quick, args.flights, args.seed)


if __name__ == "__main__":
    main()
