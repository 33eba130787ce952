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
    return parser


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
        return run_network_solve(args, csv_format)
    star = read_measurements_csv(args.input)
    if args.sigma is not None:
        star = StarProblem({name: p.with_sigma(args.sigma) for name, p in star.agents.items()}, star.source)
    for problem in star.agents.values():  # fail fast, before any solving
        try:
            check_solvable(problem)
        except ProblemError as exc:
            raise ProblemError(f"{star.source}: {exc}") from None
    params = SolveParams(init=args.init, refiner=args.refiner, sdp=SdpSettings(rlt=args.rlt),
                         hypotheses=HypothesisSettings(enabled=not args.no_search))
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
        if args.json == "-":
            sys.stdout.write(document + "\n")
        else:
            _write_text(args.json, document + "\n")
            print(f"wrote {args.json}", file=text_out)
    if args.plot:
        from fglocal.plotting import plot_flight_3d

        figure = plot_flight_3d(dict(star.agents), dict(result.agents), title=f"{star.source}: reference and recovered positions (1-sigma)")
        _prepare_output(args.plot)
        try:
            figure.savefig(args.plot, dpi=120)
        except OSError as exc:
            raise InputError(f"{args.plot}: cannot write the plot ({exc.strerror}); check the folder exists") from None
        print(f"wrote {args.plot}", file=text_out)
    return 0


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
    except FglocalError as exc:
        print(f"fglocal: error: {exc}", file=sys.stderr)
        return 1
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
