"""A hypothesis fuzz of every command's arguments (issue 23, item 2), with the cases of this round
among the tokens (absurd finite numbers, Dask addresses, output paths under a file or in a missing
folder): exit 0, 1 or 2, never a traceback, and a failed run leaves the file that was there."""

import os
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fglocal.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = str(ROOT / "scenarios" / "dstg_flight.csv")
PLAN = str(ROOT / "scenarios" / "plan_good.csv")
OLD = "a file the user had\n"

BASE = {
    "solve": ["solve", FLIGHT, "--no-search", "--no-region"],
    "track": ["track", FLIGHT, "--no-region"],
    "simulate": ["simulate", "--n", "8", "--snr", "30", "-o", "s.csv"],
    "sweep": ["sweep", "--snr", "30", "--n", "7", "--trials", "1", "--workers", "1", "--no-progress", "--out", "r.jsonl"],
    "plan": ["plan", PLAN, "--sigma", "5", "--region-trials", "0"],
}
PATHS = ["out.json", "old.txt", "plain.txt/out.json", "missing/dir/out.json", "", "-", "."]
NUMBERS = ["1", "0", "-3", "1e300", "-1e300", "1e309", "nan", "x", "True", "250", "160"]
#: Each option with the values a hostile user gives it (paths for outputs, numbers for numbers).
OPTIONS = {
    "solve": {"--json": PATHS, "--plot": ["out.png", "plain.txt/p.png", "p.xyz", "."], "--sigma": NUMBERS,
              "--ins-drift": ["time=1e300", "window=1e300", "heading=1e300", "time=x", "waypoint=1e300", "time=0.1"],
              "--dask": ["not an address", "tcp://host", "", "local:x"], "--gps-sigma": NUMBERS + ["1,2,3"]},
    "track": {"--jsonl": PATHS, "--sigma": NUMBERS},
    "simulate": {"--snr": NUMBERS + ["200", "30,40", "inf"], "--sigma": NUMBERS, "--seed": NUMBERS, "--agents": NUMBERS,
                 "--kind": ["x", "circle"], "-o": PATHS},
    "sweep": {"--snr": NUMBERS + ["200", "10,200"], "--n": NUMBERS + ["7,7"], "--seed": NUMBERS, "--json": PATHS, "--out": PATHS,
              "--dask": ["not an address", "tcp://host", ""], "--brute-force": NUMBERS},
    "plan": {"--json": PATHS, "--plot": ["out.png", "plain.txt/p.png", "."], "--translation": ["1e300,0,0", "0,0,1e309", "1,2", "x,y,z"],
             "--yaw-deg": NUMBERS, "--seed": NUMBERS, "--region-trials": NUMBERS},
}


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzed_arguments_of_every_command_are_one_line_and_keep_old_files(data, tmp_path_factory, capsys):
    folder = tmp_path_factory.mktemp("fuzz")
    os.chdir(folder)
    (folder / "plain.txt").write_text("x")
    (folder / "old.txt").write_text(OLD)
    command = data.draw(st.sampled_from(sorted(BASE)), label="command")
    options = OPTIONS[command]
    pairs = data.draw(st.lists(st.sampled_from(sorted(options)).flatmap(lambda o: st.tuples(st.just(o), st.sampled_from(options[o]))),
                               max_size=3), label="options")
    extra = [token for pair in pairs for token in pair]
    code, err = _run(BASE[command] + extra, capsys)
    assert code in (0, 1, 2) and "Traceback" not in err, err
    if code in (1, 2):
        lines = [line for line in err.splitlines() if line.strip() and not line.startswith("fglocal: warning")]
        assert len(lines) == 1 and lines[0].startswith("fglocal: error:"), err
        assert (folder / "old.txt").read_text() == OLD, "a failed run changed a file"
    assert not [p for p in folder.rglob("*.tmp")], "a temporary file was left behind"
