"""Are the 95 % regions honest? Coverage of the likelihood-ratio regions against the Gaussian (issue 11).

Run:  python scripts/bench_coverage.py [--quick] [--problems P] [--workers W] [--seed S] [--hard]

Seeded random problems as scripts/bench_global.py (smooth random paths 100-2000 m across, agents
500-1500 m apart, a uniform random frame; for 4 DOF a random yaw), white Gaussian range noise at
SNR_dB = 20 log10(mean true distance / sigma). Every problem is solved by the default
``solve_agent`` (its region stage on), with sigma given ("known") or estimated from the residuals
("est", the F form). Printed per cell:

  region    the fraction of waypoints whose true world position lies in its region_95 (the union
            of ellipsoids of the report), with a 95 % bootstrap interval over *problems* (the
            waypoints of one problem are strongly correlated);
  gaussian  the same for the 95 % ellipsoid of the gtsam marginal (the linearised covariance);
  vol       median over problems of the median waypoint volume ratio region / Gaussian ellipsoid;
  non-G     the fraction of problems reported non_gaussian;
  region ms the median time of the region stage, and solve ms the whole solve (same run).

``--hard``: the cells of scripts/bench_regions.py instead (short arcs to one reference UAV,
near-coplanar flights, the paper's kind at 15-20 dB with N = 8-12, 4-DOF, the planar ground robot,
sigma estimated; its seeded generators), with more columns: the statuses; the coverage over the
problems reported ``ok`` alone (what a planner acts on); "exact", the true waypoints inside the
*exact* likelihood-ratio region (each one's profile statistic minimised over the rotation with
the waypoint pinned: scripts/region_reference.py's second reference, needing no sampler);
"miss", the share of them outside region_95 (the exploration's miss; target 0), and "pad", the
share of true waypoints outside the exact region but inside region_95 (the representation's
padding: coverage above the exact region's). With 300 problems a cell whose
true coverage is 95 % reads 92.5-97.5 % (the binomial 95 % band over problems, were each
problem's waypoints all in or all out; pooling waypoints only narrows it).

Nothing here asserts; ``run()`` returns the table (a test runs the quick mode).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_regions (--hard), also in spawned workers

FULL_SNRS = (10.0, 15.0, 20.0, 30.0, 40.0, 60.0)
FULL_SIZES = (8, 12, 30)
QUICK_SNRS = (20.0, 60.0)
QUICK_SIZES = (8, 12)
#: (model, SNR, sigma known) cells beyond the main grid, at every size.
EXTRA_CELLS = (("6dof", 30.0, False), ("4dof", 20.0, True), ("4dof", 30.0, False))
TARGET_BAND = (0.93, 0.97)


def make_problem(rng: np.random.Generator, n: int, snr_db: float, model: str, sigma_known: bool):
    """A random two-agent problem; returns (problem, true world waypoints)."""
    from fglocal import RangeProblem
    from fglocal.core.so3 import rotation_from_yaw_pitch_roll_deg
    from fglocal.network.simulation import random_pair

    ref, local, rot, trans = random_pair(rng, n)
    if model == "4dof":  # a gravity-aligned frame: yaw only
        rot = rotation_from_yaw_pitch_roll_deg(float(rng.uniform(-180.0, 180.0)), 0.0, 0.0)
    truth = local @ rot.T + trans
    true_range = np.linalg.norm(truth - ref, axis=1)
    sigma = float(np.mean(true_range)) / 10 ** (snr_db / 20.0)
    ranges = np.abs(true_range + sigma * rng.normal(size=n))
    return RangeProblem(ref, local, ranges, sigma_m=sigma if sigma_known else None), truth


def _record(problem, truth, model: str, true_rotation=None) -> dict | None:
    """Solve one problem by the default pipeline; its coverage record (None without a region).

    With ``true_rotation``, also the exact region's verdict on each true waypoint (its profile
    statistic, scripts/region_reference.py): "exact_hits" the true waypoints inside the exact
    region, "missed" those inside it and outside region_95 (an exploration miss), "padded" those
    outside it and inside region_95 (the representation's padding)."""
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams
    from fglocal.simulation.sweep import waypoint_coverage

    n = len(truth)
    start = time.perf_counter()
    result = solve_agent(problem, SolveParams(model=model))
    seconds = time.perf_counter() - start
    if result.region is None:
        return {"n": n, "status": result.status.value, "region": False}
    region, gaussian = waypoint_coverage(result, truth, problem.local_position_m)
    exact = {}
    if true_rotation is not None:
        import region_reference

        stats, threshold = region_reference.waypoint_profile_statistics(problem, model, truth, float(result.cost), [true_rotation, result.world_R_local])
        inside, in_exact = result.region.contains_waypoints(truth), stats <= threshold
        exact = {"exact_hits": int(in_exact.sum()), "missed": int((in_exact & ~inside).sum()), "padded": int((~in_exact & inside).sum())}
    return {**exact, "n": n, "status": result.status.value, "region": True, "region_hits": region * n,
            "gaussian_hits": None if gaussian is None else gaussian * n,
            "volume_ratio": float(np.median(result.region.volume_ratios())), "non_gaussian": not result.region.gaussian_consistent,
            "capped": result.region.capped, "region_s": result.timings_s.get("region", 0.0), "solve_s": seconds}


def one_hard_problem(args) -> dict | None:
    """One seeded problem of scripts/bench_regions.py's cell ``cell`` (its generator and seeds)."""
    import bench_regions

    cell, seed, index = args
    family, model, n, noise, known = bench_regions.CELLS[cell]
    problem, truth, (rotation, _) = bench_regions.make_problem(np.random.default_rng([seed, cell, index]), family, model, n, noise, known)
    return _record(problem, truth, model, rotation)


def one_problem(args) -> dict | None:
    """Solve one seeded problem; the coverage record (None when no pose was determined)."""
    model, n, snr, known, seed, index = args
    rng = np.random.default_rng([seed, n, int(round(snr * 10)), int(known), ["6dof", "4dof"].index(model), index])
    problem, truth = make_problem(rng, n, snr, model, known)
    record = _record(problem, truth, model)
    return record if record["region"] else None


def bootstrap(hits, counts, rng, reps: int = 2000) -> tuple[float, float, float]:
    """Pooled rate and its 95 % bootstrap interval, resampling problems."""
    hits, counts = np.asarray(hits, float), np.asarray(counts, float)
    if not len(hits):
        return float("nan"), float("nan"), float("nan")
    idx = rng.integers(0, len(hits), size=(reps, len(hits)))
    boot = hits[idx].sum(axis=1) / counts[idx].sum(axis=1)
    return float(hits.sum() / counts.sum()), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def _pct(c) -> str:
    return f"{100 * c[0]:5.1f} [{100 * c[1]:5.1f}, {100 * c[2]:5.1f}]"


def run(quick: bool = False, problems: int | None = None, workers: int | None = None, seed: int = 2026) -> dict:
    sizes, snrs = (QUICK_SIZES, QUICK_SNRS) if quick else (FULL_SIZES, FULL_SNRS)
    problems = problems or (6 if quick else 300)
    cells = [("6dof", snr, True) for snr in snrs] + ([] if quick else list(EXTRA_CELLS)) + ([("6dof", 30.0, False)] if quick else [])
    jobs = [(model, n, snr, known, seed, i) for model, snr, known in cells for n in sizes for i in range(problems)]
    records = _map(one_problem, jobs, workers)
    rng = np.random.default_rng(0)
    rows = []
    print(f"{problems} problems per cell, seed {seed}; coverage of the true waypoints, % [95 % bootstrap over problems]; target {TARGET_BAND[0]:.0%}-{TARGET_BAND[1]:.0%}")
    header = f"{'model':>5} {'N':>3} {'SNR':>4} {'sigma':>5} {'solved':>6} | {'region':>21} | {'gaussian':>21} | {'vol':>5} | {'non-G':>5} | {'capped':>6} | {'region ms':>9} | {'solve ms':>8}"
    print(header)
    print("-" * len(header))
    k = 0
    for model, snr, known in cells:
        for n in sizes:
            chunk = [r for r in records[k:k + problems] if r is not None]
            k += problems
            gauss = [r for r in chunk if r["gaussian_hits"] is not None]
            row = {"model": model, "n": n, "snr_db": snr, "sigma": "known" if known else "est", "solved": len(chunk),
                   "region": bootstrap([r["region_hits"] for r in chunk], [r["n"] for r in chunk], rng),
                   "gaussian": bootstrap([r["gaussian_hits"] for r in gauss], [r["n"] for r in gauss], rng),
                   "volume_ratio_median": float(np.median([r["volume_ratio"] for r in chunk])) if chunk else float("nan"),
                   "non_gaussian": float(np.mean([r["non_gaussian"] for r in chunk])) if chunk else float("nan"),
                   "capped": float(np.mean([r["capped"] for r in chunk])) if chunk else float("nan"),
                   "region_ms_median": 1e3 * float(np.median([r["region_s"] for r in chunk])) if chunk else float("nan"),
                   "solve_ms_median": 1e3 * float(np.median([r["solve_s"] for r in chunk])) if chunk else float("nan")}
            rows.append(row)
            print(f"{model:>5} {n:3d} {snr:4.0f} {row['sigma']:>5} {len(chunk):6d} | {_pct(row['region'])} | {_pct(row['gaussian'])} | "
                  f"{row['volume_ratio_median']:5.2f} | {100 * row['non_gaussian']:4.0f}% | {100 * row['capped']:5.1f}% | "
                  f"{row['region_ms_median']:9.1f} | {row['solve_ms_median']:8.1f}", flush=True)
    inside = [r for r in rows if r["snr_db"] >= 15.0]
    print(f"cells at 15-60 dB with the region's coverage in {TARGET_BAND[0]:.0%}-{TARGET_BAND[1]:.0%}: "
          f"{sum(TARGET_BAND[0] <= r['region'][0] <= TARGET_BAND[1] for r in inside)} of {len(inside)}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return {"config": {"quick": quick, "problems": problems, "seed": seed, "sizes": list(sizes), "snrs": list(snrs)}, "rows": rows}


def _map(function, jobs, workers: int | None) -> list:
    from fglocal.core.parallel import process_pool

    workers = workers or os.cpu_count() or 1
    if workers == 1:
        return [function(j) for j in jobs]
    with process_pool(workers) as pool:
        return list(pool.map(function, jobs, chunksize=4))


def run_hard(quick: bool = False, problems: int | None = None, workers: int | None = None, seed: int = 2026) -> dict:
    """Coverage on scripts/bench_regions.py's hard cells (``--hard``): per cell the statuses, the
    coverage over every problem with a region and over the ``ok`` ones; then the worst cell."""
    import bench_regions

    problems = problems or (4 if quick else 300)
    cells = [5, 16] if quick else list(range(len(bench_regions.CELLS)))
    records = _map(one_hard_problem, [(c, seed, i) for c in cells for i in range(problems)], workers)
    rng = np.random.default_rng(0)
    rows = []
    print(f"{problems} problems per cell (scripts/bench_regions.py's cells), seed {seed}; coverage of the true waypoints, "
          f"% [95 % bootstrap over problems]; target {TARGET_BAND[0]:.0%}-{TARGET_BAND[1]:.0%}, none below 92 %")
    header = (f"{'family':>6} {'model':>6} {'N':>3} {'noise':>7} {'sigma':>5} | {'statuses':<32} | {'region, every problem':>21} | "
              f"{'region, ok':>21} | {'exact':>21} | {'miss':>5} | {'pad':>5} | {'gaussian':>21} | {'vol':>5} | {'region ms':>9}")
    print(header)
    print("-" * len(header))
    for k, cell in enumerate(cells):
        family, model, n, noise, known = bench_regions.CELLS[cell]
        chunk = records[k * problems:(k + 1) * problems]
        solved = [r for r in chunk if r["region"]]
        ok = [r for r in solved if r["status"] == "ok"]
        gauss = [r for r in solved if r["gaussian_hits"] is not None]
        statuses = Counter(r["status"] for r in chunk)
        row = {"family": family, "model": model, "n": n, "noise": noise, "sigma": "known" if known else "est",
               "statuses": dict(statuses), "with_region": len(solved), "ok": len(ok),
               "region": bootstrap([r["region_hits"] for r in solved], [r["n"] for r in solved], rng),
               "region_ok": bootstrap([r["region_hits"] for r in ok], [r["n"] for r in ok], rng),
               "gaussian": bootstrap([r["gaussian_hits"] for r in gauss], [r["n"] for r in gauss], rng),
               "exact": bootstrap([r["exact_hits"] for r in solved], [r["n"] for r in solved], rng),
               "missed": sum(r["missed"] for r in solved) / max(sum(r["exact_hits"] for r in solved), 1),
               "padded": sum(r["padded"] for r in solved) / max(sum(r["n"] for r in solved), 1),
               "volume_ratio_median": float(np.median([r["volume_ratio"] for r in solved])) if solved else float("nan"),
               "region_ms_median": 1e3 * float(np.median([r["region_s"] for r in solved])) if solved else float("nan")}
        rows.append(row)
        status_text = " ".join(f"{name[:5]}{count}" for name, count in sorted(statuses.items()))
        print(f"{bench_regions._cell_name(bench_regions.CELLS[cell])} | {status_text:<32} | {_pct(row['region'])} | "
              f"{_pct(row['region_ok'])} | {_pct(row['exact'])} | {100 * row['missed']:5.1f} | {100 * row['padded']:5.1f} | "
              f"{_pct(row['gaussian'])} | {row['volume_ratio_median']:5.2f} | {row['region_ms_median']:9.1f}", flush=True)
    rated = [r for r in rows if r["with_region"]]
    for key, what in (("region", "every problem with a region"), ("region_ok", "the ok problems"), ("exact", "the exact region")):
        cells_rated = [r for r in rated if not np.isnan(r[key][0])]
        if cells_rated:
            worst = min(cells_rated, key=lambda r: r[key][0])
            print(f"{what}: in band {sum(TARGET_BAND[0] <= r[key][0] <= TARGET_BAND[1] for r in cells_rated)} of {len(cells_rated)} cells, "
                  f"above {sum(r[key][0] > TARGET_BAND[1] for r in cells_rated)}, below 92 % {sum(r[key][0] < 0.92 for r in cells_rated)}; "
                  f"worst {worst['family']} {worst['model']} N = {worst['n']} sigma {worst['sigma']}: {_pct(worst[key])}")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return {"config": {"quick": quick, "problems": problems, "seed": seed, "hard": True}, "rows": rows}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a small grid (a test runs it)")
    parser.add_argument("--problems", type=int, help="problems per cell (default 300; quick 6)")
    parser.add_argument("--workers", type=int, help="processes (default: every core)")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--hard", action="store_true", help="scripts/bench_regions.py's hard cells (statuses, coverage over ok problems)")
    args = parser.parse_args(argv)
    (run_hard if args.hard else run)(args.quick, args.problems, args.workers, args.seed)


if __name__ == "__main__":
    main()
