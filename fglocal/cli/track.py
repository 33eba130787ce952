"""``fglocal track``: ranges one at a time from a measurement CSV or a pipe, one JSON line per range.

A thin layer over :class:`fglocal.RangeTracker`: rows are read as they arrive
(:func:`fglocal.io.csv_stream.iter_measurement_rows`, the same checks as ``fglocal solve``), each is
added, and its step is written (and flushed) at once; after the last row every agent's final batch
solve is written with ``"final": true`` (``"trigger": "final"``, the row index and time of the
agent's last range). ``--jsonl OUT`` streams into a temporary file beside OUT
(:mod:`fglocal.io.atomic`) that replaces OUT when the run completes: a failed or interrupted run
leaves OUT as it was; ``--jsonl -`` streams to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from fglocal.cli.common import check_output_file, positive_float
from fglocal.io.atomic import AtomicFile

EXAMPLES = """examples:
  fglocal track scenarios/dstg_flight.csv --jsonl steps.jsonl
  cat scenarios/dstg_flight.csv | fglocal track - --jsonl - > steps.jsonl    # progress on stderr
  fglocal track FLOWN.csv --jsonl steps.jsonl --propose 6 --dt 5 --max-speed 15 --move reference   # where to fly next, on ambiguous or weak steps
"""


def add_parser(commands) -> None:
    from fglocal.core.options import RobustLoss
    from fglocal.models import MODEL_NAMES

    track = commands.add_parser("track", help="follow a flight range by range (a CSV or '-' for standard input), one JSON line per range",
                                epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    track.add_argument("input", help="measurement CSV (as for 'fglocal solve': t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range[, sigma]), "
                       "rows in time order, or '-' for standard input")
    output = track.add_argument_group("output")
    output.add_argument("--jsonl", metavar="OUT", help="write one JSON line per range to OUT ('-' for stdout; the progress lines then go to stderr)")
    model = track.add_argument_group("measurement model")
    model.add_argument("--sigma", type=positive_float, metavar="M", help="range noise standard deviation [m] for rows without a sigma column "
                       "(default: the file's sigma column, else estimated from the residuals)")
    model.add_argument("--model", choices=MODEL_NAMES, default="6dof", help="pose model (as for 'fglocal solve')")
    model.add_argument("--robust", choices=RobustLoss.names(), help="robust m-estimator against NLOS outliers in the full solves (as for 'fglocal solve'); "
                       "the cheap updates leave the flagged ranges out")
    model.add_argument("--estimate-bias", action="store_true", help="estimate one constant range offset per agent")
    model.add_argument("--estimate-scale", action="store_true", help="estimate one range scale error per agent")
    model.add_argument("--ins-drift", nargs="?", const="", metavar="SPEC", help="refused, with the reason: the tracker holds one rigid frame; "
                       "solve a drifting INS with 'fglocal solve --ins-drift'")
    from fglocal.cli.plan import add_propose_options

    add_propose_options(track.add_argument_group("where to fly next (--propose: on the full-solve steps that are ambiguous or weak)"),
                        "carry a proposal of the next K waypoints (as 'fglocal plan --propose') on every full-solve step whose status is "
                        "ambiguous or weak; the cheap steps are not touched")
    solver = track.add_argument_group("solver")
    solver.add_argument("--no-region", action="store_true", help="no likelihood-ratio region in the final solve")
    verdict = track.add_argument_group("verdict")
    verdict.add_argument("--accuracy", type=positive_float, metavar="M", help="the 95 %% waypoint half-width the mission needs [m]: a step "
                         "beyond it is weak, not ok")
    track.set_defaults(run=run)


def _lines(path: str):
    """The input's lines as bytes, as they arrive (standard input for '-'), each read with a bound
    (:func:`fglocal.io.csv_stream.bounded_lines`)."""
    from fglocal.io.csv_stream import bounded_lines

    if path == "-":
        yield from bounded_lines(sys.stdin.buffer, "stdin")
        return
    from fglocal.io.csv_files import read_text

    try:
        handle = open(path, "rb")
    except OSError:
        read_text(path)  # the solver's one-line message for a missing file, a directory, permissions
        raise
    with handle:
        yield from bounded_lines(handle, path)


def run(args: argparse.Namespace) -> int:
    from fglocal.errors import InputError
    from fglocal.io.csv_stream import iter_measurement_rows
    from fglocal.io.report import agent_report, clean
    from fglocal.online.tracker import RangeTracker
    from fglocal.pipeline.params import SolveParams
    from fglocal.pipeline.regions import RegionSettings

    if args.ins_drift is not None:
        raise InputError("--ins-drift: a drifting INS adds a pose variable with every waypoint, so each range changes the unknowns "
                             "that the tracker's O(1) update holds fixed (one rigid frame and its calibration); solve the ranges so far with 'fglocal solve FILE --ins-drift'")
    check_output_file(args.jsonl, "--jsonl", allow_stdout=True)
    from fglocal.cli.plan import propose_params, refuse_stray_propose_options

    if args.propose is None:
        refuse_stray_propose_options(args)
    proposing = None if args.propose is None else propose_params(args, args.model, args.sigma)
    params = SolveParams(model=args.model, robust=args.robust, estimate_bias=args.estimate_bias, estimate_scale=args.estimate_scale,
                         region=None if args.no_region else RegionSettings(), accuracy_m=args.accuracy)
    tracker = RangeTracker(sigma_m=args.sigma, params=params)
    progress = sys.stderr if args.jsonl == "-" else sys.stdout
    out = sys.stdout if args.jsonl == "-" else (None if args.jsonl is None else AtomicFile(args.jsonl))
    source = "stdin" if args.input == "-" else args.input
    try:
        for record in iter_measurement_rows(source, _lines(args.input)):
            try:
                step = tracker.add(record.ref_position_m, record.local_position_m, record.range_m, t=record.t, sigma_m=record.sigma_m, agent=record.agent)
            except InputError as exc:
                raise InputError(f"{source}: line {record.line}: {exc}") from None
            extra = _proposal(tracker, step, proposing)
            _emit(out, step.as_dict() | extra)
            print(f"row {step.row} {step.agent} n={step.num_measurements} {step.status.value}"
                  + (f" full solve ({step.trigger})" if step.full_solve else f" {step.trigger}") + f" {1e3 * step.update_s:.1f} ms"
                  + ("" if "proposal" not in extra else _proposal_line(extra)), file=progress, flush=True)
        for name in tracker.agents:
            final = tracker.final_step(name)
            if final is not None:
                assert final.result is not None  # the batch solve
                # the batch solve's whole report (solve --json's per-agent shape: region_95, waypoints, calibration, findings)
                _emit(out, final.as_dict() | {"report": clean(agent_report(final.result, tracker.problem(name).time_s))} | _proposal(tracker, final, proposing))
                print(f"final {name}: {final.status.value} (batch solve of {final.num_measurements} ranges, last row {final.row})",
                      file=progress, flush=True)
        if isinstance(out, AtomicFile):
            out.commit()  # OUT is replaced only now, complete
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout at exit
        print("fglocal: output closed (broken pipe); stopped", file=sys.stderr)
        return 1
    finally:
        if isinstance(out, AtomicFile):
            out.discard()  # a failed or interrupted run leaves OUT as it was
    return 0


def _emit(out, record: dict) -> None:
    if out is not None:
        out.write(json.dumps(record, allow_nan=False) + "\n")
        out.flush()


def _proposal(tracker, step, params) -> dict:
    """{"proposal": ...} (the JSON contract's per-agent entry's proposal) on a full-solve step whose
    status is ambiguous or weak when proposals are asked for; {"proposal_error": why} when none can
    be made there (no pose, the reference plan not covering the window); else {}. Cheap steps are
    never touched."""
    from fglocal.errors import InputError, ProblemError
    from fglocal.io.report import clean
    from fglocal.pipeline.result import Status
    from fglocal.planning.propose import propose

    if params is None or not step.full_solve or step.result is None or step.status not in (Status.AMBIGUOUS, Status.WEAK):
        return {}
    try:
        proposal = propose(tracker.problem(step.agent), params, result_now=step.result)
    except (InputError, ProblemError) as exc:
        return {"proposal_error": str(exc)}
    return {"proposal": clean(proposal.as_dict()["proposal"])}


def _proposal_line(extra: dict) -> str:
    predicted = extra["proposal"]["predicted"]
    return f"; proposal ({extra['proposal']['frame']} frame): predicted {predicted['status']}, p_ok {predicted['p_ok']:.2f} ({extra['proposal']['seconds']:.2f} s)"
