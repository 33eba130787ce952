"""The network benchmark and the iSAM2 example run in their quick modes."""

import numpy as np
import pytest

from tests.scripts_loader import load_script

#: chi-square quantile, 6 degrees of freedom, 0.999: the final pose error must lie inside.
CHI2_6DOF_999 = 22.458


def test_bench_network_quick_prints_the_table(capsys):
    rows = load_script("bench_network").run(quick=True)
    out = capsys.readouterr().out
    assert "SDP init s" in out and "ms/agent" in out and "mean NEES" in out
    assert [r["agents"] for r in rows] == [10, 40] and all(r["ok"] == r["agents"] for r in rows)


def test_isam2_example_converges_to_the_truth_within_its_covariance(capsys):
    result = load_script("example_isam2_pipeline").run(quick=True)
    out = capsys.readouterr().out
    assert out.count("step ") == result["steps"] - 9  # the window's update, then one per range
    xi = result["estimate"].localCoordinates(result["truth"])  # truth = estimate * Exp(xi)
    assert xi @ np.linalg.solve(result["covariance"], xi) < CHI2_6DOF_999
    assert np.sqrt(np.diag(result["covariance"])[3:]).max() < 2.0  # metres: the ranges have pinned the frame


def test_bench_swarm_quick_recovers_the_noise_free_swarm_and_its_nees_is_in_the_band(capsys):
    from tests.tolerances import NOISE_FREE_ROTATION_RAD, NOISE_FREE_TRANSLATION_REL

    bench = load_script("bench_swarm")
    summary = bench.run(quick=True)
    out = capsys.readouterr().out
    assert "noise-free: largest rotation error" in out and "bootstrap interval" in out and all(f"  {k:>6}" in out for k in ("star", "mixed", "linked", "all"))
    assert summary["rotation_error_rad"] < NOISE_FREE_ROTATION_RAD
    assert summary["translation_error_m"] < NOISE_FREE_TRANSLATION_REL * 1000.0  # scenes span over 1 km (separations 500-1500 m)
    assert all(r["exact_ok"] == r["agents"] == 20 for r in summary["rows"])
    # the band on the seeded quick set (6 swarms, 120 agents; measured 0.913 x dof over every agent, bootstrap
    # interval 0.68-1.17; 0.903 over the 117 with one solution); the full run's every-agent mean is not in it (docs/networks.md)
    for subset in ("every agent", "one solution (ok, weak)"):
        mean = summary[subset]["all"][0] / bench.DOF
        assert bench.NEES_BAND[0] <= mean <= bench.NEES_BAND[1], subset
    assert "solver defect" in out and summary["branches"]["solver"] == 0


def test_an_agent_placed_through_an_inconsistent_neighbour_is_not_ok():
    """bench_swarm's trial 36 (seed 20261258) without the branch search: the joint LM settles where
    most mixed and linked agents' ranges are rejected (inconsistent). Four linked agents placed
    through them fit their own ranges (p 0.002-0.70) yet sit 42-289 NEES from the truth; they were
    `ok`. An agent localized via an inconsistent or ambiguous one is ambiguous (ambiguous_via), never ok."""
    from fglocal.network.solver import solve_network
    from fglocal.pipeline.result import Status

    bench = load_script("bench_swarm")
    clean, truth, kinds = bench._simulate(20261258, 0.0)
    noisy, _, _ = bench._simulate(20261258, bench.sigma_at_snr(clean))
    result = solve_network(noisy, bench._params(branch_search=False))
    unsettled = {name for name, agent in result.agents.items() if agent.status in (Status.INCONSISTENT, Status.AMBIGUOUS)}
    for name, agent in result.agents.items():
        if set(result.localization[name].via) & unsettled:
            assert agent.status != Status.OK, (name, agent.status_reason)
            assert any(f.code.value == "ambiguous_via" for f in agent.findings)
    for name in ("u12", "u13", "u16", "u17"):
        assert result.agents[name].status == Status.AMBIGUOUS, (name, result.agents[name].status_reason)


#: chi-square quantile, 4 degrees of freedom, 0.9999.
CHI2_4DOF_9999 = 23.51


@pytest.mark.parametrize("seed, stuck", [(20261258, 1558.87), (20261259, 892.26)])
def test_the_branch_search_leaves_the_local_minimum_a_wrong_branch_held_the_joint_lm_in(seed, stuck):
    """bench_swarm's trials 36 and 37: a linked agent initialised on a wrong branch (u14 in both)
    held the joint LM at cost 1558.87 and 892.26 (most agents inconsistent, NEES up to 1e5), where
    the joint LM started from the truth reaches 208.84 and 202.81. With the branch search the solve
    reaches the truth-started cost, no agent is inconsistent and every NEES is below the
    chi-square(4) 0.9999 quantile; without it the old minimum remains (the comparison's baseline)."""
    from fglocal.core.so3 import wrap_angle, yaw_of
    from fglocal.network.solver import joint_cost_from, solve_network
    from fglocal.pipeline.result import Status
    from fglocal.simulation.crlb import nees

    bench = load_script("bench_swarm")
    clean, truth, _ = bench._simulate(seed, 0.0)
    noisy, _, _ = bench._simulate(seed, bench.sigma_at_snr(clean))
    before = solve_network(noisy, bench._params(branch_search=False))
    assert before.joint.final_cost == pytest.approx(stuck, abs=0.01)
    result = solve_network(noisy, bench._params())
    from_truth, _ = joint_cost_from(noisy, truth, bench._params())
    assert result.joint.final_cost == pytest.approx(from_truth, rel=1e-6)
    assert result.joint.final_cost < 0.25 * before.joint.final_cost
    assert any("local minimum" in w for w in result.warnings)
    for name, (rot, trans) in truth.items():
        agent = result.agents[name]
        assert agent.status != Status.INCONSISTENT, (name, agent.status_reason)
        err = np.concatenate([[wrap_angle(yaw_of(agent.world_R_local) - yaw_of(rot))], agent.world_t_local - trans])
        assert nees(err, agent.model_covariance) < CHI2_4DOF_9999, name
