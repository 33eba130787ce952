"""Ctrl-C and SIGTERM (issue 23, item 4): every command that starts workers exits 130 / 143 with
one line on stderr (Dask's shutdown included: no log lines, no ``AssertionError: Status.init``
from its atexit hook) and leaves no child process behind. ``sweep --workers`` is tested in
test_cli_hostile.py."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import fglocal
from fglocal.io.csv_files import write_measurements_csv
from tests.processes import default_sigint

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the /proc checks are Linux-only")

SWEEP = ["sweep", "--snr", "20", "--n", "10", "--trials", "600", "--method", "fglocal", "--workers", "2", "--no-progress"]


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        found += kids
        todo += kids
    return found


def _alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


@pytest.fixture(scope="module")
def star(tmp_path_factory):
    """A star big enough that its network initialization is still running when signalled."""
    path = tmp_path_factory.mktemp("star") / "star.csv"
    write_measurements_csv(path, fglocal.simulate(12, snr_db=30, seed=1, agents=400).star)
    return path


@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
@pytest.mark.parametrize("command", ["sweep --dask local", "solve --network --workers 2", "solve --network --dask local"])
def test_a_signal_is_one_line_and_leaves_no_child(command, sig, code, word, star, tmp_path):
    if command.startswith("sweep"):
        argv = SWEEP + ["--dask", "local", "--out", str(tmp_path / "sweep.jsonl")]
    else:
        argv = ["solve", str(star), *command.split()[1:], "--json", str(tmp_path / "out.json")]
    process = subprocess.Popen([sys.executable, "-m", "fglocal", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=tmp_path, preexec_fn=default_sigint)
    deadline = time.time() + 180
    while time.time() < deadline and len(_children(process.pid)) < 2:
        time.sleep(0.2)  # the workers are starting
    time.sleep(1.0)
    workers = _descendants(process.pid)
    assert len(workers) >= 2 and process.poll() is None, process.communicate()[1]
    process.send_signal(sig)
    _, err = process.communicate(timeout=90)
    assert process.returncode == code, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and word in lines[0] and lines[0].startswith("fglocal:"), err
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    assert not [p for p in workers if _alive(p)], "workers outlived the command"
    assert not (tmp_path / "out.json").exists()
