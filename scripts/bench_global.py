"""How often does each method reach the global minimum? (issue: "the global optimum every time")

Run:  python scripts/bench_global.py [--quick] [--trials T] [--workers W] [--seed S]

Seeded random problems: the reference and the agent each fly a smooth random path 100-2000 m
across, 500-1500 m apart, the agent's frame has a uniform random rotation; ranges carry white
Gaussian noise at SNR_dB = 20 log10(mean true distance / RMS noise) (the paper's definition), or
none ("inf"). For every problem the methods below run on the same data, and a method "reaches the
best" when its final cost is within 1e-6 (relative) of the best cost any of them found (the
200-start brute force is, by construction, almost always that best).

Methods:
  paper       the paper's pipeline: SDP relaxation, rank-1 rounding, Procrustes, then gtsam LM
  identity    gtsam LM from world_T_local = identity
  restart10   gtsam LM from 10 random starts (uniform rotation, agent centroid placed at the mean
              range from the reference's centroid in a random direction), best kept
  brute200    gtsam LM from 200 starts (100 as restart10, 100 with T solved given a random R)
  fglocal     fglocal.solve_agent: SDP + multi-hypothesis screening + gtsam polish

Printed: per cell (SNR, N) the rate of reaching the best and the median wall time per problem of
each method, and the time ratio fglocal / paper. Nothing here asserts; ``run()`` returns the table.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from fglocal.core import compiled
from fglocal.core.so3 import random_rotation_qr
from fglocal.network.simulation import random_pair

FULL_SNRS = (10.0, 20.0, 30.0, 40.0, float("inf"))
FULL_SIZES = (7, 10, 30, 100)
QUICK_SNRS = (20.0, float("inf"))
QUICK_SIZES = (7, 10)
METHODS = ("paper", "identity", "restart10", "brute200", "fglocal")
BEST_REL_TOL = 1e-6


def make_problem(rng: np.random.Generator, n: int, snr_db: float):
    """A random two-agent problem at the paper's SNR; returns (problem, R, T)."""
    from fglocal import RangeProblem

    ref, local, rot, trans = random_pair(rng, n)
    true_range = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    if np.isfinite(snr_db):
        sigma = float(np.mean(true_range)) / 10 ** (snr_db / 20.0)
        ranges = np.abs(true_range + sigma * rng.normal(size=n))
        return RangeProblem(ref, local, ranges, sigma_m=sigma), rot, trans
    return RangeProblem(ref, local, true_range), rot, trans


def _lm_from(problem, rotations, translations):
    """Best cost (sum of squared whitened residuals) of gtsam LM from each start."""
    from fglocal import InitialEstimate, RefineSettings
    from fglocal.pipeline.refine import AgentGraph, refine_lm

    graph = AgentGraph(problem, "6dof", problem.sigma_m)
    best = np.inf
    for rot, trans in zip(rotations, translations):
        refinement, _ = refine_lm(problem, InitialEstimate(rot, trans, "given"), RefineSettings(), graph)
        best = min(best, 2.0 * refinement.final_cost)
    return best


def _random_starts(problem, rng, count, solve_t=False):
    from fglocal.core.normalization import Normalization
    from fglocal.initialization.starts import translation_given_rotation

    rotations, translations = [], []
    centre_w, centre_l = problem.ref_position_m.mean(axis=0), problem.local_position_m.mean(axis=0)
    norm = Normalization.for_problem(problem)
    for _ in range(count):
        rot = random_rotation_qr(rng, negate=True)
        if solve_t:
            t_n = translation_given_rotation(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m, rot)
            trans = norm.translation_from_normalized(rot, t_n)
        else:
            direction = rng.normal(size=3)
            trans = centre_w + direction / np.linalg.norm(direction) * np.mean(problem.range_m) - rot @ centre_l
        rotations.append(rot)
        translations.append(trans)
    return rotations, translations


def _cost(problem, rot, trans):
    from fglocal.pipeline.refine import residuals_m

    r = residuals_m(problem, rot, trans)
    w = 1.0 if problem.sigma_m is None else problem.sigma_m
    return float(np.sum((r / w) ** 2))


