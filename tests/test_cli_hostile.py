"""The command line under hostile input (issue 15): every bad argument or file is one line on stderr
with a non-zero exit code and no traceback; interrupts stop the workers; fuzzed CSV files and
arguments never raise anything but fglocal's own errors."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fglocal.cli.main import main
from tests.processes import default_sigint

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "scenarios" / "dstg_flight.csv"
HEADER = "t,agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range"


def run_main(argv, capsys):
    """(exit code, stderr) of the in-process CLI; argparse's SystemExit counts as its code."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.err


def assert_one_line(code, err, expected_codes=(1, 2)):
    assert code in expected_codes, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("fglocal: error:"), err


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def flight_rows(limit=11):
    return FLIGHT.read_text().splitlines()[1:1 + limit]


@pytest.mark.parametrize("argv, needle", [
    (["solve", FLIGHT, "--plot", "out.xyz"], "figure format"),
    (["solve", FLIGHT, "--plot", "adir/"], "directory"),
    (["solve", FLIGHT, "--json", ""], "--json is empty"),
    (["solve", FLIGHT, "--sigma", "1e-300"], "not a physical range noise"),
    (["solve", FLIGHT, "--sigma", "nan"], "--sigma"),
    (["solve", ""], "empty"),
    (["simulate", "--n", "10", "--snr", "1e308", "-o", "x.csv"], "--snr"),
    (["simulate", "--n", "10", "--snr", "30,40", "-o", "x.csv"], "one value"),
    (["simulate", "--n", "10000000000", "--snr", "30", "-o", "x.csv"], "--n"),
    (["simulate", "--n", "10", "--snr", "30", "-o", "."], "directory"),
    (["simulate", "--n", "10", "--snr", "30", "-o", ""], "empty"),
    (["sweep", "--snr", "30", "--n", "10", "--trials", "1", "--out", "."], "directory"),
    (["sweep", "--snr", "30,30", "--n", "10", "--trials", "1"], "twice"),
    (["sweep", "--snr", "30", "--n", "10,10", "--trials", "1"], "twice"),
    (["plan", ROOT / "scenarios" / "plan_good.csv", "--sigma", "1e-300"], "not a physical range noise"),
    (["plan", ROOT / "scenarios" / "plan_good.csv", "--sigma", "5", "--plot", "p.txt"], "figure format"),
    (["solve", FLIGHT, "--model", "4dof", "--refiner", "gradient_flow"], "gradient-flow"),
    (["solve", FLIGHT, "--bogus"], "unrecognized"),
    (["solve", FLIGHT, "--ins-drift", "bogus=1"], "unknown key 'bogus'"),
    (["solve", FLIGHT, "--ins-drift", "time=x"], "is not a number"),
    (["solve", FLIGHT, "--ins-drift", "floor=-1"], "must be > 0"),
    (["solve", FLIGHT, "--ins-drift", "time=1,time=2"], "twice"),
    (["solve", "--ins-drift", FLIGHT], "before --ins-drift"),
    (["solve", FLIGHT, "--model", "planar2"], "invalid choice"),
    (["solve", FLIGHT, "--estimate-scale", "--refiner", "gradient_flow"], "gradient-flow"),
    (["solve", FLIGHT, "--no-search", "--network"], "--no-search"),
    (["solve", FLIGHT, "--ins-drift", "--gps-sigma", "1"], "--ins-drift"),
])
def test_bad_arguments_are_one_line(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    code, err = run_main(argv, capsys)
    assert_one_line(code, err)
    assert needle in err


def test_ins_drift_without_times_is_one_line(capsys, tmp_path):
    path = write(tmp_path, "timeless.csv", "agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n" + "\n".join(_agent_first(flight_rows())) + "\n")
    code, err = run_main(["solve", path, "--model", "planar", "--ins-drift"], capsys)
    assert_one_line(code, err, (1,))
    assert "add a 't' column" in err


def _agent_first(rows):
    """The flight's rows with the agent column first: 'uav2,ref_x,...'."""
    return [",".join([r.split(",")[1], *r.split(",")[2:]]) for r in rows]


AGENT_FIRST = "agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range"


@pytest.mark.parametrize("name, text, needle", [
    ("long.csv", HEADER + "\n" + "a" * 200_000 + ",1,2,3,4,5,6,7,8\n", "longer than"),
    ("sep.csv", HEADER + "\n" + flight_rows()[0] + "\u2028" + "\n".join(flight_rows()[1:]) + "\n", "cells but the header has"),
    ("formfeed.csv", HEADER + "\n" + flight_rows()[0] + "\x0c" + "\n".join(flight_rows()[1:]) + "\n", "cells but the header has"),
    ("hash.csv", AGENT_FIRST + "\n" + "\n".join(_agent_first(flight_rows())) + "\n#x," + _agent_first(flight_rows())[0].split(",", 1)[1] + "\n",
     "starts with '#'"),
    ("huge.csv", HEADER + "\n" + flight_rows()[0].rsplit(",", 1)[0] + ",1e20\n" + "\n".join(flight_rows()[1:]) + "\n", "beyond"),
    ("coord.csv", HEADER + "\n" + "3.2,uav2,1e160," + flight_rows()[0].split(",", 3)[3] + "\n" + "\n".join(flight_rows()[1:]) + "\n", "beyond"),
])
def test_bad_files_are_one_line(name, text, needle, capsys, tmp_path):
    path = write(tmp_path, name, text)
    code, err = run_main(["solve", path], capsys)
    assert_one_line(code, err, (1,))
    assert needle in err and str(path) in err


def test_a_vertical_tab_is_whitespace_not_a_row_end(capsys, tmp_path):
    path = write(tmp_path, "vt.csv", HEADER + "\n" + "\n".join(row + "\x0b" for row in flight_rows()) + "\n")
    code, err = run_main(["solve", path], capsys)
    assert code == 0 and "Traceback" not in err


def test_stdin_is_read_once(tmp_path):
    done = subprocess.run([sys.executable, "-m", "fglocal", "solve", "/dev/stdin", "--json", "-"], input=FLIGHT.read_text(),
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert '"uav2"' in done.stdout and "Traceback" not in done.stderr


def test_unobservable_agents_write_every_key_as_null(tmp_path, capsys):
    import json

    lines = [HEADER]
    for k in range(12):  # both flights on parallel straight lines: unobservable
        lines.append(f"{k},a,{100.0 * k},0,300,{80.0 * k},0,20,{np.hypot(20.0 * k - 500, 280.0):.6f}")
    path = write(tmp_path, "lines.csv", "\n".join(lines) + "\n")
    out = tmp_path / "r.json"
    assert main(["solve", str(path), "--json", str(out)]) == 0
    capsys.readouterr()
    agent = json.loads(out.read_text())["agents"]["a"]
    assert agent["status"] == "unobservable"
    ok_keys = set(json.loads(_ok_report(tmp_path, capsys))["agents"]["uav2"])
    assert set(agent) == ok_keys  # the same keys, null where nothing is determined
    assert agent["rotation"] is None and agent["waypoints"] is None and agent["translation_sigma_m"] is None


def _ok_report(tmp_path, capsys):
    out = tmp_path / "ok.json"
    assert main(["solve", str(FLIGHT), "--json", str(out)]) == 0
    capsys.readouterr()
    return out.read_text()


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in state


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the /proc and prctl checks are Linux-only")
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGKILL, -9)])
def test_a_signal_to_sweep_leaves_no_worker_behind(sig, code, tmp_path):
    out = tmp_path / "sweep.jsonl"
    process = subprocess.Popen([sys.executable, "-m", "fglocal", "sweep", "--snr", "20", "--n", "10", "--trials", "600", "--workers", "2",
                                "--method", "fglocal", "--out", str(out), "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, cwd=tmp_path, preexec_fn=default_sigint)
    deadline = time.time() + 120
    while time.time() < deadline and (not out.exists() or len(out.read_text().splitlines()) < 3):
        time.sleep(0.2)  # the workers are up and running trials
    children = _children(process.pid)
    assert len(children) >= 2
    process.send_signal(sig)
    _, err = process.communicate(timeout=60)
    assert process.returncode == code, err
    if sig != signal.SIGKILL:
        assert "Traceback" not in err and ("terminated" if sig == signal.SIGTERM else "interrupted") in err
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(c) for c in children):
        time.sleep(0.2)
    assert not [c for c in children if _alive(c)], "workers outlived the sweep"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_a_worker_whose_parent_is_already_gone_exits_at_once():
    """The pool's initializer: a worker that starts after its parent died (the parent-death signal
    then never comes) must exit instead of waiting for work forever."""
    code = "import sys; from fglocal.core.parallel import die_with_parent; die_with_parent(int(sys.argv[1])); print('alive')"
    alive = subprocess.run([sys.executable, "-c", code, str(os.getpid())], capture_output=True, text=True, timeout=60)
    orphan = subprocess.run([sys.executable, "-c", code, str(os.getpid() + 1)], capture_output=True, text=True, timeout=60)
    assert (alive.returncode, alive.stdout.strip()) == (0, "alive")
    assert (orphan.returncode, orphan.stdout) == (1, "")


# --- fuzzing ---------------------------------------------------------------------------------------

cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10**30, 10**30).map(str),
                  st.text(max_size=8), st.sampled_from(["", " ", "nan", "inf", "-1", "0", "1e400", '"', "#", "uav2"]))
