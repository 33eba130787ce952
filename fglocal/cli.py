"""The ``fglocal`` command: a thin layer that turns arguments into library calls.

Known errors (:class:`fglocal.errors.FglocalError`) print one line on stderr and exit 1;
anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from fglocal.errors import FglocalError, InputError, ProblemError


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number of metres")
    return value


def build_parser() -> argparse.ArgumentParser:
    from fglocal import __version__

    parser = argparse.ArgumentParser(prog="fglocal", description="Factor-graph localization from distance-only measurements.")
    parser.add_argument("--version", action="version", version=f"fglocal {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    solve = commands.add_parser("solve", help="localize every GPS-denied agent in a measurement CSV")
    solve.add_argument("input", help="CSV with columns t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range[, sigma]")
    solve.add_argument("--sigma", type=_positive_float, metavar="M", help="range noise standard deviation [m] (overrides the file; default: the file's sigma column, else estimated from the residuals)")
    solve.add_argument("--json", metavar="OUT", help="write the JSON report to OUT ('-' for stdout; the summary then goes to stderr)")
    solve.add_argument("--plot", metavar="OUT.png", help="write the 3D plot of reference and recovered positions with 1-sigma ellipsoids")
    solve.add_argument("--init", choices=["auto", "sdp", "linear"], default="auto", help="initializer (default auto: SDP, linear fallback for N >= 16)")
    solve.add_argument("--refiner", choices=["lm", "gradient_flow"], default="lm", help="refinement (default lm: gtsam Levenberg-Marquardt)")
    solve.add_argument("--rlt", action="store_true", help="add RLT bounds to the SDP relaxation")
    solve.add_argument("--no-search", action="store_true", help="the paper's single SDP rounding + refinement, without the multi-hypothesis search (no alternatives are found)")
    from fglocal.network_cli import add_network_arguments

    add_network_arguments(solve)
    solve.add_argument("--model", choices=["6dof", "4dof"], default="6dof", help="6dof (default): full rotation; 4dof: gravity-aligned frames, only yaw and T unknown")
    solve.add_argument("--robust", choices=["huber", "cauchy", "tukey"], help="robust m-estimator against NLOS outliers (consensus initialization, outlier flags)")
    solve.add_argument("--estimate-bias", action="store_true", help="estimate one constant range offset per agent (range = distance + bias)")

    simulate = commands.add_parser("simulate", help="draw a seeded scenario: the measurement CSV that 'solve' reads, plus its ground truth")
    simulate.add_argument("--n", required=True, metavar="N", help="measurements per agent (>= 7)")
    noise = simulate.add_mutually_exclusive_group(required=True)
    noise.add_argument("--snr", metavar="DB", help="the paper's SNR: 20 log10(mean true distance / RMS noise) [dB]; 'inf' for noiseless")
    noise.add_argument("--sigma", metavar="M", help="range noise standard deviation [m] instead of an SNR")
    simulate.add_argument("--seed", default="0", help="random seed (integer, default 0)")
    simulate.add_argument("--agents", default="1", metavar="K", help="GPS-denied agents ranging to the reference (default 1)")
    simulate.add_argument("--kind", default="random_walk", help="trajectory kind: smooth, random_walk, parallel_lines, coplanar, circle, figure_eight (default random_walk)")
    simulate.add_argument("--frame", default="so3", help="local frame: so3 (uniform rotation) or yaw (gravity-aligned); default so3")
    simulate.add_argument("-o", "--output", required=True, metavar="SCENARIO.csv", help="measurement CSV to write; the truth goes to SCENARIO.truth.json beside it")

    sweep = commands.add_parser("sweep", help="Monte Carlo sweep over SNR, N, trajectory kind and method, against the Cramer-Rao bound")
    sweep.add_argument("--snr", required=True, metavar="DB,...", help="SNR levels [dB], e.g. 10,20,30")
    sweep.add_argument("--n", required=True, metavar="N,...", help="measurement counts (>= 7), e.g. 7,10,30")
    sweep.add_argument("--trials", default="200", help="random scenarios per cell (default 200)")
    sweep.add_argument("--seed", default="1", help="root seed (default 1)")
    sweep.add_argument("--kind", default="random_walk", metavar="KIND,...", help="trajectory kinds (default random_walk)")
    sweep.add_argument("--method", default="sdp_lm", metavar="M,...", help="methods: sdp_lm (default; the paper: one SDP rounding + LM), fglocal (SDP + multi-hypothesis search), sdp_gf (the paper's gradient flow), naive_lm")
    sweep.add_argument("--frame", default="so3", help="local frame: so3 or yaw (default so3)")
    sweep.add_argument("--brute-force", default="0", metavar="STARTS", help="random-start LM runs per trial to find the best cost (default 0: off)")
    sweep.add_argument("--out", default="sweep.jsonl", metavar="RESULTS.jsonl", help="results streamed here, one line per trial; rerun to resume (default sweep.jsonl)")
    sweep.add_argument("--json", metavar="OUT", help="write the per-cell summary {\"cells\": [...]} to OUT ('-' for stdout)")
    sweep.add_argument("--markdown", action="store_true", help="print the summary as a Markdown table")
    sweep.add_argument("--workers", default=None, metavar="K", help="local processes (default: every core); 1 runs serially")
    sweep.add_argument("--dask", metavar="ADDRESS", help="run on Dask: a scheduler address (tcp://host:8786) or 'local' for a local cluster")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_plan_parser(commands)
    return parser


def _add_plan_parser(commands) -> None:
    plan = commands.add_parser("plan", help="pre-flight: predicted covariance (CRLB) and observability of planned trajectories")
    plan.add_argument("inputs", nargs="+", metavar="TRAJECTORIES.csv", help="CSV as for solve without the range column (optional sigma column); several files are compared")
    plan.add_argument("--sigma", type=_positive_float, metavar="M", help="range noise standard deviation [m] (required unless the file has a sigma column)")
    plan.add_argument("--model", choices=["6dof", "4dof"], default="6dof", help="pose model to plan for (default 6dof)")
    plan.add_argument("--yaw-deg", type=_finite_float, default=0.0, metavar="DEG", help="assumed yaw of world_R_local [deg] (default 0)")
    plan.add_argument("--pitch-deg", type=_finite_float, default=0.0, metavar="DEG", help="assumed pitch [deg] (6dof only; default 0)")
    plan.add_argument("--roll-deg", type=_finite_float, default=0.0, metavar="DEG", help="assumed roll [deg] (6dof only; default 0)")
    plan.add_argument("--translation", type=_vector3, default=(0.0, 0.0, 0.0), metavar="X,Y,Z", help="assumed world_t_local [m] (default 0,0,0: identity)")
    plan.add_argument("--estimate-bias", action="store_true", help="plan for a jointly estimated range bias")
    plan.add_argument("--json", metavar="OUT", help="write the JSON report (same per-agent shape as solve; '-' for stdout)")
    plan.add_argument("--plot", metavar="OUT.png", help="write predicted 1-sigma ellipsoids along the trajectories")


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return value


def _vector3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} must be three numbers x,y,z [m]")
    return tuple(_finite_float(p) for p in parts)



def _int_option(text: str, option: str, minimum: int, hint: str) -> int:
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise InputError(f"{option} {text!r} is not an integer; {hint}") from None
    if value < minimum:
        raise InputError(f"{option} {value}: {hint}")
    return value


def _float_list(text: str, option: str, hint: str, allow_inf: bool = False) -> list[float]:
    import math

    values = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise InputError(f"{option} {item.strip()!r} is not a number; {hint}") from None
        if math.isnan(value) or (math.isinf(value) and not (allow_inf and value > 0)):
            raise InputError(f"{option} {item.strip()!r} is not a usable value; {hint}")
        values.append(value)
    return values


def _choice_list(text: str, option: str, choices) -> list[str]:
    values = [item.strip() for item in text.split(",") if item.strip()]
    for value in values:
        if value not in choices:
            raise InputError(f"{option} {value!r} is unknown; use one of {', '.join(choices)}")
    if not values:
        raise InputError(f"{option} is empty; use one of {', '.join(choices)}")
    return values


def run_simulate(args: argparse.Namespace) -> int:
    from fglocal.problem import MIN_UNIQUE_MEASUREMENTS
    from fglocal.simulation import FRAME_KINDS, TRAJECTORY_KINDS, simulate, write_scenario

    n = _int_option(args.n, "--n", MIN_UNIQUE_MEASUREMENTS, f"give at least {MIN_UNIQUE_MEASUREMENTS} measurements (fewer do not determine R and T)")
    seed = _int_option(args.seed, "--seed", 0, "give a non-negative integer seed")
    agents = _int_option(args.agents, "--agents", 1, "give at least 1 GPS-denied agent")
    kind = _choice_list(args.kind, "--kind", TRAJECTORY_KINDS)[0]
    frame = _choice_list(args.frame, "--frame", FRAME_KINDS)[0]
    snr = sigma = None
    if args.snr is not None:
        (snr,) = _float_list(args.snr, "--snr", "give the SNR in dB, e.g. --snr 30 (inf for noiseless)", allow_inf=True)
    else:
        (sigma,) = _float_list(args.sigma, "--sigma", "give the noise standard deviation in metres, e.g. --sigma 5")
        if sigma < 0:
            raise InputError(f"--sigma {args.sigma}: give a non-negative standard deviation in metres")
    scenario = simulate(n, snr_db=snr, sigma_m=sigma, seed=seed, agents=agents, kind=kind, frame=frame)
    csv_path, truth_path = write_scenario(args.output, scenario)
    noise = ", ".join(f"{name} sigma {s:.3g} m" for name, s in scenario.sigma_m.items())
    print(f"wrote {csv_path} ({agents} agent(s), {n} ranges each, {kind}, {frame} frame; {noise})")
    print(f"wrote {truth_path}")
    return 0


def run_sweep_command(args: argparse.Namespace) -> int:
    import json
    import os

    from fglocal.simulation import FRAME_KINDS, TRAJECTORY_KINDS
    from fglocal.sweep import METHODS, SweepGrid, format_table, run_sweep, summarize

    snr = _float_list(args.snr, "--snr", "give finite SNR levels in dB, e.g. --snr 10,20,30")
    n = [_int_option(v, "--n", 7, "every measurement count must be >= 7, e.g. --n 7,10,30") for v in args.n.split(",")]
    grid = SweepGrid(
        snr_db=tuple(snr), n=tuple(n),
        trials=_int_option(args.trials, "--trials", 1, "give at least 1 trial per cell"),
        seed=_int_option(args.seed, "--seed", 0, "give a non-negative integer seed"),
        kinds=tuple(_choice_list(args.kind, "--kind", TRAJECTORY_KINDS)),
        methods=tuple(_choice_list(args.method, "--method", tuple(METHODS))),
        frame=_choice_list(args.frame, "--frame", FRAME_KINDS)[0],
        brute_force_starts=_int_option(args.brute_force, "--brute-force", 0, "give 0 (off) or a number of random starts"),
    )
    workers = None if args.workers is None else _int_option(args.workers, "--workers", 1, "give at least 1 worker")
    text_out = sys.stderr if args.json == "-" else sys.stdout
    import time

    start = time.perf_counter()
    try:
        records = run_sweep(grid, args.out, workers=workers, dask=args.dask, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"fglocal: interrupted; the finished trials are kept in {args.out}: rerun the same command to resume", file=sys.stderr)
        return 130
    elapsed = time.perf_counter() - start
    cells = summarize(grid, records)
    print(format_table(cells, markdown=args.markdown), file=text_out)
    print(f"{len(records)} trial(s) in {args.out}; this run took {elapsed:.1f} s on {args.dask and 'dask ' + args.dask or f'{workers or os.cpu_count()} local worker(s)'}", file=text_out)
    if args.json:
        document = json.dumps({"config": grid.config(), "cells": cells}, indent=1)
        emit_json(args.json, document, text_out)
    return 0


def run_solve(args: argparse.Namespace) -> int:
    from fglocal.hypotheses import HypothesisSettings
    from fglocal.initialization import SdpSettings
    from fglocal.problem import StarProblem
    from fglocal.report import format_summary, report_json
    from fglocal.scenario_io import read_measurements_csv
    from fglocal.solver import SolveParams, check_solvable, solve
    from fglocal.network_cli import run_network_solve, wants_network
    from fglocal.scenario_io import detect_csv_format

    csv_format = detect_csv_format(args.input)
    if wants_network(args, csv_format):  # links CSV or a network option: one joint graph
        if _field_params(args, None) is not None or args.no_search:
            raise InputError(f"{args.input}: --model 4dof, --robust, --estimate-bias and --no-search apply to agent-by-agent solves, "
                             "not to networks (a links CSV or --network/--gps-sigma/--ins-sigma/--workers/--dask); drop one of them")
        return run_network_solve(args, csv_format)
    star = read_measurements_csv(args.input)
    if args.sigma is not None:
        star = StarProblem({name: p.with_sigma(args.sigma) for name, p in star.agents.items()}, star.source)
    for problem in star.agents.values():  # fail fast, before any solving
        try:
            if _field_params(args, None) is not None:
                from fglocal.field import check_solvable_field

                check_solvable_field(problem, _field_params(args, None))
            else:
                check_solvable(problem)
        except ProblemError as exc:
            raise ProblemError(f"{star.source}: {exc}") from None
    params = SolveParams(init=args.init, refiner=args.refiner, sdp=SdpSettings(rlt=args.rlt),
                         hypotheses=HypothesisSettings(enabled=not args.no_search))
    field = _field_params(args, params)
    if field is not None:  # --model 4dof / --robust / --estimate-bias: fglocal.field
        from fglocal.field import solve_field

        result = solve_field(star, field)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # solver chatter; anything unclean is in result.warnings
            result = solve(star, params)
    summary = format_summary(result)
    text_out = sys.stderr if args.json == "-" else sys.stdout
    print(f"{star.source}: {len(star)} agent(s)", file=text_out)
    print(summary, file=text_out)
    for name, agent in result.agents.items():
        if agent.status.value != "ok":
            print(f"fglocal: warning: agent {name!r} is {agent.status.value}: {agent.status_reason.split('; ')[0]}", file=sys.stderr)
    if args.json:
        document = report_json(result, star)
        emit_json(args.json, document, text_out)
    if args.plot:
        from fglocal.plotting import plot_flight_3d

        figure = plot_flight_3d(dict(star.agents), dict(result.agents), title=f"{star.source}: reference and recovered positions (1-sigma)")
        save_figure(figure, args.plot, text_out)
    return 0


def _field_params(args: argparse.Namespace, base):
    """FieldParams when a field option is set, else None (the plain solver, unchanged)."""
    model, robust, bias = getattr(args, "model", "6dof"), getattr(args, "robust", None), getattr(args, "estimate_bias", False)
    if model == "6dof" and robust is None and not bias:
        return None
    from fglocal.field import FieldParams
    from fglocal.solver import SolveParams

    return FieldParams(model=model, robust=robust, estimate_bias=bias, base=base or SolveParams())


def run_plan(args: argparse.Namespace) -> int:
    from fglocal.planning import PlanParams, format_plan, plan_files, plan_report_json

    params = PlanParams(sigma_m=args.sigma, model=args.model, yaw_deg=args.yaw_deg, pitch_deg=args.pitch_deg, roll_deg=args.roll_deg,
                        translation_m=tuple(args.translation), estimate_bias=args.estimate_bias)
    plans = plan_files(args.inputs, params)
    text_out = sys.stderr if args.json == "-" else sys.stdout
    print(format_plan(plans), file=text_out)
    if args.json:
        document = plan_report_json(plans, params)
        emit_json(args.json, document, text_out)
    if args.plot:
        from fglocal.planning import plot_plans

        figure = plot_plans(plans)
        save_figure(figure, args.plot, text_out)
    return 0


def emit_json(target: str, document: str, text_out) -> None:
    """Write a JSON document to ``target`` ('-' for stdout) and say where it went."""
    if target == "-":
        sys.stdout.write(document + "\n")
    else:
        _write_text(target, document + "\n")
        print(f"wrote {target}", file=text_out)


def save_figure(figure, path: str, text_out) -> None:
    """Save a matplotlib Figure as ``path`` (folder created), one-line error if it cannot."""
    _prepare_output(path)
    try:
        figure.savefig(path, dpi=120)
    except OSError as exc:
        raise InputError(f"{path}: cannot write the plot ({exc.strerror}); check the folder exists") from None
    print(f"wrote {path}", file=text_out)


def _prepare_output(path: str) -> None:
    """Create the output's folder if needed."""
    from pathlib import Path

    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot create its folder ({exc.strerror})") from None


def _write_text(path: str, text: str) -> None:
    _prepare_output(path)
    try:
        with open(path, "w") as handle:
            handle.write(text)
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror}); check the folder exists") from None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "solve":
            return run_solve(args)
        if args.command == "simulate":
            return run_simulate(args)
        if args.command == "sweep":
            return run_sweep_command(args)
        if args.command == "plan":
            return run_plan(args)
    except FglocalError as exc:
        print(f"fglocal: error: {exc}", file=sys.stderr)
        return 1
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
