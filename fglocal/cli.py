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
    solve.add_argument("--model", choices=["6dof", "4dof"], default="6dof", help="6dof (default): full rotation; 4dof: gravity-aligned frames, only yaw and T unknown")
    solve.add_argument("--robust", choices=["huber", "cauchy", "tukey"], help="robust m-estimator against NLOS outliers (consensus initialization, outlier flags)")
    solve.add_argument("--estimate-bias", action="store_true", help="estimate one constant range offset per agent (range = distance + bias)")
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


def run_solve(args: argparse.Namespace) -> int:
    from fglocal.initialization import SdpSettings
    from fglocal.problem import StarProblem
    from fglocal.report import format_summary, report_json
    from fglocal.scenario_io import read_measurements_csv
    from fglocal.solver import SolveParams, check_solvable, solve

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
    params = SolveParams(init=args.init, refiner=args.refiner, sdp=SdpSettings(rlt=args.rlt))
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
        if args.json == "-":
            sys.stdout.write(document + "\n")
        else:
            _write_text(args.json, document + "\n")
            print(f"wrote {args.json}", file=text_out)
    if args.plot:
        from fglocal.planning import plot_plans

        figure = plot_plans(plans)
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
        if args.command == "plan":
            return run_plan(args)
    except FglocalError as exc:
        print(f"fglocal: error: {exc}", file=sys.stderr)
        return 1
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
