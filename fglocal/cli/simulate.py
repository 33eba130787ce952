"""``fglocal simulate``: draw a seeded scenario, the measurement CSV that ``solve`` reads plus its truth."""

from __future__ import annotations

import argparse

from fglocal.cli.common import check_output_file, choice_list, float_list, int_option
from fglocal.errors import InputError
from fglocal.simulation.scenario import MAX_SNR_DB

#: Largest simulated count per agent (a 1e6-range agent is already a memory benchmark).
MAX_SIMULATED_MEASUREMENTS = 1_000_000


EXAMPLES = """examples:
  fglocal simulate --n 30 --snr 30 --agents 2 --seed 1 -o two.csv        # two.csv + two.truth.json
  fglocal solve two.csv --truth two.truth.json --json two.json
"""


def add_parser(commands) -> None:
    from fglocal.simulation.scenario import FRAME_KINDS, TRAJECTORY_KINDS

    simulate = commands.add_parser("simulate", help="draw a seeded scenario: the measurement CSV that 'solve' reads, plus its ground truth",
                                   epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    simulate.add_argument("--n", required=True, metavar="N", help="measurements per agent (>= 7)")
    noise = simulate.add_mutually_exclusive_group(required=True)
    noise.add_argument("--snr", metavar="DB", help="the paper's SNR: 20 log10(mean true distance / RMS noise) [dB]; 'inf' for noiseless")
    noise.add_argument("--sigma", metavar="M", help="range noise standard deviation [m] instead of an SNR")
    simulate.add_argument("--seed", default="0", help="random seed (integer, default 0)")
    simulate.add_argument("--agents", default="1", metavar="K", help="GPS-denied agents ranging to the reference (default 1)")
    simulate.add_argument("--kind", default="random_walk", metavar="KIND", help="trajectory kind, one of " + ", ".join(TRAJECTORY_KINDS) + " (default random_walk)")
    simulate.add_argument("--frame", default="so3", metavar="FRAME", help="local frame, one of " + ", ".join(FRAME_KINDS) + " (so3: uniform rotation; yaw: gravity-aligned); default so3")
    simulate.add_argument("-o", "--output", required=True, metavar="SCENARIO.csv", help="measurement CSV to write; the truth goes to SCENARIO.truth.json beside it")
    simulate.set_defaults(run=run)


def _single(values: list, option: str, text: str):
    if len(values) != 1:
        raise InputError(f"{option} {text}: simulate draws one scenario; give one value (fglocal sweep takes lists)")
    return values[0]


def run(args: argparse.Namespace) -> int:
    from fglocal.core.problem import MIN_UNIQUE_MEASUREMENTS
    from fglocal.simulation.scenario import FRAME_KINDS, TRAJECTORY_KINDS, simulate, truth_path_for, write_scenario

    n = int_option(args.n, "--n", MIN_UNIQUE_MEASUREMENTS,
                   f"give {MIN_UNIQUE_MEASUREMENTS} to {MAX_SIMULATED_MEASUREMENTS} measurements (fewer do not determine R and T)", MAX_SIMULATED_MEASUREMENTS)
    seed = int_option(args.seed, "--seed", 0, "give a non-negative integer seed")
    agents = int_option(args.agents, "--agents", 1, "give 1 to 10000 GPS-denied agents", 10_000)
    kind = _single(choice_list(args.kind, "--kind", TRAJECTORY_KINDS), "--kind", args.kind)
    frame = _single(choice_list(args.frame, "--frame", FRAME_KINDS), "--frame", args.frame)
    check_output_file(args.output, "-o/--output")
    check_output_file(str(truth_path_for(args.output)), "-o/--output's truth file")  # both checked before either is written
    snr = sigma = None
    if args.snr is not None:
        snr = _single(float_list(args.snr, "--snr", f"give the SNR in dB from {-MAX_SNR_DB:g} to {MAX_SNR_DB:g} (a smaller noise is not physical), e.g. --snr 30, or inf for noiseless",
                                 allow_inf=True, maximum=MAX_SNR_DB), "--snr", args.snr)
    else:
        sigma = _single(float_list(args.sigma, "--sigma", "give the noise standard deviation in metres, e.g. --sigma 5", maximum=1e9), "--sigma", args.sigma)
        if sigma < 0:
            raise InputError(f"--sigma {args.sigma}: give a non-negative standard deviation in metres")
    scenario = simulate(n, snr_db=snr, sigma_m=sigma, seed=seed, agents=agents, kind=kind, frame=frame)
    csv_path, truth_path = write_scenario(args.output, scenario)
    noise = ", ".join(f"{name} sigma {s:.3g} m" for name, s in scenario.sigma_m.items())
    print(f"wrote {csv_path} ({agents} agent(s), {n} ranges each, {kind}, {frame} frame; {noise})")
    print(f"wrote {truth_path}")
    return 0
