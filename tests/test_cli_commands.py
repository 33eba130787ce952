"""The commands' help: options grouped by what they drive, choices listed, one example per command
that parses; plan takes a flown file; --workers drives a star solve; sweep's default is fglocal."""

import argparse
import shlex
from pathlib import Path

import pytest

import fglocal
from fglocal.cli.main import build_parser, main
from fglocal.simulation.scenario import TRAJECTORY_KINDS
from fglocal.simulation.sweep import METHODS, SweepGrid

ROOT = Path(__file__).resolve().parents[1]
NAMES = sorted(next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices)  # the commands as typed


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def _examples(name: str) -> list[list[str]]:
    epilog = _subparser(name).epilog or ""
    lines = [line.split("#")[0].strip() for line in epilog.splitlines()[1:] if line.strip()]
    commands = [shlex.split(line.split("|")[-1].split(">")[0]) for line in lines if "fglocal " in line]  # the shell's pipe and redirect cut off
    return [tokens[1:] for tokens in commands]


@pytest.mark.parametrize("name", NAMES)
def test_every_command_shows_an_example_that_parses(name, capsys):
    examples = _examples(name)
    assert examples and f"fglocal {name}" in _subparser(name).format_help()
    for argv in examples:
        args = build_parser().parse_args(argv)  # every option of the example exists and takes its value
        for path in [getattr(args, "input", None), *getattr(args, "inputs", [])]:
            if path and path != "-" and path.startswith("scenarios/"):
                assert (ROOT / path).exists(), path


def _group_of(parser: argparse.ArgumentParser, option: str) -> str:
    return next(g.title for g in parser._action_groups for a in g._group_actions if option in a.option_strings)


def test_workers_and_dask_are_computation_options_of_every_solve():
    solve = _subparser("solve")
    assert _group_of(solve, "--workers") == _group_of(solve, "--dask") == "computation (every solve)"
    assert _group_of(solve, "--network").startswith("networks")
    assert _group_of(solve, "--truth") == "output" and _group_of(solve, "--model") == "measurement model"


def test_choices_and_optional_columns_are_in_the_help():
    solve_help = _subparser("solve").format_help()
    assert "local_yaw_deg" in solve_help and "local_qw" in solve_help and "sigma" in solve_help
    sweep_help = " ".join(_subparser("sweep").format_help().split())
    assert all(kind in sweep_help for kind in TRAJECTORY_KINDS) and all(method in sweep_help for method in METHODS)
    assert "Default fglocal" in sweep_help


def test_sweeps_default_method_is_fglocals_pipeline():
    args = build_parser().parse_args(["sweep", "--snr", "30", "--n", "7"])
    assert args.method == "fglocal" and SweepGrid(snr_db=(30.0,), n=(7,), trials=1).methods == ("fglocal",)


def test_plan_takes_a_flown_measurement_file_and_says_the_ranges_are_ignored(capsys):
    assert main(["plan", str(ROOT / "scenarios" / "dstg_flight.csv"), "--sigma", "30", "--region-trials", "0"]) == 0
    out = capsys.readouterr().out.splitlines()
    notes = [line for line in out if "ignored" in line]
    assert len(notes) == 1 and "range column(s) are ignored" in notes[0]
    assert any(line.startswith("agent uav2:") for line in out)


def test_workers_on_a_star_solve_the_agents_in_processes_with_the_serial_result():
    star = fglocal.simulate(12, snr_db=40.0, seed=5, agents=2).star
    serial = fglocal.solve(star, fglocal.SolveParams(region=None))
    parallel = fglocal.solve(star, fglocal.SolveParams(region=None), workers=2)
    assert list(parallel.agents) == list(serial.agents)
    for name, agent in serial.agents.items():
        other = parallel.agents[name]
        assert other.status == agent.status and (other.world_t_local == agent.world_t_local).all()
    with pytest.raises(fglocal.InputError, match="workers"):
        fglocal.solve(star, workers=0)
