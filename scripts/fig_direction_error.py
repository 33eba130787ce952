"""Paper Fig. "Direction error in degrees vs. number of measurements" at 10, 20 and 30 dB, 200
random trials per point, with the Cramer-Rao bound beside it; and the comparison the paper lacks:
the same curves for the paper's gradient flow (SDP + gradient flow), for gtsam LM (SDP + LM) and
for LM from a naive start (R = I, centroids aligned).

    python scripts/fig_direction_error.py --out docs/figures [--quick] [--workers K] [--dask ADDRESS]
        [--reuse out/sweep.jsonl]

Runs a sweep (fglocal.simulation.sweep) whose trials stream to OUT/fig_direction_error.jsonl (rerun to
resume), writes OUT/fig_direction_error.png (mean direction error, the paper's statistic, against
the mean the bound implies), OUT/fig_direction_error_rmse.png (RMS translation and rotation
errors against their bounds) and OUT/fig_direction_error.json (the per-cell summary).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FULL = dict(snr_db=(10.0, 20.0, 30.0), n=(7, 10, 15, 20, 30), trials=200, brute_force_starts=20)
# The full grid uses the headline sweep's seed, methods and brute force, so its N = 7, 10, 30
# trials can be reused from that sweep's results (--reuse).
QUICK = dict(snr_db=(10.0, 20.0, 30.0), n=(7, 12), trials=2, brute_force_starts=0)
METHODS = ("sdp_lm", "fglocal", "sdp_gf", "naive_lm")  # the order of the headline sweep, so its trials can be reused
SEED = 1
KIND = "random_walk"


def run(out_dir, quick: bool = True, workers: int | None = None, dask: str | None = None, progress: bool = False, reuse=None) -> list[Path]:
    """Run (or resume) the sweep and draw the figures into ``out_dir``; returns the written paths.

    ``reuse``: another sweep's results file (e.g. the headline sweep's) whose trials this grid
    shares; they are copied instead of recomputed (:func:`fglocal.simulation.sweep.import_trials`).
    """
    from fglocal.io.plotting import plot_error_vs_measurements
    from fglocal.simulation.sweep import SweepGrid, import_trials, run_sweep, summarize

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = SweepGrid(**(QUICK if quick else FULL), seed=SEED, kinds=(KIND,), methods=METHODS)
    stem = "fig_direction_error_quick" if quick else "fig_direction_error"
    if reuse is not None:
        print(f"reused {import_trials(reuse, grid, out / f'{stem}.jsonl')} trials of {reuse}")
    records = run_sweep(grid, out / f"{stem}.jsonl", workers=1 if quick and dask is None else workers, dask=dask, progress=progress)
    cells = summarize(grid, records)
    summary = out / f"{stem}.json"
    summary.write_text(json.dumps({"config": grid.config(), "cells": cells}, indent=1) + "\n")
    trials = grid.trials
    direction = plot_error_vs_measurements(
        cells, "direction_error_deg_mean", "crlb_direction_deg_mean", "mean direction error [deg]",
        f"Direction error of T vs number of measurements ({trials} trials per point; dashed: CRLB)")
    rmse_t = plot_error_vs_measurements(
        cells, "rmse_translation_m", "crlb_translation_m", "RMS translation error [m]",
        f"RMS translation error vs number of measurements ({trials} trials per point; dashed: CRLB)")
    paths = [out / f"{stem}.png", out / f"{stem}_rmse.png"]
    dpi = 60 if quick else 100
    direction.savefig(paths[0], dpi=dpi)
    rmse_t.savefig(paths[1], dpi=dpi)
    return paths + [summary]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/figures", help="folder for the figures and the sweep results")
    parser.add_argument("--quick", action="store_true", help="2 trials per point, N in {7, 12} (what the tests run)")
    parser.add_argument("--workers", type=int, default=None, help="local processes (default: every core)")
    parser.add_argument("--dask", default=None, help="Dask scheduler address or 'local'")
    parser.add_argument("--reuse", default=None, metavar="RESULTS.jsonl", help="copy the trials this grid shares from another sweep's results (same seed, methods, frame, brute force)")
    args = parser.parse_args(argv)
    for path in run(args.out, quick=args.quick, workers=args.workers, dask=args.dask, progress=True, reuse=args.reuse):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