rows = st.lists(st.lists(cells, min_size=0, max_size=11).map(",".join), min_size=0, max_size=14)
headers = st.one_of(st.just(HEADER), st.just(HEADER + ",sigma"), st.lists(st.sampled_from(HEADER.split(",") + ["sigma", "bogus", "range"]),
                                                                          max_size=11).map(",".join))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(header=headers, body=rows, newline=st.sampled_from(["\n", "\r\n", "\x0c", "\u2028"]))
def test_fuzzed_measurement_files_never_raise(header, body, newline, tmp_path_factory, capsys):
    path = tmp_path_factory.mktemp("fuzz") / "m.csv"
    path.write_text(newline.join([header, *body]) + "\n", encoding="utf-8")
    code, err = run_main(["solve", path, "--no-search"], capsys)
    assert code in (0, 1) and "Traceback" not in err
    if code == 1:
        assert_one_line(code, err, (1,))


link_header = st.sampled_from(["t,a,b,a_x,a_y,a_z,b_x,b_y,b_z,range", "a,b,a_x,a_y,a_z,b_x,b_y,b_z,range,sigma,a_sigma,b_sigma",
                               "a,b,a_x,a_y,a_z,b_x,b_y,b_z"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(header=link_header, body=st.lists(st.lists(cells, min_size=0, max_size=12).map(",".join), max_size=10))
def test_fuzzed_links_files_never_raise(header, body, tmp_path_factory, capsys):
    path = tmp_path_factory.mktemp("fuzz") / "l.csv"
    path.write_text("\n".join([header, *body]) + "\n", encoding="utf-8")
    code, err = run_main(["solve", path, "--reference", "ref"], capsys)
    assert code in (0, 1) and "Traceback" not in err
    if code == 1:
        assert_one_line(code, err, (1,))


tokens = st.sampled_from(["--sigma", "--json", "--plot", "--model", "--robust", "--estimate-bias", "--estimate-scale", "--ins-drift", "planar",
                          "time=0.1", "window=1", "--no-search", "--init", "--refiner",
                          "--rlt", "--reference", "--gps-sigma", "--n", "--snr", "-o", "--seed", "--agents", "--kind", "--frame",
                          "--yaw-deg", "--translation", "1", "-3", "0", "1e309", "nan", "x", "4dof", "6dof", "tukey", "lm", "out.png",
                          "out.json", "", "-", ",", "1,2,3", "30,40"])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(command=st.sampled_from(["solve", "simulate", "plan"]), extra=st.lists(tokens, max_size=6))
def test_fuzzed_arguments_never_raise(command, extra, tmp_path_factory, capsys):
    os.chdir(tmp_path_factory.mktemp("args"))
    base = {"solve": [command, str(FLIGHT), "--no-search"], "simulate": [command, "--n", "8", "--snr", "30", "-o", "s.csv"],
            "plan": [command, str(ROOT / "scenarios" / "plan_good.csv"), "--sigma", "5"]}[command]
    code, err = run_main(base + extra, capsys)
    assert code in (0, 1, 2) and "Traceback" not in err
    if code in (1, 2):
        assert_one_line(code, err)
