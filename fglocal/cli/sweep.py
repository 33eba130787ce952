"""``fglocal sweep``: Monte Carlo over SNR, N, trajectory kind and method, against the Cramer-Rao bound."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from fglocal.cli.common import FIGURE_SUFFIXES, check_output_file, choice_list, emit_json, finite_float, float_list, int_option, save_figure, text_stream
from fglocal.simulation.scenario import MAX_SNR_DB

EXAMPLES = """examples:
  fglocal sweep --snr 10,20,30 --n 7,10,30 --trials 50 --seed 1 --out sweep.jsonl --json summary.json
  fglocal sweep --snr 30 --n 10 --trials 20 --method fglocal,sdp_lm --kind circle,figure_eight --markdown
  fglocal sweep --snr 30,40 --n 12 --trials 20 --model 4dof --frame yaw --estimate-bias --range-bias 3 --out sweep_4dof.jsonl
"""


def add_parser(commands) -> None:
    from fglocal.simulation.scenario import FRAME_KINDS, TRAJECTORY_KINDS
    from fglocal.simulation.sweep import METHODS

    sweep = commands.add_parser("sweep", help="Monte Carlo sweep over SNR, N, trajectory kind and method, against the Cramer-Rao bound",
                                epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid = sweep.add_argument_group("the grid")
    grid.add_argument("--snr", required=True, metavar="DB,...", help="SNR levels [dB], e.g. 10,20,30")
    grid.add_argument("--n", required=True, metavar="N,...", help="measurement counts (>= 7), e.g. 7,10,30")
    grid.add_argument("--trials", default="200", help="random scenarios per cell (default 200)")
    grid.add_argument("--seed", default="1", help="root seed (default 1)")
    grid.add_argument("--kind", default="random_walk", metavar="KIND,...", help="trajectory kinds, any of " + ", ".join(TRAJECTORY_KINDS) + " (default random_walk)")
    grid.add_argument("--method", default="fglocal", metavar="M,...",
                      help="methods, any of: " + "; ".join(f"{name} ({what})" for name, what in METHODS.items()) + ". Default fglocal")
    grid.add_argument("--frame", default="so3", metavar="FRAME", help="local frame, one of " + ", ".join(FRAME_KINDS) + " (default so3; yaw: gravity-aligned)")
    grid.add_argument("--brute-force", default="0", metavar="STARTS", help="random-start LM runs per trial to find the best cost (default 0: off)")
    from fglocal.cli.solve import drift_spec
    from fglocal.core.drift_spec import DriftSpec
    from fglocal.core.options import RobustLoss
    from fglocal.models import MODEL_NAMES

    measurement = sweep.add_argument_group("measurement model (the method fglocal; the paper's methods are 6-DOF least squares)")
    measurement.add_argument("--model", choices=MODEL_NAMES, default="6dof", help="pose model solved for; each scenario's frame is projected onto it "
                             "(4dof and planar need --frame yaw; default 6dof)")
    measurement.add_argument("--estimate-bias", action="store_true", help="estimate one range bias per trial")
    measurement.add_argument("--estimate-scale", action="store_true", help="estimate one range scale error per trial (range = (1 + k) distance [+ bias])")
    measurement.add_argument("--robust", choices=RobustLoss.names(), help="robust m-estimator (consensus initialization, outlier rejection)")
    measurement.add_argument("--ins-drift", nargs="?", const=DriftSpec(), type=drift_spec, metavar="SPEC",
                             help="solve every trial as a drift chain (SPEC as for 'fglocal solve --ins-drift'): the trials' frames are rigid, "
                                  "so the sweep measures what modelling drift costs and whether its marginals stay honest")
    measurement.add_argument("--range-bias", type=finite_float, default=0.0, metavar="M", help="the ranges' true bias b [m] (default 0)")
    measurement.add_argument("--range-scale", type=finite_float, default=0.0, metavar="K", help="the ranges' true scale error k [-] (default 0)")
    output = sweep.add_argument_group("output")
    output.add_argument("--out", default="sweep.jsonl", metavar="RESULTS.jsonl", help="results streamed here, one line per trial; rerun to resume (default sweep.jsonl)")
    output.add_argument("--json", metavar="OUT", help="write the per-cell summary {\"cells\": [...]} to OUT ('-' for stdout)")
    output.add_argument("--plot", metavar="OUT.png", help="write coverage, efficiency and NEES against SNR, one line per N")
    output.add_argument("--markdown", action="store_true", help="print the summary as a Markdown table")
    output.add_argument("--no-progress", action="store_true", help="no progress bar")
    computation = sweep.add_argument_group("computation")
    computation.add_argument("--workers", default=None, metavar="K", help="local processes (default: every core); 1 runs serially")
    computation.add_argument("--dask", metavar="ADDRESS", help="run on Dask: a scheduler address (tcp://host:8786) or 'local' for a local cluster")
    sweep.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from fglocal.simulation.scenario import FRAME_KINDS, TRAJECTORY_KINDS
    from fglocal.simulation.sweep import METHODS, MeasurementSpec, SweepGrid, format_table, run_sweep, summarize

    snr = float_list(args.snr, "--snr", f"give finite SNR levels in dB from {-MAX_SNR_DB:g} to {MAX_SNR_DB:g} (a smaller noise is not physical), e.g. --snr 10,20,30", maximum=MAX_SNR_DB)
    n_hint = "every measurement count must be 7 to 100000, e.g. --n 7,10,30"
    n = [int_option(v, "--n", 7, n_hint, 100_000) for v in args.n.split(",")]
    if len(set(n)) != len(n):
        from fglocal.errors import InputError

        raise InputError(f"--n {args.n}: a value is given twice; give each once")
    grid = SweepGrid(
        snr_db=tuple(snr), n=tuple(n),
        trials=int_option(args.trials, "--trials", 1, "give 1 to 1000000 trials per cell", 1_000_000),
        seed=int_option(args.seed, "--seed", 0, "give a non-negative integer seed"),
        kinds=tuple(choice_list(args.kind, "--kind", TRAJECTORY_KINDS)),
        methods=tuple(choice_list(args.method, "--method", tuple(METHODS))),
        frame=choice_list(args.frame, "--frame", FRAME_KINDS)[0],
        brute_force_starts=int_option(args.brute_force, "--brute-force", 0, "give 0 (off) or up to 100000 random starts", 100_000),
        measurement=MeasurementSpec(model=args.model, estimate_bias=args.estimate_bias, estimate_scale=args.estimate_scale, robust=args.robust,
                                    true_bias_m=args.range_bias, true_scale=args.range_scale, ins_drift=args.ins_drift),
    )
    workers = None if args.workers is None else int_option(args.workers, "--workers", 1, "give 1 to 1024 workers", 1024)
    check_output_file(args.out, "--out")
    check_output_file(args.json, "--json", allow_stdout=True)
    check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
    text_out = text_stream(args.json)
    start = time.perf_counter()
    try:
        records = run_sweep(grid, args.out, workers=workers, dask=args.dask, progress=not args.no_progress)
    except KeyboardInterrupt as exc:
        terminated = type(exc).__name__ == "Terminated"
        print(f"fglocal: {'terminated' if terminated else 'interrupted'}; the finished trials are kept in {args.out}: rerun the same command to resume",
              file=sys.stderr)
        return 143 if terminated else 130
    elapsed = time.perf_counter() - start
    cells = summarize(grid, records)
    print(format_table(cells, markdown=args.markdown), file=text_out)
    where = f"dask {args.dask}" if args.dask else f"{workers or os.cpu_count()} local worker(s)"
    print(f"{len(records)} trial(s) in {args.out}; this run took {elapsed:.1f} s on {where}", file=text_out)
    if args.json:
        emit_json(args.json, json.dumps({"config": grid.config(), "cells": cells}, indent=1), text_out)
    if args.plot:
        from fglocal.io.plotting import plot_sweep

        save_figure(plot_sweep(cells, title=f"sweep: {', '.join(grid.methods)}, {', '.join(grid.kinds)}, {grid.trials} trials per cell"), args.plot, text_out)
    return 0
