"""``fglocal plan``: pre-flight predicted covariance (CRLB), verdict and waypoint information."""

from __future__ import annotations

import argparse

from fglocal.cli.common import FIGURE_SUFFIXES, check_output_file, emit_json, finite_float, float_list, int_option, positive_float, save_figure, text_stream, vector3
from fglocal.errors import InputError

EXAMPLES = """examples:
  fglocal plan scenarios/plan_good.csv scenarios/plan_parallel_lines.csv --sigma 5 --plot plans.png
  fglocal plan scenarios/dstg_flight.csv --sigma 30 --model 4dof --translation=-870,610,-70 --json plan.json   # a flown file: ranges ignored
  fglocal plan FLOWN.csv --propose 6 --dt 5 --max-speed 15 --max-climb 5 --reference-plan REF.csv --json next.json   # where to fly next
"""


def add_parser(commands) -> None:
    from fglocal.cli.solve import drift_spec
    from fglocal.core.drift_spec import DriftSpec
    from fglocal.core.options import RobustLoss
    from fglocal.models import MODEL_NAMES

    plan = commands.add_parser("plan", help="pre-flight: predicted covariance (CRLB) and observability of planned trajectories",
                               epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    plan.add_argument("inputs", nargs="+", metavar="TRAJECTORIES.csv",
                      help="CSV with columns t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z[, sigma]; several files are compared. "
                           "A measurement CSV of a flown flight is taken too: its range (and orientation) columns are ignored, with one line saying so")
    prediction = plan.add_argument_group("prediction")
    prediction.add_argument("--sigma", type=positive_float, metavar="M", help="range noise standard deviation [m] (required unless the file has a sigma column)")
    prediction.add_argument("--model", choices=MODEL_NAMES, default="6dof", help="pose model to plan for (default 6dof)")
    prediction.add_argument("--estimate-bias", action="store_true", help="plan for a jointly estimated range bias")
    prediction.add_argument("--estimate-scale", action="store_true", help="plan for a jointly estimated range scale error (range = (1 + k) distance [+ bias])")
    prediction.add_argument("--region-trials", default="20", metavar="K",
                            help="noisy draws solved by the pipeline to predict the 95 %% region's size (default 20; 0: the Gaussian bound only)")
    prediction.add_argument("--seed", default="0", metavar="S", help="seed of those draws (default 0)")
    prediction.add_argument("--robust", choices=RobustLoss.names(), help="the m-estimator the flight's ranges will be solved with: the noisy draws "
                            "are solved by the robust pipeline, and the share of clean ranges it flags is reported")
    prediction.add_argument("--ins-drift", nargs="?", const=DriftSpec(), type=drift_spec, metavar="SPEC",
                            help="plan for a drifting INS solved as a drift chain (SPEC as for 'fglocal solve --ins-drift'; needs the t column): "
                                 "the prediction is the chain's bound, its random walks included")
    prediction.add_argument("--accuracy", type=positive_float, metavar="M", help="the 95 %% waypoint half-width the mission needs [m]: a plan "
                            "predicted beyond it is weak, not ok")
    assumed = plan.add_argument_group("the assumed transform (world_T_local the ranges are predicted with)")
    assumed.add_argument("--yaw-deg", type=finite_float, default=0.0, metavar="DEG", help="assumed yaw of world_R_local [deg] (default 0)")
    assumed.add_argument("--pitch-deg", type=finite_float, default=0.0, metavar="DEG", help="assumed pitch [deg] (6dof only; default 0)")
    assumed.add_argument("--roll-deg", type=finite_float, default=0.0, metavar="DEG", help="assumed roll [deg] (6dof only; default 0)")
    assumed.add_argument("--translation", type=vector3, default=(0.0, 0.0, 0.0), metavar="X,Y,Z", help="assumed world_t_local [m] (default 0,0,0: identity)")
    add_propose_options(plan.add_argument_group("where to fly next (--propose: one flown measurement CSV with its t column)"),
                        "propose the next K waypoints that best resolve the flight's ambiguity or weakness (the flown ranges are solved by "
                        "the pipeline; the assumed transform is not used)")
    output = plan.add_argument_group("output")
    output.add_argument("--json", metavar="OUT", help="write the JSON report (same per-agent shape as solve; '-' for stdout)")
    output.add_argument("--plot", metavar="OUT.png", help="write one panel per file: predicted 95 %% ellipsoids, verdict and reason, most informative waypoints")
    plan.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from fglocal.io.plan_report import format_plan, plan_files, plan_report_json
    from fglocal.planning.plan import PlanParams

    if args.propose is not None:
        return run_propose(args)
    refuse_stray_propose_options(args)
    check_output_file(args.json, "--json", allow_stdout=True)
    check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
    params = PlanParams(sigma_m=args.sigma, model=args.model, yaw_deg=args.yaw_deg, pitch_deg=args.pitch_deg, roll_deg=args.roll_deg,
                        translation_m=tuple(args.translation), estimate_bias=args.estimate_bias, estimate_scale=args.estimate_scale,
                        region_trials=int_option(args.region_trials, "--region-trials", 0, "give 0 (off) to 1000 noisy draws", 1000),
                        seed=int_option(args.seed, "--seed", 0, "give a whole number >= 0, e.g. --seed 0"), accuracy_m=args.accuracy,
                        robust=args.robust, ins_drift=args.ins_drift)
    plans = plan_files(args.inputs, params)
    text_out = text_stream(args.json)
    for plan in plans:
        ignored = next(iter(plan.trajectories.values())).ignored_columns
        if ignored:
            print(f"{plan.source}: a measured file: its {', '.join(ignored)} column(s) are ignored (plan predicts the ranges from the assumed transform)",
                  file=text_out)
    print(format_plan(plans), file=text_out)
    if args.json:
        emit_json(args.json, plan_report_json(plans), text_out)
    if args.plot:
        from fglocal.io.plotting import plot_plans

        save_figure(plot_plans(plans), args.plot, text_out)
    return 0


def _positive(text: str | None, option: str, what: str) -> float | None:
    """A positive number given as ``option``, or None when not given; one line naming the option otherwise."""
    if text is None:
        return None
    values = float_list(text, option, f"give {what}")
    if len(values) != 1 or not values[0] > 0 or values[0] == float("inf"):
        raise InputError(f"{option} {text}: give {what}")
    return values[0]


def add_propose_options(group, what: str) -> None:
    """The options of a proposal (``plan --propose``, ``track --propose``), all parsed by :func:`propose_params`."""
    group.add_argument("--propose", metavar="K", help=what)
    group.add_argument("--dt", metavar="S", help="the waypoints' spacing [s] (with --propose)")
    group.add_argument("--max-speed", metavar="V", help="the mover's largest speed [m/s] (with --propose)")
    group.add_argument("--max-climb", metavar="W", help="its largest vertical speed [m/s] (with --propose; default: the speed only)")
    group.add_argument("--altitude-band", metavar="LO,HI", help="the z the mover must stay within [m] (its own frame's z; with --propose)")
    from fglocal.core.options import ProposeMove

    group.add_argument("--reference-plan", metavar="REF.csv", help="move the agent in its local (INS) frame while the reference follows this plan "
                       "(columns t, ref_x, ref_y, ref_z)")
    group.add_argument("--move", choices=ProposeMove.names(), help="who moves: agent (the default with --reference-plan) or reference (in the "
                       "world frame, the agent continuing its last velocity; no --reference-plan)")


def refuse_stray_propose_options(args: argparse.Namespace) -> None:
    """A proposal's option given without --propose: one line saying so."""
    given = [option for option, value in (("--dt", args.dt), ("--max-speed", args.max_speed), ("--max-climb", args.max_climb),
                                          ("--altitude-band", args.altitude_band), ("--reference-plan", args.reference_plan), ("--move", args.move))
             if value is not None]
    if given:
        raise InputError(f"{given[0]} applies to a proposal only: add --propose K (or drop {given[0]})")


def propose_params(args: argparse.Namespace, model: str, sigma_m: float | None):
    """The :class:`fglocal.planning.propose.ProposeParams` of the command line, every option checked with a one-line error."""
    from fglocal.io.csv_files import read_reference_plan_csv
    from fglocal.models import get_model
    from fglocal.planning.propose import MAX_WAYPOINTS, ProposeParams

    count = int_option(args.propose, "--propose", 1, f"give 1 to {MAX_WAYPOINTS} waypoints, e.g. --propose 6", MAX_WAYPOINTS)
    dt = _positive(args.dt, "--dt", "the waypoints' spacing as a positive number of seconds, e.g. --dt 5")
    speed = _positive(args.max_speed, "--max-speed", "the largest speed as a positive number of m/s, e.g. --max-speed 15")
    if dt is None or speed is None:
        raise InputError(f"--propose needs {'--dt S' if dt is None else '--max-speed V'}: give the waypoints' spacing [s] and the mover's largest speed [m/s]")
    climb = _positive(args.max_climb, "--max-climb", "the largest vertical speed as a positive number of m/s, e.g. --max-climb 5")
    band = None
    if args.altitude_band is not None:
        band = float_list(args.altitude_band, "--altitude-band", "give LO,HI in metres, e.g. --altitude-band 50,300", maximum=1e9)
        if len(band) != 2:
            raise InputError(f"--altitude-band {args.altitude_band}: give two numbers LO,HI in metres, e.g. --altitude-band 50,300")
    if args.reference_plan is None and args.move is None:
        raise InputError("--propose needs who moves: --reference-plan REF.csv (the agent moves in its local frame) or --move reference")
    plan = None if args.reference_plan is None else read_reference_plan_csv(args.reference_plan)
    move = args.move or ("agent" if plan is not None else "reference")
    return ProposeParams(count, dt, speed, climb, None if band is None else (band[0], band[1]), move=move,
                         reference_plan=plan, model=get_model(model), sigma_m=sigma_m)


def run_propose(args: argparse.Namespace) -> int:
    """``fglocal plan FLOWN.csv --propose K ...``: the next waypoints (fglocal.planning.propose)."""
    from fglocal.io.csv_files import read_measurements_csv
    from fglocal.io.plan_report import format_proposals, proposal_report_json
    from fglocal.planning.propose import propose

    if len(args.inputs) != 1:
        raise InputError(f"--propose takes one flown measurement CSV, got {len(args.inputs)} files; run it once per flight")
    check_output_file(args.json, "--json", allow_stdout=True)
    check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
    params = propose_params(args, args.model, args.sigma)
    star = read_measurements_csv(args.inputs[0])
    proposals = propose(star, params)
    text_out = text_stream(args.json)
    print(format_proposals(args.inputs[0], proposals), file=text_out)
    if args.json:
        emit_json(args.json, proposal_report_json(proposals), text_out)
    if args.plot:
        from fglocal.io.plotting import plot_proposal

        save_figure(plot_proposal(dict(star.agents), proposals), args.plot, text_out)
    return 0