def run_trial(args):
    """One problem, every method; returns {method: (cost, seconds)}."""
    import warnings

    from fglocal import SolveParams, solve_agent
    from fglocal.pipeline.search import SearchSettings

    seed, cell, trial, n, snr_db = args
    rng = np.random.default_rng(np.random.SeedSequence([seed, cell, trial]))
    problem, _, _ = make_problem(rng, n, snr_db)
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        start = time.perf_counter()
        paper = solve_agent(problem, SolveParams(search=SearchSettings(enabled=False)))
        out["paper"] = (_cost_of(problem, paper), time.perf_counter() - start)
        start = time.perf_counter()
        out["identity"] = (_lm_from(problem, [np.eye(3)], [np.zeros(3)]), time.perf_counter() - start)
        start = time.perf_counter()
        out["restart10"] = (_lm_from(problem, *_random_starts(problem, rng, 10)), time.perf_counter() - start)
        start = time.perf_counter()
        r1, t1 = _random_starts(problem, rng, 100)
        r2, t2 = _random_starts(problem, rng, 100, solve_t=True)
        out["brute200"] = (_lm_from(problem, r1 + r2, t1 + t2), time.perf_counter() - start)
        start = time.perf_counter()
        ours = solve_agent(problem)
        out["fglocal"] = (_cost_of(problem, ours), time.perf_counter() - start)
    return cell, trial, out


def _cost_of(problem, result):
    if result.refinement is None:
        return np.inf
    return _cost(problem, result.refinement.world_R_local, result.refinement.world_t_local)


def run(quick: bool = False, trials: int | None = None, workers: int | None = None, seed: int = 1) -> dict:
    """Run the benchmark; prints the table and returns {(snr, n): {method: {"rate", "median_s"}}}."""
    snrs, sizes = (QUICK_SNRS, QUICK_SIZES) if quick else (FULL_SNRS, FULL_SIZES)
    trials = trials or (6 if quick else 100)
    workers = workers or (1 if quick else os.cpu_count() or 1)
    cells = [(snr, n) for snr in snrs for n in sizes]
    jobs = [(seed, c, t, n, snr) for c, (snr, n) in enumerate(cells) for t in range(trials)]
    start = time.perf_counter()
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            results = list(pool.map(run_trial, jobs, chunksize=4))
    else:
        results = [run_trial(job) for job in jobs]
    wall = time.perf_counter() - start
    table = {}
    for c, (snr, n) in enumerate(cells):
        rows = [out for cell, _, out in results if cell == c]
        best = np.array([min(v[0] for v in out.values()) for out in rows])
        table[(snr, n)] = {}
        for method in METHODS:
            costs = np.array([out[method][0] for out in rows])
            reached = costs <= best * (1 + BEST_REL_TOL) + 1e-18
            table[(snr, n)][method] = {"rate": float(reached.mean()), "median_s": float(np.median([out[method][1] for out in rows])),
                                       "failures": int((~reached).sum())}
    print(f"fglocal global-minimum benchmark ({'quick' if quick else 'full'}): {trials} trials per cell, seed {seed}, {workers} worker(s), wall {wall:.0f} s")
    print("rate of reaching the best cost found by any method / median time per problem [ms]")
    header = f"{'SNR dB':>7} {'N':>4} | " + " | ".join(f"{m:>16}" for m in METHODS) + " | fglocal/paper time"
    print(header)
    print("-" * len(header))
    for (snr, n), row in table.items():
        cells_text = " | ".join(f"{100 * row[m]['rate']:6.1f}% {1e3 * row[m]['median_s']:7.1f}" for m in METHODS)
        ratio = row["fglocal"]["median_s"] / row["paper"]["median_s"]
        print(f"{snr:>7} {n:>4} | {cells_text} | {ratio:5.2f}x")
    overall = {m: float(np.mean([row[m]["rate"] for row in table.values()])) for m in METHODS}
    print("overall: " + ", ".join(f"{m} {100 * r:.2f}%" for m, r in overall.items()))
    return {"table": table, "overall": overall, "wall_s": wall, "trials": trials}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 SNRs x N in (7, 10), 6 trials, 1 worker")
    parser.add_argument("--trials", type=int, default=None, help="trials per cell (default 100; quick 6)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores; quick 1)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    compiled.set_mode(os.environ.setdefault("FGLOCAL_COMPILED", "always"))  # time the compiled steady state (fglocal.core.compiled)
    run(quick=args.quick, trials=args.trials, workers=args.workers, seed=args.seed)


if __name__ == "__main__":
    main()
