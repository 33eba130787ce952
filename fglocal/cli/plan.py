"""``fglocal plan``: pre-flight predicted covariance (CRLB), verdict and waypoint information."""

from __future__ import annotations

import argparse

from fglocal.cli.common import FIGURE_SUFFIXES, check_output_file, emit_json, finite_float, int_option, positive_float, save_figure, text_stream, vector3

EXAMPLES = """examples:
  fglocal plan scenarios/plan_good.csv scenarios/plan_parallel_lines.csv --sigma 5 --plot plans.png
  fglocal plan scenarios/dstg_flight.csv --sigma 30 --model 4dof --translation=-870,610,-70 --json plan.json   # a flown file: ranges ignored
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
    output = plan.add_argument_group("output")
    output.add_argument("--json", metavar="OUT", help="write the JSON report (same per-agent shape as solve; '-' for stdout)")
    output.add_argument("--plot", metavar="OUT.png", help="write one panel per file: predicted 95 %% ellipsoids, verdict and reason, most informative waypoints")
    plan.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from fglocal.io.plan_report import format_plan, plan_files, plan_report_json
    from fglocal.planning.plan import PlanParams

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
