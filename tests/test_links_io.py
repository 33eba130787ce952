"""The links CSV (one range between two agents per row) and ``fglocal solve`` on it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fglocal import InputError, detect_csv_format, read_links_csv, write_links_csv
from fglocal.cli.main import main
from tests.sampling import random_network

HEADER = "t,a,b,a_x,a_y,a_z,b_x,b_y,b_z,range\n"


def test_round_trip_keeps_every_range(tmp_path, rng):
    problem, _ = random_network(rng, {"A": 8, "B": 4}, {("A", "B"): 9}, sigma_m=0.5)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    again = read_links_csv(path)
    assert detect_csv_format(path) == "links"
    assert again.a == problem.a and again.b == problem.b and again.agents == problem.agents
    for name in ("a_point_m", "b_point_m", "range_m", "sigma_m", "time_s"):
        np.testing.assert_array_equal(getattr(again, name), getattr(problem, name))


def test_reference_name_sigmas_and_either_end(tmp_path):
    path = tmp_path / "links.csv"
    path.write_text("# a comment\nt,a,b,a_x,a_y,a_z,b_x,b_y,b_z,range,sigma,a_sigma,b_sigma\n"
                    "0,gps,u1,100,200,300,1,2,3,50,0.5,2.0,0\n"
                    "1,u1,gps,4,5,6,110,210,310,60,0.5,0.1,3.0\n\n"
                    "2,u1,u2,1,1,1,2,2,2,70,0.5,0.1,0.2\n")
    problem = read_links_csv(path, reference="gps")
    assert problem.a == ("gps", "gps", "u1") and problem.b == ("u1", "u1", "u2")
    np.testing.assert_array_equal(problem.a_point_m[1], [110, 210, 310])  # swapped: the reference is end a
    np.testing.assert_array_equal(problem.a_sigma_m[:, 0], [2.0, 3.0, 0.1])
    np.testing.assert_array_equal(problem.b_sigma_m[:, 0], [0.0, 0.1, 0.2])
    assert problem.models_position_noise


def test_measurement_csv_is_detected_as_such(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n")
    assert detect_csv_format(path) == "measurements"


ROW = "0,ref,A,1,2,3,4,5,6,10\n"


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("", "the file is empty"),
    (HEADER, "header only"),
    ("t,a,b,a_x,a_y,a_z,b_x,b_y,b_z,range,colour\n" + ROW.strip() + ",red\n", "unknown column 'colour'"),
    ("t,a,b,a_x,a_y,a_z,b_x,b_y,range\n0,ref,A,1,2,3,4,5,10\n", "missing column 'b_z'"),
    (HEADER + "0,ref,A,1,2,3,4,5,6\n", "line 2 has 9 cells"),
    (HEADER + "0,ref,A,1,x,3,4,5,6,10\n", "line 2, column 'a_y': 'x' is not a number"),
    (HEADER + "0,ref,A,1,2,3,4,5,nan,10\n", "line 2, column 'b_z': nan is not finite"),
    (HEADER + ROW + "0,ref,A,1,2,3,4,5,6,-2\n", "line 3, column 'range': -2 is not a positive distance"),
    (HEADER + "0,A,A,1,2,3,4,5,6,10\n", "line 2, column 'b': both ends are 'A'"),
    (HEADER + "0,ref,,1,2,3,4,5,6,10\n", "line 2, column 'b' is empty"),
    (HEADER + "0,A,B,1,2,3,4,5,6,10\n", "no row involves the reference 'ref'; name the reference agent with --reference NAME"),
    (HEADER.strip() + ",sigma\n" + ROW.strip() + ",0\n", "line 2, column 'sigma': 0 must be a positive"),
    (HEADER.strip() + ",a_sigma\n" + ROW.strip() + ",-1\n", "line 2, column 'a_sigma': -1 must be >= 0"),
    (b"t,a,b\x00\x01", "binary data"),
])
def test_bad_links_files_stop_with_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    if content not in (None, "") and not isinstance(content, bytes):
        with pytest.raises(InputError, match=str(path).replace("\\", "\\\\")):
            read_links_csv(path)
    assert main(["solve", str(path)] + (["--network"] if content in (None, "") or isinstance(content, bytes) else [])) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err and str(path) in err


def test_solve_links_csv_json_to_stdout(tmp_path, capsys, rng):
    problem, truth = random_network(rng, {"A": 10, "B": 4, "C": 2}, {("B", "A"): 12, ("C", "B"): 3}, sigma_m=0.2)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    assert main(["solve", str(path), "--reference", "ref", "--json", "-"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["network"]["reference"] == "ref" and report["network"]["rounds"] == 2
    a, b, c = (report["agents"][n] for n in "ABC")
    assert a["status"] == "ok" and b["status"] == "ok" and b["network"]["round"] == 1 and set(b["network"]["via"]) == {"ref", "A"}
    for agent, name in ((a, "A"), (b, "B")):
        assert np.linalg.norm(np.array(agent["translation"]) - truth[name][1]) < 10.0
        cov = np.array(agent["covariance"])
        assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)
        assert {"rotation", "residual_rms_m", "sigma_m", "waypoints", "translation_sigma_m", "fisher"} <= set(agent)
    assert c["status"] == "unobservable" and c["rotation"] is None and c["translation"] is None and c["covariance"] is None
    assert "needs 7" in c["status_reason"]
    assert "agent 'C' is unobservable" in captured.err and "round 1 via" in captured.err


def test_solve_with_gps_noise_reports_larger_sigmas(tmp_path, capsys, rng):
    problem, _ = random_network(rng, {"A": 12}, sigma_m=0.5)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    sigmas = []
    for extra in ([], ["--gps-sigma", "3,3,6"]):
        assert main(["solve", str(path), "--json", str(tmp_path / "r.json"), *extra]) == 0
        report = json.loads((tmp_path / "r.json").read_text())
        sigmas.append(np.array(report["agents"]["A"]["translation_sigma_m"]))
        assert report["network"]["position_noise"]["gps"] is bool(extra)
    assert np.all(sigmas[1] > sigmas[0])
    capsys.readouterr()


def test_measurement_csv_as_a_network(tmp_path, capsys):
    from pathlib import Path

    flight = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
    assert main(["solve", str(flight), "--network", "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["agents"]["uav2"]["residual_rms_m"] == pytest.approx(4.65, abs=0.01)
    assert "network of 1 agent(s)" in capsys.readouterr().out


def test_links_subprocess(tmp_path, rng):
    problem, _ = random_network(rng, {"A": 9}, {("A", "B"): 9}, sigma_m=0.3)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    done = subprocess.run([sys.executable, "-m", "fglocal.cli", "solve", str(path), "--json", "-"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["agents"]["B"]["status"] == "ok"


@pytest.mark.parametrize("model", ["4dof", "planar"])
def test_solve_links_csv_with_a_model(tmp_path, capsys, model):
    problem, truth = random_network(np.random.default_rng(21), {"A": 10, "B": 4}, {("A", "B"): 9}, sigma_m=0.5, model=model)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    assert main(["solve", str(path), "--model", model, "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    for name in ("A", "B"):
        agent = report["agents"][name]
        assert agent["status"] == "ok" and agent["model"] == model and len(agent["model_covariance"]["matrix"]) == {"4dof": 4, "planar": 3}[model]
        assert np.linalg.norm(np.array(agent["translation"]) - truth[name][1]) < 10.0
        assert agent["yaw_pitch_roll_deg"][1:] == pytest.approx([0.0, 0.0], abs=1e-9)  # gravity-aligned frames
    capsys.readouterr()


@pytest.mark.parametrize("flag", [["--ins-drift"], ["--no-search"]])
def test_options_a_network_refuses_say_why_in_one_line(tmp_path, capsys, rng, flag):
    problem, _ = random_network(rng, {"A": 9}, sigma_m=0.3)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    assert main(["solve", str(path), *flag]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{flag[0]} does not apply to a network" in err and f"drop {flag[0]}" in err


def test_solve_links_csv_estimates_each_radios_bias_and_scale(tmp_path, capsys):
    radios = {"A": (2.0, 1e-4), "B": (-1.0, 0.0)}
    problem, truth = random_network(np.random.default_rng(4), {"A": 14, "B": 8}, {("A", "B"): 12}, sigma_m=0.05, model="4dof", radios=radios)
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    assert main(["solve", str(path), "--model", "4dof", "--estimate-bias", "--estimate-scale", "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    for name, (bias, scale) in radios.items():
        agent = report["agents"][name]
        assert agent["status"] == "ok" and agent["dof"] == 6
        assert abs(agent["range_bias_m"] - bias) < 4 * agent["range_bias_sigma_m"] and abs(agent["range_scale"] - scale) < 4 * agent["range_scale_sigma"]
    assert any("no region_95" in w for w in report["network"]["warnings"])
    capsys.readouterr()
