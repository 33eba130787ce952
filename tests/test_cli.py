import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fglocal.cli.main import main

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
HEADER = "agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n"


def _agent_rows(rng, name, n):
    from tests.sampling import random_problem

    problem, *_ = random_problem(rng, n)
    return "".join(f"{name},{','.join(repr(float(v)) for v in [*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k]])}\n" for k in range(n))


def test_solve_writes_summary_json_and_plot(tmp_path, capsys):
    out, plot = tmp_path / "report.json", tmp_path / "flight.png"
    assert main(["solve", str(FLIGHT), "--json", str(out), "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "agent uav2" in text and "residual RMS 4.65 m" in text and "estimated from residuals" in text
    report = json.loads(out.read_text())
    agent = report["agents"]["uav2"]
    assert agent["status"] == "ambiguous" and "coplanar" in agent["status_reason"]
    (mirror,) = agent["alternatives"]
    assert set(mirror) >= {"rotation", "translation", "residual_rms_m", "cost", "note"} and mirror["note"].startswith("mirror")
    assert agent["observability"]["nearly_coplanar"] is True and agent["observability"]["fisher_rank"] == 6
    assert np.array(agent["rotation"]).shape == (3, 3) and len(agent["translation"]) == 3
    cov = np.array(agent["covariance"])
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert agent["residual_rms_m"] == pytest.approx(4.65, abs=0.01) and agent["sigma_estimated"] is True
    assert len(agent["waypoints"]) == 11 and agent["waypoints"][0]["t"] == 3.2
    assert len(agent["waypoints"][0]["region_95"]) >= 2 and len(agent["region_95"]["parts"]) == 2  # the mirror is in the region (and branches add ellipsoids)
    assert "95 % region" in text and "not Gaussian: quote region_95" in text
    assert plot.stat().st_size > 10_000


def test_no_region_gives_the_marginal_only(capsys):
    assert main(["solve", str(FLIGHT), "--no-region", "--json", "-"]) == 0
    agent = json.loads(capsys.readouterr().out)["agents"]["uav2"]
    assert agent["region_95"] is None and agent["waypoints"][0]["region_95"] is None and agent["covariance"] is not None
    assert "non_gaussian" not in [f["code"] for f in agent["findings"]]


def test_json_to_stdout_keeps_stdout_pure(capsys):
    assert main(["solve", str(FLIGHT), "--json", "-", "--sigma", "5"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["agents"]["uav2"]["sigma_m"] == 5.0 and report["agents"]["uav2"]["sigma_estimated"] is False
    assert "agent uav2" in captured.err


def test_star_file_with_a_six_measurement_agent_is_flagged(tmp_path, capsys, rng):
    path = tmp_path / "star.csv"
    path.write_text(HEADER + _agent_rows(rng, "a", 12) + _agent_rows(rng, "b", 6))
    assert main(["solve", str(path), "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["agents"]["a"]["status"] == "ok"
    assert report["agents"]["b"]["status"] == "ambiguous" and report["agents"]["b"]["covariance"] is None
    assert "agent 'b' is ambiguous: only 6 measurements" in capsys.readouterr().err


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("", "the file is empty"),
    (HEADER, "header only"),
    ("five\n1\n", "unknown column 'five'"),
    ("ref_x,ref_y\n1,2\n", "missing column 'ref_z'"),
    (b"\x00\x01\x02garbage", "binary data"),
])
def test_bad_input_exits_1_with_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    assert main(["solve", str(path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_too_few_measurements_exit_1_naming_the_agent(tmp_path, capsys, rng):
    path = tmp_path / "few.csv"
    path.write_text(HEADER + _agent_rows(rng, "a", 10) + _agent_rows(rng, "scout", 5))
    assert main(["solve", str(path), "--json", str(tmp_path / "r.json")]) == 1
    err = capsys.readouterr().err
    assert "agent 'scout': 5 measurements" in err and err.count("\n") == 1
    assert not (tmp_path / "r.json").exists()  # no report with made-up numbers


def test_no_search_gives_the_papers_single_rounding(capsys):
    assert main(["solve", str(FLIGHT), "--no-search", "--json", "-"]) == 0
    agent = json.loads(capsys.readouterr().out)["agents"]["uav2"]
    # one start; its mirror refined as the ambiguity check (issue 23): uav2's mirror fits, as the full search finds
    assert agent["search"] == {"starts": 1, "distinct_minima": 2} and len(agent["alternatives"]) == 1 and agent["status"] == "ambiguous"
    assert agent["residual_rms_m"] == pytest.approx(4.65, abs=0.01)


def test_bad_sigma_option_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["solve", str(FLIGHT), "--sigma", "-1"])
    assert info.value.code == 2 and "--sigma" in capsys.readouterr().err


def test_real_subprocess(tmp_path):
    out = tmp_path / "r.json"
    done = subprocess.run([sys.executable, "-m", "fglocal.cli", "solve", str(FLIGHT), "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "yaw/pitch/roll" in done.stdout and json.loads(out.read_text())["agents"]["uav2"]["translation"]
    bad = subprocess.run([sys.executable, "-m", "fglocal.cli", "solve", str(tmp_path / "missing.csv")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.strip().count("\n") == 0 and "no such file" in bad.stderr
