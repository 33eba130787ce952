"""Where to fly next (``fglocal.propose``, ``fglocal plan --propose``): limits, determinism, the
JSON contract, one-line errors, the criterion on seeded mirror flights, and the measurement layer."""

import functools
import json

import numpy as np
import pytest

from fglocal import StarProblem, write_measurements_csv
from fglocal.cli.main import main
from fglocal.core import measurement
from fglocal.core.so3 import random_rotation_qr, rotation_from_yaw_pitch_roll_deg
from fglocal.errors import InputError, ProblemError
from fglocal.localize import solve_agent
from fglocal.models import get_model
from fglocal.pipeline.params import SolveParams
from fglocal.planning.propose import ProposeParams, ReferencePlan, candidate_paths, predicted_ranges, propose, refit
from tests.scripts_loader import load_script

#: Round-off allowed on a limit [relative].
LIMIT_TOL = 1e-9


@functools.cache
def _bench():
    return load_script("bench_propose")


@functools.cache
def _flight(family: str, model: str, n: int, index: int):
    """A seeded flight of bench_propose's kind that the pipeline calls ambiguous or weak: (flight, flown problem, result now)."""
    bench = _bench()
    for draw in range(bench.MAX_DRAWS):
        rng = np.random.default_rng([77, index, draw])
        flight = bench.make_flight(rng, family, model, n)
        problem = bench.flown_problem(flight, n, rng)
        now = solve_agent(problem, SolveParams(model=model))
        if now.status.value in ("ambiguous", "weak"):
            return flight, problem, now
    raise AssertionError("no ambiguous or weak flight drawn")


def _params(flight, n: int, model: str, **changes) -> ProposeParams:
    bench = _bench()
    plan = ReferencePlan(flight["times"][n - 1:], flight["ref"][n - 1:])
    fields = {"waypoints": bench.K, "dt_s": bench.DT, "max_speed_mps": bench.MAX_SPEED, "max_climb_mps": bench.MAX_CLIMB, "reference_plan": plan, "model": model}
    fields.update(changes)
    return ProposeParams(**fields)


def _check_limits(start, path, dt, speed, climb, band):
    steps = np.diff(np.vstack([start, path]), axis=0)
    assert np.all(np.linalg.norm(steps, axis=1) <= speed * dt * (1 + LIMIT_TOL))
    if climb is not None:
        assert np.all(np.abs(steps[:, 2]) <= climb * dt * (1 + LIMIT_TOL))
    if band is not None:
        assert np.all((path[:, 2] >= band[0]) & (path[:, 2] <= band[1]))


def test_every_candidate_respects_the_limits(rng):
    """Over seeded starts and velocities (some beyond the limits), every candidate holds K
    waypoints within the speed, the climb and the altitude band."""
    for trial in range(30):
        k = int(rng.integers(1, 9))
        climb = None if trial % 3 == 0 else float(rng.uniform(0.5, 8.0))
        band = None if trial % 4 == 0 else (0.0, 120.0)
        plan = ReferencePlan(np.array([0.0, 1e4]), np.zeros((2, 3)))
        params = ProposeParams(k, float(rng.uniform(0.5, 10.0)), float(rng.uniform(1.0, 30.0)), climb, band, reference_plan=plan)
        start = np.array([*rng.uniform(-500, 500, size=2), rng.uniform(0.0, 120.0)])
        velocity = rng.normal(size=3) * rng.uniform(0.0, 60.0)
        paths, names = candidate_paths(start, velocity, params)
        assert paths.shape == (len(names), k, 3) and names[0] == "hold"
        for path in paths:
            _check_limits(start, path, params.dt_s, params.max_speed_mps, climb, band)


