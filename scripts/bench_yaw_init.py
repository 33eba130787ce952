"""4-DOF initialization: the exact lifted yaw search against a small SDP relaxation (issue 6).

Run:  python scripts/bench_yaw_init.py [--quick] [--trials T] [--seed S]

With R = Rz(psi) the paper's lifted equation (Sec. III-A) is linear in
z = [c, s, T1, T2, T3, u1 = cT1 + sT2, u2 = -sT1 + cT2, S = |T|^2] (c = cos psi, s = sin psi):

    d^2 - |x|^2 - |y|^2 + 2 x3 y3 = -2 c (x1 y1 + x2 y2) - 2 s (x2 y1 - x1 y2) - 2 x1 T1 - 2 x2 T2
                                    + 2 (y3 - x3) T3 + 2 y1 u1 + 2 y2 u2 + S.

Two ways to get an initial (psi, T) from it, both on centred, scaled coordinates:

  exact   fglocal.initialization.yaw_search.lifted_yaw_minima: S freed, T eliminated given psi (a 4x4 solve), the
          1-D cost f(psi) gridded at 0.5 deg and Brent-refined: the global minimum of the lifted
          cost with S free
  sdp     a 9x9 SDP (X = [z; 1][z; 1]^T, PSD) with c^2 + s^2 = 1, the links u = Rz^T T,
          T = Rz u, S = |T|^2 = |u_12|^2 + T3^2, solved by Clarabel (compiled once, DPP), rounded
          by its leading eigenvector, psi = atan2(s, c), then T given psi

Printed per cell (N, SNR): the median solve time of each, the median yaw error against the truth
and the share of trials within 10 deg of it, and the median eigenvalue ratio of the SDP solution
(large = tight), and "solver=best": the share of trials in which fglocal's 4-DOF solve (every
lifted minimum, the small SDP, a ring of 16 yaws and the mirrors, screened together and the best
distinct minima refined by gtsam LM) reaches the best cost
of 36 LMs started 10 deg apart in yaw (within 1e-4 relative). Nothing here asserts; ``run()`` returns the figures.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np


def run(quick: bool = False, trials: int | None = None, seed: int = 0, final: bool = True) -> dict:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_bias import make_problem

    from fglocal import RangeProblem, RefineSettings, SolveParams, solve_agent
    from fglocal.core.normalization import Normalization
    from fglocal.core.so3 import rz
    from fglocal.initialization.yaw_search import _compiled_yaw_sdp, lifted_yaw_minima, sdp_yaw, translation_given_yaw
    from fglocal.pipeline.refine import AgentGraph

    trials = trials or (3 if quick else 100)
    sizes, snrs = ((7, 30), (10.0, 20.0, 40.0, float("inf"))) if not quick else ((7,), (40.0,))
    figures = {"config": {"quick": quick, "trials": trials, "seed": seed}, "table": {}}
    _compiled_yaw_sdp()  # compile once, outside the timings
    print(f"4-DOF initialization: exact lifted yaw search vs 9x9 SDP, {trials} seeded trials per cell")
    print("median |yaw - truth| [deg] and the share of trials within 10 deg of the true yaw (the LM capture region)")
    print(f"{'N':>4} {'SNR dB':>7} {'exact ms':>9} {'sdp ms':>8} {'exact err':>10} {'sdp err':>9} {'exact<10':>10} {'sdp<10':>9} {'eig ratio':>10}" + (f" {'solver=best':>12}" if final else ""))
    for n in sizes:
        for snr in snrs:
            t_exact, t_sdp, err_exact, err_sdp, ratios, reached = [], [], [], [], [], []
            for k in range(trials):
                rng = np.random.default_rng(seed + 1000 * n + k)
                problem, psi_true = make_problem(rng, True, 0.0, n=n, sigma_m=0.0, return_yaw=True)
                sigma = float(np.mean(problem.range_m)) / 10 ** (snr / 20)
                ranges = np.abs(problem.range_m + sigma * rng.normal(size=n))
                norm = Normalization(problem.ref_position_m.mean(axis=0), problem.local_position_m.mean(axis=0),
                                     Normalization.for_problem(problem).scale_m)
                ref, local, d = norm.world(problem.ref_position_m), norm.local(problem.local_position_m), ranges / norm.scale_m
                start = time.perf_counter()
                psi_exact = lifted_yaw_minima(ref, local, d)[0][0]
                t_exact.append(time.perf_counter() - start)
                start = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    psi_sdp, ratio = sdp_yaw(ref, local, d)
                t_sdp.append(time.perf_counter() - start)
                wrap = lambda a: abs(np.degrees(np.arctan2(np.sin(a), np.cos(a))))  # noqa: E731
                err_exact.append(wrap(psi_exact - psi_true))
                err_sdp.append(wrap(psi_sdp - psi_true))
                ratios.append(ratio)
                if final:  # does the 4-DOF solver reach the best of 36 LMs from yaws 10 deg apart?
                    noisy = RangeProblem(problem.ref_position_m, problem.local_position_m, ranges, sigma_m=sigma if sigma > 0 else None)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        result = solve_agent(noisy, SolveParams(model="4dof"))
                    graph = AgentGraph(noisy, "4dof", noisy.sigma_m)
                    ring = np.radians(np.arange(-180, 180, 10.0))
                    t_ring, _, _ = translation_given_yaw(ref, local, d, ring)
                    brute = min(graph.optimize(rz(p), norm.translation_from_normalized(rz(p), t), 0.0, RefineSettings()).final_cost
                                for p, t in zip(ring, t_ring))
                    reached.append(result.refinement.final_cost <= brute * (1 + 1e-4) + 1e-9)  # LM stops within ~1e-5 of a minimum
            row = {"exact_ms": 1e3 * float(np.median(t_exact)), "sdp_ms": 1e3 * float(np.median(t_sdp)),
                   "exact_yaw_error_deg": float(np.median(err_exact)), "sdp_yaw_error_deg": float(np.median(err_sdp)),
                   "exact_within_10deg": float(np.mean(np.array(err_exact) < 10)), "sdp_within_10deg": float(np.mean(np.array(err_sdp) < 10)),
                   "sdp_eigenvalue_ratio": float(np.median(ratios)), "solver_reaches_best": float(np.mean(reached)) if reached else None}
            figures["table"][f"{n}@{snr:g}"] = row
            print(f"{n:4d} {snr:7.0f} {row['exact_ms']:9.2f} {row['sdp_ms']:8.2f} {row['exact_yaw_error_deg']:10.2f} {row['sdp_yaw_error_deg']:9.2f} "
                  f"{row['exact_within_10deg']:10.0%} {row['sdp_within_10deg']:9.0%} {row['sdp_eigenvalue_ratio']:10.3g}"
                  + (f" {row['solver_reaches_best']:12.0%}" if reached else ""))
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--trials", type=int)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    run(quick=args.quick, trials=args.trials, seed=args.seed)


if __name__ == "__main__":
    main()
