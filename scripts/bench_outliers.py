"""NLOS outliers: robust estimation against plain least squares, in the same run (issue 6).

Run:  python scripts/bench_outliers.py [--quick] [--trials T] [--seed S] [--fraction F]

Seeded random problems (N = 30, SNR 40 dB, the paper's definition SNR_dB = 20 log10(mean true
distance / RMS noise), sigma known): the reference and the agent fly smooth random paths
100-2000 m across, 500-1500 m apart, with a uniform random rotation. A fraction (20 %) of the
ranges, chosen at random, is lengthened by U(20, 300) m (non-line-of-sight). For every trial:

  clean       plain least squares (fglocal.solve_agent) on the same ranges without the outliers:
              the reference error e_clean = |T_hat - T|
  ls          plain least squares on the contaminated ranges
  oracle      least squares on exactly the ranges that are not outliers (told which they are):
              the best any outlier-rejecting estimator can do, which shows how much of the
              criterion is lost to the 20 % of ranges that carry no information
  genie3      least squares without only the outliers longer than 3 sigma (told which): what a
              perfect 3-sigma detector would give, small NLOS offsets left in
  huber, cauchy, tukey
              fglocal.solve_agent(SolveParams(robust=...)): consensus initialization over
              300 seeded 10-range subsets, then gtsam LM with per-range robust factors, then least
              squares on the ranges not flagged (default: not longer than the fit by > 3 sigma),
              iterated until the set stops changing
  tukey2      tukey with the two-sided outlier test (|residual| > 3 sigma) instead of the default
              one-sided one (only ranges longer than the fit by > 3 sigma: NLOS only lengthens)

A method succeeds on a trial when its translation error is at most twice e_clean ("success");
"vs oracle" is the same test against twice the oracle's error (the other reading of the issue's
"outlier-free error": least squares with the outliers removed). Printed: both success rates,
the median error ratio e / e_clean, the median seconds per trial, and for the
robust methods the share of injected outliers that were flagged (recall) and of clean ranges
flagged (false alarms), and the causes of Tukey's misses against the oracle (failure_causes).
Nothing here asserts; ``run()`` returns the figures.

Also printed, the ceiling of the first test for an ideal estimator: with Gaussian errors, an
efficient estimator on the 24 clean ranges has error e_clean + eta, eta independent with
covariance (30/24 - 1) C (C the 30-range covariance), and |e_clean + eta| <= 2 |e_clean| holds in
95 % of trials only when the error is isotropic; range-only errors are elongated (the 1-sigma
ellipsoids of the README have axes 10:1 and more), and there it holds in about 83 %.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from fglocal.network.simulation import random_pair

ROBUST = ("huber", "cauchy", "tukey", "tukey2")  # tukey2: Tukey with the two-sided outlier test
METHODS = ("ls", "oracle", "genie3") + ROBUST


def make_problem(rng: np.random.Generator, n: int = 30, snr_db: float = 40.0, fraction: float = 0.2, low_m: float = 20.0, high_m: float = 300.0):
    """(clean problem, contaminated problem, outlier mask, R, T)."""
    from fglocal import RangeProblem

    ref, local, rot, trans = random_pair(rng, n)
    true_range = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    sigma = float(np.mean(true_range)) / 10 ** (snr_db / 20.0)
    clean = np.abs(true_range + sigma * rng.normal(size=n))
    mask = np.zeros(n, bool)
    mask[rng.choice(n, int(round(fraction * n)), replace=False)] = True
    dirty = clean + mask * rng.uniform(low_m, high_m, size=n)
    return RangeProblem(ref, local, clean, sigma_m=sigma), RangeProblem(ref, local, dirty, sigma_m=sigma), mask, rot, trans


def run_trial(seed: int, fraction: float = 0.2) -> dict:
    from fglocal import InitialEstimate, RefineSettings, SolveParams, solve_agent
    from fglocal.pipeline.refine import AgentGraph, refine_lm

    clean, dirty, mask, _, trans = make_problem(np.random.default_rng(seed), fraction=fraction)
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = solve_agent(clean)
        e_clean = float(np.linalg.norm(base.world_t_local - trans))
        start = time.perf_counter()
        ls = solve_agent(dirty)
        out["ls"] = {"error": float(np.linalg.norm(ls.world_t_local - trans)), "seconds": time.perf_counter() - start}
        start = time.perf_counter()
        oracle, _ = refine_lm(dirty.subset(~mask), InitialEstimate(base.world_R_local, base.world_t_local, "given"))
        out["oracle"] = {"error": float(np.linalg.norm(oracle.world_t_local - trans)), "seconds": time.perf_counter() - start}
        seen = mask & ((dirty.range_m - clean.range_m) > 3.0 * dirty.sigma_m)  # outliers a 3-sigma test can see
        start = time.perf_counter()
        genie, _ = refine_lm(dirty.subset(~seen), InitialEstimate(base.world_R_local, base.world_t_local, "given"))
        out["genie3"] = {"error": float(np.linalg.norm(genie.world_t_local - trans)), "seconds": time.perf_counter() - start}
        # The Tukey cost's own local minimum next to the truth (reached from the oracle's pose), to
        # tell a failure of the search from a failure of the cost itself (see failure_causes).
        tukey_graph = AgentGraph(dirty, "6dof", dirty.sigma_m, robust="tukey")
        near = tukey_graph.optimize(oracle.world_R_local, oracle.world_t_local, 0.0, RefineSettings())
        out["tukey_near_truth"] = {"error": float(np.linalg.norm(near.world_t_local - trans)), "cost": near.final_cost}
        for kind in ROBUST:
            start = time.perf_counter()
            result = solve_agent(dirty, SolveParams(robust=kind.rstrip("2"), one_sided=not kind.endswith("2")))
            seconds = time.perf_counter() - start
            flags = np.array(result.outliers)
            out[kind] = {"error": float(np.linalg.norm(result.world_t_local - trans)) if result.world_t_local is not None else np.inf,
                         "seconds": seconds, "recall": float(flags[seen].mean()) if seen.any() else 1.0,
                         "false_alarm": float(flags[~mask].mean())}
            if kind == "tukey":
                out[kind]["cost"] = tukey_graph.graph.error(tukey_graph.values(result.world_R_local, result.world_t_local))
    for value in out.values():
        value["ratio"] = value["error"] / max(e_clean, 1e-12)
    out["clean_error"] = e_clean
    return out


def failure_causes(rows: list[dict]) -> dict:
    """Why Tukey misses twice the oracle's error, trial by trial: "cost" when the Tukey cost's
    own local minimum next to the truth (LM from the oracle's pose) already misses it, or when
    the answer has a lower Tukey cost than that minimum (no optimiser of this cost can do
    better); "search" when that minimum succeeds with the lower cost (the estimator missed it)."""
    causes = {"cost": 0, "search": 0}
    for r in rows:
        oracle, tukey, near = r["oracle"]["error"], r["tukey"], r["tukey_near_truth"]
        if tukey["error"] <= 2.0 * oracle:
            continue
        near_fails = near["error"] > 2.0 * oracle
        causes["cost" if near_fails or tukey["cost"] <= near["cost"] else "search"] += 1
    return causes


def gaussian_ceiling(axes, fraction: float = 0.2, samples: int = 200_000, seed: int = 0) -> float:
    """P(|e_clean + eta| <= 2 |e_clean|) for an efficient estimator with Gaussian errors along
    ``axes`` (standard deviations) that drops ``fraction`` of the ranges (module docstring)."""
    rng = np.random.default_rng(seed)
    axes = np.asarray(axes, dtype=float)
    e_clean = rng.normal(size=(samples, 3)) * axes
    eta = rng.normal(size=(samples, 3)) * axes * np.sqrt(1.0 / (1.0 - fraction) - 1.0)
    return float(np.mean(np.linalg.norm(e_clean + eta, axis=1) <= 2.0 * np.linalg.norm(e_clean, axis=1)))


def run(quick: bool = False, trials: int | None = None, seed: int = 0, fraction: float = 0.2, workers: int = 1) -> dict:
    """Run the benchmark and print its table; returns {"config", "rates", "trials"}."""
    trials = trials or (8 if quick else 200)
    start = time.perf_counter()
    seeds = [seed + k for k in range(trials)]
    if workers > 1:  # each trial is seeded by its own number, so the figures do not depend on workers
        from concurrent.futures import ProcessPoolExecutor
        from functools import partial

        with ProcessPoolExecutor(workers) as pool:
            rows = list(pool.map(partial(run_trial, fraction=fraction), seeds))
    else:
        rows = [run_trial(k, fraction) for k in seeds]
    figures = {"config": {"quick": quick, "trials": trials, "seed": seed, "n": 30, "snr_db": 40.0, "fraction": fraction,
                          "outlier_m": [20.0, 300.0], "success": "translation error <= 2 x the outlier-free least-squares error"},
               "rates": {}, "trials": rows}
    print(f"NLOS outliers: N = 30, SNR 40 dB, {fraction:.0%} of ranges +U(20, 300) m, {trials} seeded trials (seed {seed})")
    print(f"{'method':<8} {'success':>8} {'vs oracle':>10} {'median e/e_clean':>17} {'p95 e/e_clean':>14} {'median s':>9} {'recall':>7} {'false alarm':>12}")
    figures["rates_vs_oracle"] = {}
    for method in METHODS:
        ratios = np.array([r[method]["ratio"] for r in rows])
        rate = float(np.mean(ratios <= 2.0))
        # the other reading of "outlier-free error": least squares on the same trial with the outliers removed
        vs_oracle = float(np.mean([r[method]["error"] <= 2.0 * r["oracle"]["error"] for r in rows]))
        figures["rates_vs_oracle"][method] = vs_oracle
        seconds = float(np.median([r[method]["seconds"] for r in rows]))
        figures["rates"][method] = rate
        recall = f"{np.mean([r[method]['recall'] for r in rows]):7.1%}" if method in ROBUST else f"{'-':>7}"
        alarm = f"{np.mean([r[method]['false_alarm'] for r in rows]):12.1%}" if method in ROBUST else f"{'-':>12}"
        print(f"{method:<8} {rate:8.1%} {vs_oracle:10.1%} {np.median(ratios):17.2f} {np.percentile(ratios, 95):14.2f} {seconds:9.3f} {recall} {alarm}")
    causes = failure_causes(rows)
    figures["tukey_failure_causes"] = causes
    print(f"tukey misses 2x the oracle's error in {sum(causes.values())} trials: {causes['cost']} where no optimiser of the Tukey cost "
          f"could do better (its local minimum next to the truth misses too, or costs more), {causes['search']} where the search missed that minimum")
    ceiling = {"isotropic": gaussian_ceiling((1.0, 1.0, 1.0), fraction), "elongated_10_to_1": gaussian_ceiling((1.0, 0.1, 0.1), fraction)}
    figures["ceiling"] = ceiling
    print(f"ceiling of 'success' for an efficient estimator told the outliers, Gaussian errors: "
          f"{ceiling['isotropic']:.1%} isotropic, {ceiling['elongated_10_to_1']:.1%} elongated 10:1")
    print(f"median outlier-free error {np.median([r['clean_error'] for r in rows]):.2f} m; wall time {time.perf_counter() - start:.1f} s")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 trials")
    parser.add_argument("--trials", type=int, help="number of seeded trials (default 200, quick 8)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fraction", type=float, default=0.2, help="fraction of ranges made outliers (default 0.2)")
    parser.add_argument("--workers", type=int, default=1, help="processes (the figures do not depend on it)")
    args = parser.parse_args()
    run(quick=args.quick, trials=args.trials, seed=args.seed, fraction=args.fraction, workers=args.workers)


if __name__ == "__main__":
    main()
