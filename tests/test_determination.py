"""The verdict a planner can trust (issue 21): `ok` only when one solution is determined; `weak`
when its 95 % region is too large to act on or beyond the accuracy required, in solve, plan,
track and networks."""

from __future__ import annotations

import collections
import dataclasses
import json

import numpy as np
import pytest

from fglocal import RangeProblem
from fglocal.cli.main import main
from fglocal.core.findings import Code, Finding
from fglocal.core.problem import StarProblem, Trajectories
from fglocal.errors import InputError
from fglocal.io.csv_files import write_measurements_csv
from fglocal.localize import solve_agent
from fglocal.network.problem import NetworkProblem
from fglocal.network.simulation import random_pair
from fglocal.network.solver import NetworkParams, solve_network
from fglocal.pipeline.determination import WEAK_EXTENT_FRACTION
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.result import Status
from fglocal.pipeline.status import decide_status
from fglocal.planning.plan import PlanParams, plan_agent

#: Seeded paper-kind problems per set (statistics over a set, never one draw).
SET_SIZE = 10
#: At 60 dB (sigma 0.1 % of the range) at least this many of SET_SIZE are `ok` (measured 10 of 10 at N = 8).
OK_AT_60_DB = 8


def _paper_problem(rng, n: int, snr_db: float) -> RangeProblem:
    """Two UAVs 500-1500 m apart on smooth paths 100-2000 m across, a uniform random frame."""
    ref, local, rot, trans = random_pair(rng, n)
    true_range = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    sigma = float(np.mean(true_range)) / 10 ** (snr_db / 20.0)
    return RangeProblem(ref, local, np.abs(true_range + sigma * rng.normal(size=n)), sigma_m=sigma)


def _statuses(snr_db: float, n: int) -> collections.Counter:
    return collections.Counter(solve_agent(_paper_problem(np.random.default_rng([21, n, int(snr_db), i]), n, snr_db)).status
                               for i in range(SET_SIZE))


def test_low_snr_flights_are_never_ok():
    """At 15 dB (sigma 18 % of the range) the waypoint regions span more than the range itself
    (measured median 1.6-2.6 x): not one of the set may say `ok`; each is weak or ambiguous."""
    counts = _statuses(15.0, 12)
    assert counts[Status.OK] == 0, counts
    assert counts[Status.WEAK] + counts[Status.AMBIGUOUS] == SET_SIZE, counts


def test_high_snr_flights_stay_ok():
    counts = _statuses(60.0, 8)
    assert counts[Status.OK] >= OK_AT_60_DB, counts


def test_a_weak_solution_names_its_extent_and_what_to_fly():
    for i in range(SET_SIZE):
        problem = _paper_problem(np.random.default_rng([21, 12, 15, i]), 12, 15.0)
        result = solve_agent(problem)
        if result.status == Status.WEAK:
            break
    else:
        pytest.fail("no weak solution in the 15 dB set")
    weak = [f for f in result.findings if f.code == Code.WEAK_REGION]
    assert len(weak) == 1 and "half-width" in weak[0].message and "to determine it, fly" in weak[0].message
    extents = result.region.waypoint_extents_m().max(axis=1)
    assert np.median(extents) > WEAK_EXTENT_FRACTION * np.median(problem.range_m)
    assert result.world_R_local is not None and result.covariance is not None  # a weak solution still reports its estimate


def test_the_accuracy_required_decides_between_ok_and_weak():
    problem = _paper_problem(np.random.default_rng([21, 8, 60, 0]), 8, 60.0)
    base = solve_agent(problem)
    assert base.status == Status.OK
    largest = float(base.region.waypoint_extents_m().max())
    strict = solve_agent(problem, SolveParams(accuracy_m=largest / 2))
    assert strict.status == Status.WEAK
    assert [f.code for f in strict.findings if f.effect.value == "weak"] == [Code.ACCURACY_NOT_MET]
    assert f"{largest:.3g} m" in strict.status_reason and f"{largest / 2:g} m required" in strict.status_reason
    loose = solve_agent(problem, SolveParams(accuracy_m=2 * largest))
    assert loose.status == Status.OK and loose.cost == pytest.approx(base.cost)


@pytest.mark.parametrize("value", [-1.0, 0.0, "5", True, float("nan")])
def test_a_bad_accuracy_is_refused(value):
    with pytest.raises(InputError, match="accuracy_m"):
        SolveParams(accuracy_m=value)
    with pytest.raises(InputError, match="accuracy_m"):
        PlanParams(accuracy_m=value)