@pytest.mark.parametrize("move", ["agent", "reference"])
def test_proposal_respects_limits_and_spacing(move):
    flight, problem, now = _flight("flat", "4dof", 12, 0)
    n = problem.num_measurements
    start = (problem.local_position_m if move == "agent" else problem.ref_position_m)[-1]
    band = (start[2] - 40.0, start[2] + 25.0)
    changes = {"move": move, "altitude_band_m": band, "max_climb_mps": 3.0, "waypoints": 5, "dt_s": 4.0}
    if move == "reference":
        changes["reference_plan"] = None
    params = _params(flight, n, "4dof", **changes)
    proposal = propose(problem, params, now)
    assert proposal.frame == ("local" if move == "agent" else "world")
    assert proposal.waypoints_m.shape == (5, 3)
    np.testing.assert_allclose(proposal.time_s, problem.time_s[-1] + 4.0 * np.arange(1, 6), rtol=0, atol=1e-12)
    _check_limits(start, proposal.waypoints_m, 4.0, params.max_speed_mps, 3.0, band)
    _check_limits(start, proposal.held_waypoints_m, 4.0, params.max_speed_mps, 3.0, band)


def test_proposal_is_deterministic():
    flight, problem, _ = _flight("flat", "6dof", 12, 1)
    params = _params(flight, problem.num_measurements, "6dof")
    first, second = propose(problem, params), propose(problem, params)
    np.testing.assert_array_equal(first.waypoints_m, second.waypoints_m)
    assert first.predicted.as_dict() == second.predicted.as_dict() and first.held.as_dict() == second.held.as_dict()


def test_predicted_ranges_are_the_measurement_layers(rng):
    """On a known pose the predicted ranges and rows are fglocal.core.measurement's (and the distance)."""
    for name in ("6dof", "4dof"):
        model = get_model(name)
        rot = random_rotation_qr(rng) if name == "6dof" else rotation_from_yaw_pitch_roll_deg(37.0, 0.0, 0.0)
        trans = rng.uniform(-300, 300, size=3)
        ref, local = rng.uniform(-200, 200, size=(9, 3)), rng.uniform(-200, 200, size=(9, 3))
        d, jac = predicted_ranges(rot, trans, ref, local, model)
        diff, dist = measurement.range_geometry(rot, trans, ref, local)
        np.testing.assert_allclose(d, measurement.predicted(dist, 0.0, 0.0), rtol=1e-13)
        np.testing.assert_allclose(d, np.linalg.norm(local @ rot.T + trans - ref, axis=1), rtol=1e-12)
        np.testing.assert_allclose(jac, model.jacobian(rot, local, diff, dist), rtol=1e-13)
        # batched over candidates: each candidate's rows as one call
        d2, _ = predicted_ranges(rot, trans, ref[None].repeat(2, 0), np.stack([local, local + 1.0]), model)
        np.testing.assert_allclose(d2[0], d, rtol=1e-13)


def test_refit_recovers_a_perturbed_pose(rng):
    """The re-fit drives a perturbed pose to the ranges of the true one (statistic near 0): lambda
    is the separation a wrong hypothesis keeps after moving, not its distance before."""
    model = get_model("6dof")
    rot, trans = random_rotation_qr(rng), rng.uniform(-300, 300, size=3)
    ref, local = rng.uniform(-300, 300, size=(20, 3)), rng.uniform(-300, 300, size=(20, 3))
    target = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    from fglocal.core.so3 import exp_map

    start = rot @ exp_map(np.array([0.02, -0.01, 0.015]))
    stat, _, t_fit = refit(start, trans + 3.0, target[None], ref[None], local[None], np.full(20, 1.0), model, 8)
    assert stat[0] < 1e-6 and np.linalg.norm(t_fit[0] - trans) < 1e-3


def test_proposal_separates_mirror_minima_better_than_holding():
    """On seeded mirror-ambiguous flights (near coplanar, 4 DOF and 6 DOF) the proposal's
    predicted p_ok is never below holding the current velocity (it is one of the candidates), and
    where the flight has two minima or more its predicted discrimination exceeds the hold's in at
    least 4 of 5."""
    better = counted = 0
    for index in range(5):
        model = "4dof" if index % 2 == 0 else "6dof"
        flight, problem, now = _flight("flat", model, 12, 10 + index)
        proposal = propose(problem, _params(flight, problem.num_measurements, model), now)
        assert proposal.predicted.p_ok >= proposal.held.p_ok - 0.02
        if proposal.hypotheses[0] > 1:
            counted += 1
            better += proposal.predicted.discrimination > proposal.held.discrimination
    assert counted >= 3 and better >= counted - 1, (better, counted)


