"""``fglocal track``: a file and a pipe, one JSON line per range, the final batch solve, one-line errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fglocal
from fglocal.cli.main import main
from tests.tolerances import FINAL_ROTATION_RAD

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
KEYS = {"row", "t", "agent", "n", "status", "rotation", "translation", "covariance", "update_ms", "full_solve", "trigger"}


def _records(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_track_a_file_writes_one_line_per_range_and_the_final_solve(tmp_path, capsys):
    out = tmp_path / "steps.jsonl"
    assert main(["track", str(FLIGHT), "--jsonl", str(out)]) == 0
    records = _records(out.read_text())
    flight = fglocal.read_measurements_csv(FLIGHT).agents["uav2"]
    assert len(records) == flight.num_measurements + 1
    assert all(KEYS <= set(r) for r in records)
    assert [r["row"] for r in records[:-1]] == list(range(flight.num_measurements))
    assert records[0]["status"] == "buffering" and records[0]["rotation"] is None and records[0]["buffering"]
    reasons = [r["status_reason"] for r in records[:-1]]
    assert all(a != b for a, b in zip(reasons, reasons[1:]))  # every row its own reason, not the previous row's
    final = records[-1]
    assert final["trigger"] == "final" and final["final"] and final["status"] == "ambiguous"
    assert final["row"] == records[-2]["row"] and final["t"] == records[-2]["t"] == flight.time_s[-1]
    assert not any(r["final"] for r in records[:-1])
    batch = fglocal.solve_agent(flight)
    angle = fglocal.core.so3.geodesic_angle_rad(np.array(final["rotation"]), batch.world_R_local)
    assert angle <= FINAL_ROTATION_RAD
    assert "final uav2: ambiguous" in capsys.readouterr().out


def test_the_final_line_carries_the_batch_report_and_steps_their_calibration(tmp_path):
    """The final line holds the batch solve's report in solve --json's per-agent shape (its 95 %
    region per waypoint among it), and with --estimate-bias / --estimate-scale every step with a
    pose reports the range calibration at its estimate (None without them)."""
    csv = tmp_path / "biased.csv"
    assert main(["simulate", "--n", "14", "--snr", "60", "--frame", "yaw", "--seed", "4", "-o", str(csv)]) == 0
    star = fglocal.read_measurements_csv(csv)
    problem = star.agents["uav2"]
    biased = fglocal.RangeProblem(problem.ref_position_m, problem.local_position_m, 1.01 * problem.range_m + 3.0, problem.sigma_m, problem.time_s, "uav2")
    fglocal.write_measurements_csv(csv, fglocal.StarProblem({"uav2": biased}))
    out = tmp_path / "steps.jsonl"
    assert main(["track", str(csv), "--model", "4dof", "--estimate-bias", "--estimate-scale", "--jsonl", str(out)]) == 0
    records = _records(out.read_text())
    final = records[-1]
    report = final["report"]
    assert report["status"] == final["status"] and report["region_95"] is not None
    assert len(report["waypoints"]) == biased.num_measurements and all(w["region_95"] is not None for w in report["waypoints"])
    assert final["range_bias_m"] == pytest.approx(report["range_bias_m"]) and final["range_scale"] == pytest.approx(report["range_scale"])
    # the truth (b = 3 m, k = 0.01) within 5 of their 1-sigma (b and k trade off over ranges of similar length)
    assert abs(final["range_bias_m"] - 3.0) <= 5 * report["range_bias_sigma_m"] and abs(final["range_scale"] - 0.01) <= 5 * report["range_scale_sigma"]
    posed = [r for r in records[:-1] if r["rotation"] is not None]
    assert posed and all(r["range_bias_m"] is not None and r["range_scale"] is not None for r in posed)
    assert all(r["range_bias_m"] is None for r in records[:-1] if r["rotation"] is None)
    plain = tmp_path / "plain.jsonl"
    assert main(["track", str(FLIGHT), "--no-region", "--jsonl", str(plain)]) == 0
    assert all(r["range_bias_m"] is None and r["range_scale"] is None for r in _records(plain.read_text()))


def test_track_reads_a_pipe_and_writes_to_stdout():
    text = FLIGHT.read_text()
    done = subprocess.run([sys.executable, "-m", "fglocal.cli", "track", "-", "--jsonl", "-"], input=text, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    records = _records(done.stdout)  # stdout holds only JSON lines; progress went to stderr
    assert len(records) == len(text.strip().splitlines())  # rows + the final line (the header is not a row)
    assert records[-1]["trigger"] == "final" and "row 10 uav2" in done.stderr


@pytest.mark.parametrize("rows, message", [
    ("t,agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n1,a,0,0,0,1,1,1,5\n2,a,0,0,0,1,1,1,-5\n", "line 3, column 'range'"),
    ("t,agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n2,a,0,0,0,1,1,1,5\n1,a,0,0,0,1,1,1,5\n", "time order"),
    ("t,agent,ref_x,ref_y,ref_z,local_x,local_y,range\n", "missing column 'local_z'"),
    ("t,agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n1,a,0,0,0,1,1,1\n", "short row"),
    ("", "empty"),
])
def test_bad_rows_stop_with_one_line(tmp_path, capsys, rows, message):
    path = tmp_path / "bad.csv"
    path.write_text(rows)
    assert main(["track", str(path), "--jsonl", str(tmp_path / "out.jsonl")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("fglocal: error:")


def test_missing_file_is_one_line(tmp_path, capsys):
    assert main(["track", str(tmp_path / "missing.csv")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_a_closed_pipe_exits_with_one_line(tmp_path):
    long = tmp_path / "long.csv"  # long enough that the tracker is still writing when the reader goes
    fglocal.write_measurements_csv(long, fglocal.simulate(150, snr_db=40.0, seed=1).star)
    script = f"import sys; sys.stdout.write(open({str(long)!r}).read())"
    producer = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE)
    tracker = subprocess.Popen([sys.executable, "-m", "fglocal.cli", "track", "-", "--jsonl", "-"], stdin=producer.stdout,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    producer.stdout.close()
    tracker.stdout.readline()
    tracker.stdout.close()  # the reader goes away after one line
    err = tracker.stderr.read().decode()
    assert tracker.wait(timeout=180) == 1
    assert "broken pipe" in err and "Traceback" not in err


def test_track_takes_robust_and_its_final_line_flags_the_nlos_ranges(tmp_path):
    """track --robust: the final line's report is the robust batch solve's, its outliers the NLOS rows."""
    problem = fglocal.simulate(32, sigma_m=1.0, seed=3).problem()
    ranges = problem.range_m.copy()
    nlos = np.arange(5, 32, 9)
    ranges[nlos] += 80.0
    csv = tmp_path / "nlos.csv"
    fglocal.write_measurements_csv(csv, fglocal.StarProblem({"uav2": fglocal.RangeProblem(problem.ref_position_m, problem.local_position_m, ranges,
                                                                                         problem.sigma_m, problem.time_s, "uav2")}))
    out = tmp_path / "steps.jsonl"
    assert main(["track", str(csv), "--robust", "huber", "--no-region", "--jsonl", str(out)]) == 0
    report = _records(out.read_text())[-1]["report"]
    assert report["status"] == "ok" and report["robust"]["estimator"] == "huber"
    assert set(nlos.tolist()) <= {k for k, flag in enumerate(report["outliers"]) if flag}
