"""Range bias recovered in simulation within its reported sigma (issue 6, ``--estimate-bias``).

Run:  python scripts/bench_bias.py [--quick] [--trials T] [--bias M] [--seed S]

Seeded random problems (N = 30, sigma 5 m known, the paths of scripts/bench_outliers.py): every
range carries the same bias b (default +25 m). For each model (6 DOF with a random rotation,
4 DOF with a random yaw) fglocal.solve_agent(SolveParams(estimate_bias=True)) reports
``range_bias_m`` and ``range_bias_sigma_m``; printed are the normalised errors
z = (b_hat - b) / sigma_hat: their mean (near 0 if unbiased), standard deviation (near 1 if the
reported sigma is honest), the share within 3 sigma, the median |b_hat - b| and sigma_hat, and
the trials whose geometry left the bias undetermined (reported unobservable, no sigma; left out).
Nothing here asserts; ``run()`` returns the figures.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np


def make_problem(rng: np.random.Generator, gravity_aligned: bool, bias_m: float, n: int = 30, sigma_m: float = 5.0, return_yaw: bool = False):
    from fglocal import RangeProblem
    from fglocal.core.so3 import random_rotation_qr, rz
    from fglocal.network.simulation import smooth_path

    yaw = rng.uniform(-np.pi, np.pi)
    rot = rz(yaw) if gravity_aligned else random_rotation_qr(rng, negate=True)
    ref = smooth_path(rng, n, rng.uniform(100.0, 2000.0), jitter=0.01)
    local = smooth_path(rng, n, rng.uniform(100.0, 2000.0), jitter=0.01)
    gap = rng.normal(size=3)
    gap *= rng.uniform(500.0, 1500.0) / np.linalg.norm(gap)
    trans = ref.mean(axis=0) + gap - rot @ local.mean(axis=0)
    ranges = np.linalg.norm(local @ rot.T + trans - ref, axis=1) + bias_m + sigma_m * rng.normal(size=n)
    problem = RangeProblem(ref, local, np.abs(ranges), sigma_m=sigma_m if sigma_m > 0 else None)
    return (problem, yaw) if return_yaw else problem


def run(quick: bool = False, trials: int | None = None, bias_m: float = 25.0, seed: int = 0) -> dict:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fglocal import SolveParams, solve_agent

    trials = trials or (4 if quick else 200)
    figures = {"config": {"quick": quick, "trials": trials, "bias_m": bias_m, "n": 30, "sigma_m": 5.0, "seed": seed}, "models": {}}
    print(f"Range bias b = {bias_m:+.1f} m, N = 30, sigma 5 m, {trials} seeded trials per model (seed {seed})")
    print(f"{'model':<6} {'mean z':>7} {'std z':>6} {'|z|<3':>6} {'median |err| m':>15} {'median sigma m':>15} {'median s':>9} {'undetermined':>12}")
    for model in ("6dof", "4dof"):
        z, err, sig, secs, undetermined = [], [], [], [], 0
        for k in range(trials):
            problem = make_problem(np.random.default_rng(seed + k), model == "4dof", bias_m)
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = solve_agent(problem, SolveParams(model=model, estimate_bias=True))
            secs.append(time.perf_counter() - start)
            if result.range_bias_sigma_m is None:  # the geometry did not determine the bias (status unobservable)
                undetermined += 1
                continue
            err.append(result.range_bias_m - bias_m)
            sig.append(result.range_bias_sigma_m)
            z.append(err[-1] / sig[-1])
        z = np.array(z)
        row = {"mean_z": float(z.mean()), "std_z": float(z.std()), "within_3_sigma": float(np.mean(np.abs(z) < 3)),
               "median_abs_error_m": float(np.median(np.abs(err))), "median_sigma_m": float(np.median(sig)), "undetermined": undetermined}
        figures["models"][model] = row
        print(f"{model:<6} {row['mean_z']:7.2f} {row['std_z']:6.2f} {row['within_3_sigma']:6.1%} {row['median_abs_error_m']:15.2f} "
              f"{row['median_sigma_m']:15.2f} {np.median(secs):9.3f} {undetermined:>12}")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 trials per model")
    parser.add_argument("--trials", type=int)
    parser.add_argument("--bias", type=float, default=25.0, help="true range bias [m] (default 25)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    run(quick=args.quick, trials=args.trials, bias_m=args.bias, seed=args.seed)


if __name__ == "__main__":
    main()
