"""``fglocal solve``: the measurement CSV (a star, agent by agent) or a links CSV (a network)."""

from __future__ import annotations

import argparse
import sys
import warnings

from fglocal.cli.common import FIGURE_SUFFIXES, check_output_file, emit_json, positive_float, save_figure, text_stream
from fglocal.core.drift_spec import DriftSpec
from fglocal.errors import InputError, ProblemError


def drift_spec(text: str):
    """``--ins-drift SPEC``: a :class:`fglocal.drift.DriftSpec`, or one line naming the bad key and the fix."""
    try:
        return DriftSpec.parse(text)
    except InputError as exc:
        hint = "" if "=" in text else " (give the input CSV before --ins-drift)"
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--ins-drift").strip(" :") + hint) from None


INPUT_HELP = ("measurement CSV: columns t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range, and optionally sigma [m] and the "
              "INS orientation (local_yaw_deg for planar/4dof, or local_qw, local_qx, local_qy, local_qz; only --ins-drift uses it); "
              "or a links CSV (a network)")
EXAMPLES = """examples:
  fglocal solve scenarios/dstg_flight.csv --json report.json --plot flight.png
  fglocal solve scenarios/plaza1.csv --model planar --ins-drift --estimate-bias --estimate-scale --truth scenarios/plaza1_truth.csv
"""


