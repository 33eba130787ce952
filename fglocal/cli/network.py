"""The ``fglocal solve`` options and path for networks (a links CSV, or a star with --network): the
arguments become a :class:`fglocal.network.problem.NetworkProblem` and
:class:`fglocal.network.solver.NetworkParams`, the library solves, the report module writes.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from fglocal.cli.common import emit_json, per_axis_sigma, text_stream


def add_arguments(solve: argparse.ArgumentParser) -> None:
    """The network options of ``fglocal solve``."""
    group = solve.add_argument_group("networks (a links CSV, columns t, a, b, a_x, a_y, a_z, b_x, b_y, b_z, range[, sigma, a_sigma, b_sigma])")
    group.add_argument("--reference", metavar="NAME", default="ref", help="the reference (GPS) agent's name in a links CSV (default: ref)")
    group.add_argument("--network", action="store_true", help="solve a measurement CSV as one network (one joint graph) instead of agent by agent")
    group.add_argument("--gps-sigma", type=per_axis_sigma, metavar="M[,M,M]", help="model each reference position as a variable with this GPS 1-sigma per axis [m]")
    group.add_argument("--ins-sigma", type=per_axis_sigma, metavar="M[,M,M]", help="model each INS point as a variable with this 1-sigma per axis [m]")


def wanted(args: argparse.Namespace, csv_format: str) -> bool:
    """True when the input is a links CSV or a network option was given."""
    from fglocal.io.csv_files import LINKS_FORMAT

    return csv_format == LINKS_FORMAT or args.network or args.gps_sigma is not None or args.ins_sigma is not None


#: The agent-by-agent options a network still refuses, each with why (one line each).
AGENT_ONLY_OPTIONS = {
    "ins_drift": ("--ins-drift", "the joint graph holds one rigid frame per agent; a drifting INS is a chain of frames per agent (fglocal.drift), "
                  "which the joint graph does not hold"),
    "no_search": ("--no-search", "each agent's initialization searches for the global minimum so that the agents placed through it build on "
                  "the right branch (an ambiguous one is carried on as ambiguous); without the search that carry-over is unfounded"),
}


def refuse_agent_only_options(args: argparse.Namespace) -> None:
    """InputError naming the first agent-by-agent option given to a network, and why a network refuses it."""
    from fglocal.errors import InputError

    for attribute, (flag, reason) in AGENT_ONLY_OPTIONS.items():
        value = getattr(args, attribute)
        if value is not None and value is not False:
            raise InputError(f"{args.input}: {flag} does not apply to a network (a links CSV or --network/--gps-sigma/--ins-sigma): {reason}; drop {flag}")


def run(args: argparse.Namespace, csv_format: str, text: str) -> int:
    from fglocal.core.parallel import check_dask_address
    from fglocal.errors import InputError
    from fglocal.initialization.sdp import SdpSettings
    from fglocal.io.csv_files import LINKS_FORMAT, read_links_csv, read_measurements_csv
    from fglocal.io.network_report import format_network_summary, network_report_dict
    from fglocal.network.problem import NetworkProblem
    from fglocal.network.solver import NetworkParams, solve_network
    from fglocal.pipeline.regions import RegionSettings

    if args.plot:
        raise InputError("--plot is not available for networks yet; drop --plot (the JSON report has every waypoint)")
    if args.init != "auto" or args.refiner != "lm":
        raise InputError("networks use the SDP initializer and the joint gtsam LM; drop --init / --refiner")
    if csv_format == LINKS_FORMAT:
        problem = read_links_csv(args.input, args.reference, text)
    else:
        problem = NetworkProblem.from_star(read_measurements_csv(args.input, text), args.reference)
    if args.sigma is not None:
        problem = problem.with_sigma(args.sigma)
    if args.gps_sigma is not None or args.ins_sigma is not None:
        problem = problem.with_position_noise(args.gps_sigma, args.ins_sigma)
    if args.dask is not None:
        check_dask_address(args.dask)  # before reading or solving anything
    params = NetworkParams(workers=args.workers, dask=args.dask, sdp=SdpSettings(rlt=args.rlt), accuracy_m=args.accuracy,
                           region=None if args.no_region else RegionSettings(), model=args.model, estimate_bias=args.estimate_bias,
                           estimate_scale=args.estimate_scale, robust=args.robust)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # solver chatter; anything unclean is in the result's warnings
        result = solve_network(problem, params)
    text_out = text_stream(args.json)
    print(f"{problem.source}: network of {len(problem.agents)} agent(s), {problem.num_ranges} ranges", file=text_out)
    print(format_network_summary(result), file=text_out)
    for name, agent in result.agents.items():
        if agent.status.value != "ok":
            print(f"fglocal: warning: agent {name!r} is {agent.status.value}: {agent.status_reason}", file=sys.stderr)
    if args.json:
        emit_json(args.json, network_report_dict(result, problem), text_out)
    return 0
