"""The SDP relaxation's two solvers, side by side: cvxpy + Clarabel (compiled once: the reference)
and fglocal's interior-point method (fglocal.initialization.sdp_ipm, the default), the latter
with its compiled loop (the default, sdp_kernel) and with its numpy reference loop.

Run:  python scripts/bench_sdp.py [--quick] [--seeds S] [--repeat R] [--rlt]

Every problem (``random_pair`` geometries, N = 7, 10, 30, 100, noise-free and SNR 60/40/20/10 dB,
sigma = mean range / 10^(SNR/20); P built as ``sdp_initialize`` builds it) is solved by the three
in turn, ``--repeat`` times, interleaved. Printed per (N, SNR): the median time per solve of each
and the ratios cvxpy/ipm and numpy/ipm, the IPM's median iterations, the largest |objective
difference| and the largest angle between the two rank-1 rotations (cvxpy vs the IPM), the largest
|objective difference| between the two IPM loops and how many problems they solve in the same
iterations. Measured while the IPM was built (2-core machine, load 7-8): cvxpy 40.1 ms, Clarabel's
own API with the data updated in place 24.7 ms (Clarabel spends about 1.7 ms per iteration), the
IPM 7.5 ms (median over 500 solves). With the compiled loop (load 0.7-0.9): cvxpy 23.2 ms, the
numpy loop 4.2 ms, the compiled loop 1.2 ms, the same iterations on all 100 problems, objectives
within 2e-11. Nothing here asserts; ``run()`` returns the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import warnings

import numpy as np


def _rotation(x: np.ndarray) -> np.ndarray:
    from fglocal.core.so3 import project_to_so3

    w, v = np.linalg.eigh((x + x.T) / 2)
    lead = v[:, -1] / v[16, -1]
    return project_to_so3(lead[:9].reshape(3, 3))


def run(quick: bool = False, seeds: int | None = None, repeat: int | None = None, rlt: bool = False) -> dict:
    from fglocal import RangeProblem
    from fglocal.core.normalization import Normalization
    from fglocal.core.so3 import geodesic_angle_rad
    from fglocal.initialization.sdp import SdpSettings, compiled_sdp, lifted_cost
    from fglocal.network.simulation import random_pair

    seeds = seeds or (2 if quick else 5)
    repeat = repeat or (2 if quick else 5)
    snrs = (None, 20.0) if quick else (None, 60.0, 40.0, 20.0, 10.0)
    sizes = (7, 30) if quick else (7, 10, 30, 100)
    ipm_settings = SdpSettings(rlt=rlt)
    solvers = {"cvxpy": compiled_sdp(dataclasses.replace(ipm_settings, solver="cvxpy")), "ipm": compiled_sdp(ipm_settings),
               "numpy": compiled_sdp(dataclasses.replace(ipm_settings, compiled=False))}
    solvers["ipm"].solve(np.eye(17))  # numba's first call (compiling or loading the cache) is not timed
    print(f"SDP relaxation (17x17{', RLT' if rlt else ''}): cvxpy + Clarabel vs fglocal's IPM (compiled loop; 'numpy': its numpy reference loop"
          f"{', the same loop with RLT' if rlt else ''}), {seeds} problems per cell, {repeat} repeats, interleaved")
    print(f"{'N':>4} {'SNR dB':>7} {'cvxpy ms':>9} {'numpy ms':>9} {'ipm ms':>8} {'cvxpy/ipm':>9} {'numpy/ipm':>9} {'ipm it':>6} {'max |dobj|':>10} "
          f"{'max rot deg':>11} {'loops |dobj|':>12} {'same it':>7}")
    table = {}
    all_times = {name: [] for name in solvers}
    for n in sizes:
        for snr in snrs:
            times = {name: [] for name in solvers}
            dobj, drot, iterations, dloops, same_iterations = [], [], [], [], 0
            for seed in range(seeds):
                rng = np.random.default_rng(7000 + 100 * n + seed)
                ref, local, rot, t = random_pair(rng, n)
                d = np.linalg.norm(local @ rot.T + t - ref, axis=1)
                if snr is not None:
                    d = np.maximum(np.abs(d + rng.normal(scale=d.mean() / 10 ** (snr / 20), size=n)), 1e-3)
                problem = RangeProblem(ref, local, d)
                p = lifted_cost(problem, Normalization.for_problem(problem))
                answers = {}
                for _ in range(repeat):
                    for name, solver in solvers.items():
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            start = time.perf_counter()
                            x, status, _ = solver.solve(p)
                            times[name].append(time.perf_counter() - start)
                        answers[name] = (None if x is None else np.array(x), status)
                iterations.append(solvers["ipm"].last.iterations)
                same_iterations += solvers["ipm"].last.iterations == solvers["numpy"].last.iterations
                (xc, _), (xi, _), (xn, _) = answers["cvxpy"], answers["ipm"], answers["numpy"]
                if xc is not None and xi is not None:
                    dobj.append(abs(float(np.sum(p * xc)) - float(np.sum(p * xi))))
                    drot.append(np.degrees(geodesic_angle_rad(_rotation(xc), _rotation(xi))))
                if xn is not None and xi is not None:
                    dloops.append(abs(float(np.sum(p * xn)) - float(np.sum(p * xi))))
            row = {f"{name}_ms": 1e3 * float(np.median(times[name])) for name in solvers}
            row |= {"ipm_iterations": float(np.median(iterations)), "max_objective_difference": float(max(dobj)) if dobj else None,
                    "max_rotation_difference_deg": float(max(drot)) if drot else None,
                    "max_loops_objective_difference": float(max(dloops)) if dloops else None, "same_iterations": same_iterations / seeds}
            row["ratio"] = row["cvxpy_ms"] / row["ipm_ms"]
            row["numpy_ratio"] = row["numpy_ms"] / row["ipm_ms"]
            table[f"{n}@{'inf' if snr is None else f'{snr:g}'}"] = row
            for name in solvers:
                all_times[name] += times[name]
            print(f"{n:4d} {'inf' if snr is None else f'{snr:g}':>7} {row['cvxpy_ms']:9.2f} {row['numpy_ms']:9.2f} {row['ipm_ms']:8.2f} {row['ratio']:9.2f} "
                  f"{row['numpy_ratio']:9.2f} {row['ipm_iterations']:6.0f} {row['max_objective_difference'] or 0:10.1e} "
                  f"{row['max_rotation_difference_deg'] or 0:11.3f} {row['max_loops_objective_difference'] or 0:12.1e} {same_iterations:4d}/{seeds}")
    overall = {name: 1e3 * float(np.median(v)) for name, v in all_times.items()}
    print(f"overall median [ms]: cvxpy {overall['cvxpy']:.2f}, ipm numpy loop {overall['numpy']:.2f}, ipm compiled {overall['ipm']:.2f}; "
          f"cvxpy/ipm {overall['cvxpy'] / overall['ipm']:.2f}, numpy/compiled {overall['numpy'] / overall['ipm']:.2f} "
          f"({len(all_times['ipm'])} solves each)")
    return {"config": {"quick": quick, "seeds": seeds, "repeat": repeat, "rlt": rlt}, "table": table, "overall_ms": overall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 problems per cell, N = 7 and 30, noise-free and 20 dB")
    parser.add_argument("--seeds", type=int)
    parser.add_argument("--repeat", type=int)
    parser.add_argument("--rlt", action="store_true", help="with the RLT inequalities")
    args = parser.parse_args()
    from fglocal.core import compiled

    compiled.set_mode(os.environ.setdefault("FGLOCAL_COMPILED", "always"))  # time the compiled steady state (fglocal.core.compiled)
    run(quick=args.quick, seeds=args.seeds, repeat=args.repeat, rlt=args.rlt)


if __name__ == "__main__":
    main()