def _write_flight(tmp_path, problem, flight, n: int):
    flown, ref = tmp_path / "flown.csv", tmp_path / "ref.csv"
    write_measurements_csv(flown, StarProblem({problem.agent: problem}))
    ref.write_text("t,ref_x,ref_y,ref_z\n" + "".join(f"{float(t)!r},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n" for t, p in zip(flight["times"][n - 1:], flight["ref"][n - 1:])))
    return flown, ref


def test_cli_json_contract(tmp_path, capsys):
    flight, problem, _ = _flight("flat", "4dof", 12, 0)
    flown, ref = _write_flight(tmp_path, problem, flight, problem.num_measurements)
    out = tmp_path / "next.json"
    assert main(["plan", str(flown), "--propose", "6", "--dt", "5", "--max-speed", "15", "--max-climb", "5", "--model", "4dof",
                 "--reference-plan", str(ref), "--json", str(out), "--plot", str(tmp_path / "next.png")]) == 0
    text = capsys.readouterr().out
    assert "fly 6 waypoints" in text and "t " in text and "predicted" in text and (tmp_path / "next.png").stat().st_size > 0
    doc = json.loads(out.read_text())
    entry = doc["agents"][problem.agent]
    assert entry["status_now"] in ("ambiguous", "weak")
    prop = entry["proposal"]
    assert prop["frame"] == "local" and len(prop["waypoints"]) == 6 and all(len(w) == 4 for w in prop["waypoints"])
    assert [w[0] for w in prop["waypoints"]] == pytest.approx(list(problem.time_s[-1] + 5.0 * np.arange(1, 7)))
    predicted = prop["predicted"]
    assert predicted["status"] in ("ok", "weak", "ambiguous") and 0.0 <= predicted["p_ok"] <= 1.0
    assert len(predicted["region_half_width_m"]) == 3 and all(v > 0 for v in predicted["region_half_width_m"])
    # the reference moving instead: world frame
    assert main(["plan", str(flown), "--propose", "3", "--dt", "5", "--max-speed", "15", "--model", "4dof", "--move", "reference", "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["agents"][problem.agent]["proposal"]["frame"] == "world" and len(doc["agents"][problem.agent]["proposal"]["waypoints"]) == 3


@pytest.mark.parametrize("extra, message", [
    (["--propose", "0"], "--propose 0"),
    (["--propose", "six"], "--propose 'six' is not an integer"),
    (["--propose", "6", "--dt", "-1"], "--dt -1"),
    (["--propose", "6", "--dt", "nan"], "--dt"),
    (["--propose", "6", "--max-speed", "0"], "--max-speed 0"),
    (["--propose", "6"], "--propose needs --dt"),
    (["--propose", "6", "--dt", "5"], "--propose needs --max-speed"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15"], "--reference-plan REF.csv"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15", "--max-climb", "-2", "--move", "reference"], "--max-climb -2"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15", "--altitude-band", "5", "--move", "reference"], "--altitude-band 5"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15", "--altitude-band", "9,2", "--move", "reference"], "LO < HI"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15", "--altitude-band=-5000,-4000", "--move", "reference"], "outside the band"),
    (["--propose", "60", "--dt", "5", "--max-speed", "15", "--reference-plan", "REF"], "give 1 to 50 waypoints"),
    (["--propose", "6", "--dt", "50", "--max-speed", "15", "--reference-plan", "REF"], "extend the plan"),
    (["--dt", "5"], "--dt applies to a proposal only"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15", "--move", "agent"], "moving the agent needs the reference's plan"),
    (["--propose", "6", "--dt", "5", "--max-speed", "15", "--move", "reference", "--reference-plan", "REF"], "drop --reference-plan"),
])
def test_cli_bad_options_are_one_line(tmp_path, capsys, extra, message):
    flight, problem, _ = _flight("flat", "4dof", 12, 0)
    flown, ref = _write_flight(tmp_path, problem, flight, problem.num_measurements)
    args = [str(ref) if a == "REF" else a for a in extra]
    assert main(["plan", str(flown), "--model", "4dof", "--sigma", "1.5", *args]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


@pytest.mark.parametrize("content, message", [
    ("t,ref_x,ref_y\n1,2,3\n", "missing column 'ref_z'"),
    ("t,ref_x,ref_y,ref_z\n5,0,0,0\n4,0,0,0\n", "is not after the row before"),
    ("t,ref_x,ref_y,ref_z\n", "header only"),
    ("t,ref_x,ref_y,ref_z\n1,a,0,0\n", "ref_x"),
])
def test_bad_reference_plans_are_one_line(tmp_path, capsys, content, message):
    flight, problem, _ = _flight("flat", "4dof", 12, 0)
    flown, _ = _write_flight(tmp_path, problem, flight, problem.num_measurements)
    bad = tmp_path / "bad_ref.csv"
    bad.write_text(content)
    assert main(["plan", str(flown), "--propose", "2", "--dt", "1", "--max-speed", "5", "--reference-plan", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_library_refuses_bad_input():
    flight, problem, _ = _flight("flat", "4dof", 12, 0)
    n = problem.num_measurements
    with pytest.raises(InputError, match="add the t column"):
        propose(type(problem)(problem.ref_position_m, problem.local_position_m, problem.range_m, 1.5), _params(flight, n, "4dof"))
    with pytest.raises(InputError, match="waypoints"):
        _params(flight, n, "4dof", waypoints=2.5)
    with pytest.raises(InputError, match="--move reference moves the reference itself"):
        _params(flight, n, "4dof", move="reference")
    with pytest.raises(InputError, match="move must be one of agent, reference"):
        _params(flight, n, "4dof", move="sideways")
    with pytest.raises(InputError, match="propose takes a RangeProblem"):
        propose("flown.csv", _params(flight, n, "4dof"))
    still = type(problem)(problem.ref_position_m, problem.local_position_m, problem.range_m, 1.5, time_s=np.zeros(n))
    with pytest.raises(ProblemError, match="two flown rows at different times"):
        propose(still, _params(flight, n, "4dof"), solve_agent(problem, SolveParams(model="4dof")))


def test_track_carries_proposals_on_ambiguous_or_weak_full_solves_only(tmp_path, capsys):
    flight, problem, _ = _flight("flat", "4dof", 12, 0)
    flown, _ = _write_flight(tmp_path, problem, flight, problem.num_measurements)
    out = tmp_path / "steps.jsonl"
    assert main(["track", str(flown), "--model", "4dof", "--jsonl", str(out), "--propose", "3", "--dt", "5", "--max-speed", "15", "--move", "reference"]) == 0
    steps = [json.loads(line) for line in out.read_text().splitlines()]
    carried = [s for s in steps if "proposal" in s]
    assert carried, "no step carried a proposal"
    for s in steps:
        eligible = s["full_solve"] and s["status"] in ("ambiguous", "weak")
        assert ("proposal" in s or "proposal_error" in s) == eligible, s["row"]
    for s in carried:
        assert s["proposal"]["frame"] == "world" and len(s["proposal"]["waypoints"]) == 3
        assert s["proposal"]["waypoints"][0][0] == pytest.approx(s["t"] + 5.0)
    # without --propose the steps are as before, and a stray option is refused in one line
    assert main(["track", str(flown), "--model", "4dof", "--jsonl", str(tmp_path / "plain.jsonl")]) == 0
    assert not any("proposal" in line for line in (tmp_path / "plain.jsonl").read_text().splitlines())
    capsys.readouterr()
    assert main(["track", str(flown), "--max-speed", "15"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--max-speed applies to a proposal only" in err


def test_shipped_example_runs_as_a_subprocess(tmp_path):
    """The documented example, once as a real process: exit 0, the JSON contract written."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "next.json"
    done = subprocess.run([sys.executable, "-m", "fglocal", "plan", str(root / "scenarios" / "propose_flown.csv"), "--propose", "6", "--dt", "5",
                           "--max-speed", "15", "--max-climb", "5", "--model", "4dof", "--reference-plan", str(root / "scenarios" / "propose_reference_plan.csv"),
                           "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    entry = json.loads(out.read_text())["agents"]["uav2"]
    assert entry["status_now"] in ("ambiguous", "weak") and len(entry["proposal"]["waypoints"]) == 6
