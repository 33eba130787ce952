"""Are the 95 % regions honest? Coverage of the likelihood-ratio regions against the Gaussian (issue 11).

Run:  python scripts/bench_coverage.py [--quick] [--problems P] [--workers W] [--seed S]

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

Nothing here asserts; ``run()`` returns the table (a test runs the quick mode).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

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


def one_problem(args) -> dict | None:
    """Solve one seeded problem; the coverage record (None when no pose was determined)."""
    from fglocal.localize import solve_agent
    from fglocal.pipeline.params import SolveParams
    from fglocal.simulation.sweep import waypoint_coverage

    model, n, snr, known, seed, index = args
    rng = np.random.default_rng([seed, n, int(round(snr * 10)), int(known), ["6dof", "4dof"].index(model), index])
    problem, truth = make_problem(rng, n, snr, model, known)
    start = time.perf_counter()
    result = solve_agent(problem, SolveParams(model=model))
    seconds = time.perf_counter() - start
    if result.region is None:
        return None
    region, gaussian = waypoint_coverage(result, truth, problem.local_position_m)
    return {"n": n, "region_hits": region * n, "gaussian_hits": None if gaussian is None else gaussian * n,
            "volume_ratio": float(np.median(result.region.volume_ratios())), "non_gaussian": not result.region.gaussian_consistent,
            "capped": result.region.capped, "region_s": result.timings_s.get("region", 0.0), "solve_s": seconds}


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
    from fglocal.core.parallel import process_pool

    sizes, snrs = (QUICK_SIZES, QUICK_SNRS) if quick else (FULL_SIZES, FULL_SNRS)
    problems = problems or (6 if quick else 300)
    cells = [("6dof", snr, True) for snr in snrs] + ([] if quick else list(EXTRA_CELLS)) + ([("6dof", 30.0, False)] if quick else [])
    jobs = [(model, n, snr, known, seed, i) for model, snr, known in cells for n in sizes for i in range(problems)]
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        records = [one_problem(j) for j in jobs]
    else:
        with process_pool(workers) as pool:
            records = list(pool.map(one_problem, jobs, chunksize=4))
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


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a small grid (a test runs it)")
    parser.add_argument("--problems", type=int, help="problems per cell (default 300; quick 6)")
    parser.add_argument("--workers", type=int, help="processes (default: every core)")
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args(argv)
    run(args.quick, args.problems, args.workers, args.seed)


if __name__ == "__main__":
    main()