def add_parser(commands) -> None:
    from fglocal.cli import network
    from fglocal.cli.common import workers
    from fglocal.core.drift_spec import SPEC_KEYS
    from fglocal.core.options import Initializer, Refiner, RobustLoss
    from fglocal.models import MODEL_NAMES

    solve = commands.add_parser("solve", help="localize every GPS-denied agent in a measurement CSV (or a links CSV)",
                                epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    solve.add_argument("input", help=INPUT_HELP)
    output = solve.add_argument_group("output")
    output.add_argument("--json", metavar="OUT", help="write the JSON report to OUT ('-' for stdout; the summary then goes to stderr)")
    output.add_argument("--plot", metavar="OUT.png", help="write the figure: 3-D view, top view and altitude (planar: top view) with the 95 %% regions and the alternatives")
    output.add_argument("--truth", metavar="FILE", help="compare with the ground truth: simulate's SCENARIO.truth.json or a *_truth.csv (x, y[, z][, t][, agent]): "
                        "waypoint and pose errors, the pose NEES, the share of true waypoints inside the 95 %% region (summary and 'truth' in the JSON)")
    model = solve.add_argument_group("measurement model")
    model.add_argument("--sigma", type=positive_float, metavar="M", help="range noise standard deviation [m] (overrides the file; default: the file's sigma column, else estimated from the residuals)")
    model.add_argument("--model", choices=MODEL_NAMES, default="6dof", help="6dof (default): full rotation; 4dof: gravity-aligned frames, only yaw and T "
                       "unknown; planar: heights known (z as given in both frames), only yaw, t_x and t_y unknown")
    model.add_argument("--robust", choices=RobustLoss.names(), help="robust m-estimator against NLOS outliers (consensus initialization, outlier flags)")
    model.add_argument("--estimate-bias", action="store_true", help="estimate one constant range offset per agent (range = distance + bias)")
    model.add_argument("--estimate-scale", action="store_true", help="estimate one range scale error per agent (range = (1 + k) distance [+ bias])")
    model.add_argument("--ins-drift", nargs="?", const=DriftSpec(), type=drift_spec, metavar="SPEC",
                       help="the INS drifts: a chain of waypoint variables tied by the INS displacements, seeded by the rigid solve of the first "
                            "solvable window (needs the t column); SPEC = key=value,... with keys " + ", ".join(SPEC_KEYS) + " (docs/field.md)")
    solver = solve.add_argument_group("solver")
    solver.add_argument("--init", choices=Initializer.names(), default="auto", help="initializer (default auto: SDP, linear fallback for N >= 16)")
    solver.add_argument("--refiner", choices=Refiner.names(), default="lm", help="refinement (default lm: gtsam Levenberg-Marquardt)")
    solver.add_argument("--rlt", action="store_true", help="add RLT bounds to the SDP relaxation")
    solver.add_argument("--no-search", action="store_true", help="the paper's single SDP rounding + refinement, without the multi-hypothesis search (only its mirror is checked)")
    solver.add_argument("--no-region", action="store_true", help="skip the likelihood-ratio 95 %% regions (region_95): only the gtsam marginal covariance")
    verdict = solve.add_argument_group("verdict")
    verdict.add_argument("--accuracy", type=positive_float, metavar="M", help="the 95 %% waypoint half-width the mission needs [m]: a solution "
                         "beyond it (at any waypoint, along any world axis) is weak, not ok")
    computation = solve.add_argument_group("computation (every solve)")
    computation.add_argument("--workers", type=workers, metavar="N", help="processes: a star's agents solved N at a time (default 1), "
                             "a network's SDP initializations (default: all cores)")
    computation.add_argument("--dask", metavar="ADDRESS", help="the same on a Dask scheduler at ADDRESS, or 'local' for a local cluster")
    network.add_arguments(solve)
    solve.set_defaults(run=run)


def solve_params(args: argparse.Namespace):
    """The pipeline's parameters from the arguments."""
    from fglocal.initialization.sdp import SdpSettings
    from fglocal.pipeline.params import SolveParams
    from fglocal.pipeline.regions import RegionSettings
    from fglocal.pipeline.search import SearchSettings

    return SolveParams(model=args.model, robust=args.robust, estimate_bias=args.estimate_bias, estimate_scale=args.estimate_scale,
                       ins_drift=args.ins_drift, init=args.init, refiner=args.refiner, sdp=SdpSettings(rlt=args.rlt),
                       search=SearchSettings(enabled=not args.no_search), region=None if args.no_region else RegionSettings(),
                       accuracy_m=args.accuracy)


def run(args: argparse.Namespace) -> int:
    from fglocal.cli import network
    from fglocal.core.problem import StarProblem
    from fglocal.io.csv_files import detect_csv_format, read_measurements_csv, read_text
    from fglocal.io.report import clean, format_summary, report_dict
    from fglocal.localize import check_solvable, solve

    check_output_file(args.json, "--json", allow_stdout=True)
    check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
    text = read_text(args.input)  # read once: the input may be a pipe
    csv_format = detect_csv_format(args.input, text)
    if network.wanted(args, csv_format):  # links CSV or a network option: one joint graph
        network.refuse_agent_only_options(args)
        if args.truth is not None:
            raise InputError(f"{args.input}: --truth compares agent-by-agent solves, not networks; drop --truth (or the network options)")
        return network.run(args, csv_format, text)
    params = solve_params(args)
    star = read_measurements_csv(args.input, text)
    truths = None
    if args.truth is not None:
        from fglocal.io.truth_files import read_truth_file

        truths = read_truth_file(args.truth)
    if args.sigma is not None:
        star = StarProblem({name: p.with_sigma(args.sigma) for name, p in star.agents.items()}, star.source)
    for problem in star.agents.values():  # fail fast, before any solving
        try:
            check_solvable(problem, params)
        except ProblemError as exc:
            raise ProblemError(f"{star.source}: {exc}") from None
    if truths is not None:
        from fglocal.simulation.truth import match_truths

        truths = match_truths(truths, dict(star.agents))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # solver chatter; anything unclean is in the results' warnings
        result = solve(star, params, workers=args.workers or 1, dask=args.dask)
    text_out = text_stream(args.json)
    print(f"{star.source}: {len(star)} agent(s)", file=text_out)
    print(format_summary(result), file=text_out)
    compared = None
    if truths is not None:
        from fglocal.simulation.truth import compare_star

        compared = compare_star(dict(result.agents), truths, dict(star.agents))
        for name, comparison in compared.items():
            print(f"agent {name} {comparison.summary().strip() if comparison else 'truth: not in the truth file'}", file=text_out)
    for name, agent in result.agents.items():
        if agent.status.value != "ok":
            print(f"fglocal: warning: agent {name!r} is {agent.status.value}: {agent.status_reason.split('; ')[0]}", file=sys.stderr)
    if args.json:
        document = report_dict(result, star)
        if compared is not None:
            for name, comparison in compared.items():
                document["agents"][name]["truth"] = None if comparison is None else clean(comparison.as_dict())
        emit_json(args.json, document, text_out)
    if args.plot:
        from fglocal.io.plotting import plot_solve

        drawn = None if truths is None else {name: _positions3(t.world_position_m) for name, t in truths.items() if t.world_position_m is not None}
        figure = plot_solve(dict(star.agents), dict(result.agents), truth=drawn, title=f"{star.source}: reference, recovered positions and their 95 % regions")
        save_figure(figure, args.plot, text_out)
    return 0


def _positions3(positions):
    """(N, 3) true positions for the figure: a truth without heights gets NaN z (not drawn)."""
    import numpy as np

    positions = np.asarray(positions, dtype=float)
    return positions if positions.shape[1] == 3 else np.column_stack([positions, np.full(len(positions), np.nan)])