def test_ambiguity_outranks_weakness():
    weak = Finding(Code.WEAK_REGION, "large")
    assert decide_status([weak]) == (Status.WEAK, "large")
    assert decide_status([Finding(Code.OTHER_MINIMA, "two"), weak])[0] == Status.AMBIGUOUS
    assert decide_status([weak, Finding(Code.ACCURACY_NOT_MET, "beyond")]) == (Status.WEAK, "large; beyond")


def _loops(n: int = 30):
    t = np.arange(n) * 4.0
    s = 2 * np.pi * t / t[-1]
    return t, s


def test_a_short_baseline_plan_is_not_ok():
    """A 10 m agent loop 360 m from a 100 m reference loop (sigma 1 m): the rotation's 1-sigma is
    tens of degrees; the draws find it ambiguous, so the plan must not say `ok`."""
    t, s = _loops()
    ref = np.c_[100 * np.cos(s), 100 * np.sin(s), 50 + 10 * np.sin(2 * s)]
    local = np.c_[10 * np.cos(2 * s), 10 * np.sin(2 * s), 2 * np.sin(3 * s)]
    result = plan_agent(Trajectories("a", ref, local, np.full(len(t), 1.0), t), PlanParams(translation_m=(300.0, 200.0, 100.0)))
    assert result.status in (Status.AMBIGUOUS, Status.WEAK), result.status_reason
    assert "noisy draw" in result.status_reason


def test_a_near_level_plan_is_ambiguous_from_its_draws():
    """Both agents level within +-1 m, the agent 450 m above, sigma 3 m: the mirror about the level
    plane fits in most draws, so the plan is ambiguous (it said `ok` from the Gaussian bound)."""
    t, s = _loops()
    rng = np.random.default_rng(0)
    ref = np.c_[300 * np.cos(s), 300 * np.sin(s), 50 + rng.uniform(-1, 1, len(t))]
    local = np.c_[200 * np.cos(1.3 * s + 1), 150 * np.sin(1.3 * s), rng.uniform(-1, 1, len(t))]
    result = plan_agent(Trajectories("a", ref, local, np.full(len(t), 3.0), t), PlanParams(translation_m=(100.0, -50.0, 450.0)))
    assert result.status == Status.AMBIGUOUS, result.status_reason
    assert result.prediction.region_95["ambiguous_fraction"] > 0.5


def test_a_plan_beyond_the_accuracy_required_is_weak_with_or_without_draws():
    t, s = _loops()
    ref = np.c_[300 * np.cos(s), 300 * np.sin(s), 50 + 60 * np.sin(2 * s)]
    local = np.c_[250 * np.cos(1.5 * s), 200 * np.sin(s), 80 * np.cos(2 * s)]
    traj = Trajectories("a", ref, local, np.full(len(t), 1.0), t)
    params = PlanParams(translation_m=(400.0, 200.0, 100.0), region_trials=8)
    assert plan_agent(traj, params).status == Status.OK
    for trials in (0, 8):
        strict = plan_agent(traj, dataclasses.replace(params, region_trials=trials, accuracy_m=0.5))
        assert strict.status == Status.WEAK and any(f.code == Code.ACCURACY_NOT_MET for f in strict.findings), (trials, strict.status_reason)


def test_solve_and_plan_take_accuracy_on_the_command_line(tmp_path, capsys):
    problem = _paper_problem(np.random.default_rng([21, 8, 60, 0]), 8, 60.0)
    problem = dataclasses.replace(problem, agent="uav2", time_s=np.arange(8.0))
    path = tmp_path / "flight.csv"
    write_measurements_csv(path, StarProblem({"uav2": problem}))
    assert main(["solve", str(path), "--accuracy", "1e-6", "--json", str(tmp_path / "out.json")]) == 0
    agent = json.loads((tmp_path / "out.json").read_text())["agents"]["uav2"]
    assert agent["status"] == "weak" and "accuracy_not_met" in [f["code"] for f in agent["findings"]]
    with pytest.raises(SystemExit) as exit_info:
        main(["solve", str(path), "--accuracy", "-3"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--accuracy" in err[-1] and "positive number of metres" in err[-1]


def test_a_network_agent_beyond_the_accuracy_required_is_weak():
    from fglocal.network.simulation import simulate_network

    problem, _ = simulate_network(np.random.default_rng(5), {"a": 20, "b": 20}, sigma_m=1.0)
    assert isinstance(problem, NetworkProblem)
    relaxed = solve_network(problem, NetworkParams(workers=1))
    strict = solve_network(problem, NetworkParams(workers=1, accuracy_m=1e-3))
    for name in ("a", "b"):
        assert relaxed.agents[name].status == Status.OK, relaxed.agents[name].status_reason
        assert strict.agents[name].status == Status.WEAK and "required" in strict.agents[name].status_reason
