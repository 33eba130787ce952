"""The network solver: recursive localization, joint refinement, position-noise options."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fglocal import InputError, NetworkParams, NetworkProblem, ProblemError, Status, solve_agent, solve_network
from fglocal.core.so3 import geodesic_angle_rad
from tests.sampling import random_network
from tests.tolerances import COVARIANCE_REL, NOISE_FREE_ROTATION_RAD, NOISE_FREE_TRANSLATION_REL, OFFSET_ROTATION_RAD, OFFSET_ROTATION_SIGMA

SERIAL = NetworkParams(workers=1)
UTM_OFFSET_M = (5e6, 4e6, 0.0)


def _scene_size(problem):
    return float(np.ptp(np.vstack([problem.a_point_m, problem.b_point_m]), axis=0).max() + np.max(problem.range_m))


def _assert_recovered(result, truth, problem, names):
    scene = _scene_size(problem)
    for name in names:
        agent = result.agents[name]
        assert agent.status == Status.OK, (name, agent.status_reason)
        assert geodesic_angle_rad(agent.world_R_local, truth[name][0]) < NOISE_FREE_ROTATION_RAD, name
        assert np.linalg.norm(agent.world_t_local - truth[name][1]) < NOISE_FREE_TRANSLATION_REL * scene, name


@settings(max_examples=4)
@given(st.integers(0, 2**32 - 1))
def test_noise_free_star_is_recovered(seed):
    problem, truth = random_network(np.random.default_rng(seed), {f"uav{i}": 8 + i for i in range(5)})
    result = solve_network(problem, SERIAL)
    _assert_recovered(result, truth, problem, truth)
    assert result.rounds == 1 and all(w.round == 0 and w.via == ("ref",) for w in result.localization.values())


def test_noise_free_chain_ref_a_b_is_recovered(rng):
    """B has no range to the reference at all: it is localized through A."""
    problem, truth = random_network(rng, {"A": 10}, {("A", "B"): 10})
    result = solve_network(problem, SERIAL)
    _assert_recovered(result, truth, problem, ["A", "B"])
    assert result.localization["B"].round == 1 and result.localization["B"].via == ("A",)


def test_a_three_level_chain_is_localized_round_by_round(rng):
    problem, truth = random_network(rng, {"A": 10}, {("A", "B"): 9, ("B", "C"): 8})
    result = solve_network(problem, SERIAL)
    _assert_recovered(result, truth, problem, ["A", "B", "C"])
    assert [result.localization[n].round for n in "ABC"] == [0, 1, 2] and result.localization["C"].via == ("B",)


@settings(max_examples=5)
@given(st.integers(0, 2**32 - 1))
def test_four_ranges_to_the_reference_and_twelve_to_a_localized_neighbour(seed):
    problem, truth = random_network(np.random.default_rng(seed), {"A": 9, "B": 4}, {("B", "A"): 12})
    assert problem.reference_counts().tolist() == [9, 4]
    result = solve_network(problem, SERIAL)
    _assert_recovered(result, truth, problem, ["A", "B"])
    where = result.localization["B"]
    assert (where.round, set(where.via), where.num_reference_ranges, where.num_link_ranges, where.num_ranges_used) == (1, {"ref", "A"}, 4, 12, 16)


def test_an_agent_with_too_few_ranges_overall_is_unobservable_with_null_numbers(rng):
    problem, truth = random_network(rng, {"A": 10, "B": 3}, {("A", "B"): 3, ("B", "C"): 20})
    result = solve_network(problem, SERIAL)
    _assert_recovered(result, truth, problem, ["A"])
    for name in ("B", "C"):  # C has 20 ranges, but only to B, which is never localized
        agent = result.agents[name]
        assert agent.status == Status.UNOBSERVABLE
        assert "only" in agent.status_reason and "needs 7" in agent.status_reason
        assert agent.world_R_local is None and agent.world_t_local is None and agent.covariance is None and agent.residuals_m is None
        assert result.localization[name].round is None
    assert "(3 to the reference, 3 of its 23 to other agents" in result.agents["B"].status_reason  # the 3 to A
    assert "(0 to the reference, 0 of its 20 to other agents" in result.agents["C"].status_reason


def test_a_straight_line_agent_is_unobservable():
    rng = np.random.default_rng(5)
    problem, _ = random_network(rng, {"A": 10, "S": 10})
    rows = problem.reference_rows(problem.agents.index("S"))
    b_point = np.array(problem.b_point_m)
    b_point[rows] = np.linspace(0, 1, len(rows))[:, None] * np.array([[100.0, 0.0, 0.0]])  # S flies a straight line
    result = solve_network(problem._replace(b_point_m=b_point), SERIAL)
    assert result.agents["A"].status == Status.OK
    assert result.agents["S"].status == Status.UNOBSERVABLE and result.agents["S"].covariance is None


def test_joint_graph_of_a_star_equals_each_agent_solved_alone(rng):
    problem, _ = random_network(rng, {"A": 12, "B": 15}, sigma_m=1.0)
    result = solve_network(problem, SERIAL)
    for name, single_problem in problem.star().items():
        single = solve_agent(single_problem)
        joint = result.agents[name]
        # both are LM minima to a 1e-12 relative cost tolerance, which leaves ~1e-9 in the parameters
        assert geodesic_angle_rad(joint.world_R_local, single.world_R_local) < 1e-8
        np.testing.assert_allclose(joint.world_t_local, single.world_t_local, atol=1e-5)
        assert np.linalg.norm(joint.covariance - single.covariance) < COVARIANCE_REL * np.linalg.norm(single.covariance)


def test_unknown_sigma_is_estimated_from_all_residuals(rng):
    problem, _ = random_network(rng, {"A": 12}, {("A", "B"): 12}, sigma_m=2.0, give_sigma=False)
    result = solve_network(problem, SERIAL)
    ssr = np.sum(result.agents["A"].residuals_m ** 2)  # A is an end of every range
    assert len(result.agents["A"].residuals_m) == problem.num_ranges == 24
    assert result.sigma_estimated and result.agents["B"].sigma_estimated
    assert result.sigma_m == pytest.approx(np.sqrt(ssr / (24 - 2 * 6)), rel=1e-9)
    assert result.agents["B"].sigma_m == result.sigma_m


def test_answers_do_not_change_when_the_world_frame_moves_far():
    near, truth = random_network(np.random.default_rng(11), {"A": 10}, {("A", "B"): 9}, sigma_m=1.0)
    far, _ = random_network(np.random.default_rng(11), {"A": 10}, {("A", "B"): 9}, sigma_m=1.0, offset_m=UTM_OFFSET_M)
    a, b = solve_network(near, SERIAL), solve_network(far, SERIAL)
    for name in ("A", "B"):
        # LM stops on the cost's relative change (1e-12), so the answers agree to what that cost
        # tolerance fixes: a negligible fraction of the rotation's own 1-sigma (B's is 0.05-0.2 rad).
        sigma_rad = np.sqrt(np.diag(a.agents[name].covariance)[:3]).min()
        assert geodesic_angle_rad(a.agents[name].world_R_local, b.agents[name].world_R_local) < max(OFFSET_ROTATION_RAD, OFFSET_ROTATION_SIGMA * sigma_rad)
        assert b.agents[name].cost == pytest.approx(a.agents[name].cost, rel=1e-9)
        np.testing.assert_allclose(a.agents[name].world_t_local + np.array(UTM_OFFSET_M), b.agents[name].world_t_local, atol=1e-5)
        np.testing.assert_allclose(a.agents[name].covariance, b.agents[name].covariance, rtol=1e-5, atol=1e-9 * np.abs(a.agents[name].covariance).max())


def _translation_sigmas(result, name):
    return np.sqrt(np.diag(result.agents[name].covariance)[3:])


@pytest.mark.parametrize("option", ["gps_sigma_m", "ins_sigma_m"])
def test_modelled_position_noise_makes_the_covariances_grow(rng, option):
    problem, _ = random_network(rng, {"A": 12, "B": 10}, {("A", "B"): 6}, sigma_m=1.0)
    plain = solve_network(problem, SERIAL)
    tiny = solve_network(problem.with_position_noise(**{option: 1e-6}), SERIAL)
    noisy = solve_network(problem.with_position_noise(**{option: [3.0, 3.0, 5.0]}), SERIAL)
    for name in ("A", "B"):
        # tiny position sigma: the plain answer again
        assert geodesic_angle_rad(tiny.agents[name].world_R_local, plain.agents[name].world_R_local) < 1e-8
        np.testing.assert_allclose(tiny.agents[name].world_t_local, plain.agents[name].world_t_local, atol=1e-5)
        np.testing.assert_allclose(tiny.agents[name].covariance, plain.agents[name].covariance, rtol=1e-6, atol=1e-12)
        # real position noise: every covariance grows (plain - noisy is negative definite)
        assert np.all(np.linalg.eigvalsh(noisy.agents[name].covariance - plain.agents[name].covariance) > 0)
        assert np.all(_translation_sigmas(noisy, name) > _translation_sigmas(plain, name))


def test_position_noise_with_unknown_range_sigma_is_refused(rng):
    problem, _ = random_network(rng, {"A": 12}, give_sigma=False)
    with pytest.raises(ProblemError, match="range sigma is unknown"):
        solve_network(problem.with_position_noise(gps_sigma_m=2.0), SERIAL)


def test_simultaneous_gps_fixes_are_one_variable_shared_by_the_agents():
    rng = np.random.default_rng(8)
    problem, _ = random_network(rng, {"A": 10, "B": 10}, sigma_m=1.0, steps=12)  # 12 steps: at least 8 common instants
    result = solve_network(problem.with_position_noise(gps_sigma_m=2.0), SERIAL)
    distinct = len(np.unique(problem.a_point_m[problem.is_reference_row], axis=0))
    assert distinct < 20
    assert result.graph_size == {"poses": 2, "reference_points": distinct, "ins_points": 0,
                                 "factors": 2 * 10 + distinct}  # a range factor per range, a GPS prior per fix


def test_parallel_initialization_gives_the_serial_answer(rng):
    problem, _ = random_network(rng, {f"u{i}": 9 for i in range(4)}, sigma_m=1.0)
    serial = solve_network(problem, SERIAL)
    parallel = solve_network(problem, NetworkParams(workers=2, parallel_min_agents=1))
    for name in problem.agents:
        np.testing.assert_array_equal(serial.agents[name].world_R_local, parallel.agents[name].world_R_local)
        np.testing.assert_array_equal(serial.agents[name].world_t_local, parallel.agents[name].world_t_local)


def test_dask_initialization_gives_the_serial_answer(rng):
    pytest.importorskip("distributed")
    problem, _ = random_network(rng, {f"u{i}": 9 for i in range(3)}, sigma_m=1.0)
    serial = solve_network(problem, SERIAL)
    dask = solve_network(problem, NetworkParams(workers=1, dask="local"))
    for name in problem.agents:
        np.testing.assert_array_equal(serial.agents[name].world_R_local, dask.agents[name].world_R_local)
        np.testing.assert_array_equal(serial.agents[name].world_t_local, dask.agents[name].world_t_local)


@pytest.mark.parametrize("kwargs, message", [
    ({"a": ["ref", "A"], "b": ["A", "A"]}, "both ends 'A'"),
    ({"a": ["B", "A"], "b": ["A", "B"]}, "no range involves the reference 'ref'"),
    ({"range_m": [10.0, -1.0]}, "range_m\\[1\\]"),
    ({"b_point_m": [[0, 0, 0]]}, "b_point_m has shape"),
    ({"sigma_m": [1.0, 0.0]}, "sigma_m\\[1\\]"),
    ({"a_sigma_m": [[1.0, 0.0, 1.0], [0, 0, 0]]}, "a_sigma_m\\[0\\]"),
    ({"reference": ""}, "reference name is empty"),
])
def test_bad_network_input_names_the_field(kwargs, message):
    args = {"a": ["ref", "A"], "b": ["A", "B"], "a_point_m": np.zeros((2, 3)), "b_point_m": np.ones((2, 3)), "range_m": [10.0, 12.0]}
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        NetworkProblem(**args)


def test_the_reference_is_always_end_a():
    problem = NetworkProblem(a=["A", "A"], b=["ref", "B"], a_point_m=[[1, 2, 3], [4, 5, 6]], b_point_m=[[7, 8, 9], [1, 1, 1]],
                             range_m=[5.0, 6.0], a_sigma_m=[[0.1] * 3, [0.0] * 3], b_sigma_m=[[2.0] * 3, [0.0] * 3])
    assert problem.a == ("ref", "A") and problem.b == ("A", "B") and problem.agents == ("A", "B")
    np.testing.assert_array_equal(problem.a_point_m[0], [7, 8, 9])
    np.testing.assert_array_equal(problem.b_point_m[0], [1, 2, 3])
    np.testing.assert_array_equal(problem.a_sigma_m[0], [2.0] * 3)
    assert problem.reference_counts().tolist() == [1, 0]


# --- issue 23, item 5: networks test their fit as single agents do ---------------------------------------


def _with(problem: NetworkProblem, **changes) -> NetworkProblem:
    import dataclasses

    return dataclasses.replace(problem, **changes)


@pytest.mark.parametrize("seed", range(3))
def test_a_star_whose_sigma_is_10x_too_small_is_inconsistent_as_a_network(seed):
    """Before: `inconsistent` agent by agent, `ok` with --network (the joint graph had no fit test)."""
    import fglocal

    star = fglocal.simulate(12, sigma_m=5.0, seed=seed, agents=3).star
    small = fglocal.StarProblem({name: p.with_sigma(0.5) for name, p in star.agents.items()}, star.source)
    result = solve_network(NetworkProblem.from_star(small), NetworkParams(workers=1))
    for name, agent in result.agents.items():
        assert agent.status == Status.INCONSISTENT, (name, agent.status, agent.status_reason)
        assert "looks too small" in agent.status_reason and "--robust" in agent.status_reason
        assert agent.fit is not None and agent.fit.rejected and agent.world_R_local is not None


@pytest.mark.parametrize("seed", range(3))
def test_links_10x_noisier_than_their_sigma_are_not_ok(seed):
    problem, _ = random_network(np.random.default_rng(seed), {"A": 10, "B": 10}, {("A", "B"): 10}, sigma_m=10.0)
    stated = _with(problem, sigma_m=np.ones(len(problem.range_m)))
    result = solve_network(stated, NetworkParams(workers=1))
    assert all(a.status == Status.INCONSISTENT for a in result.agents.values()), {n: a.status for n, a in result.agents.items()}


@pytest.mark.parametrize("seed", range(3))
def test_a_cycle_with_one_link_50_m_too_long_names_the_link(seed):
    """ref-A-B with every A-B range 50 m too long at sigma 1 m: before `ok` for both A and B.
    (With sigma estimated the same data fit at sigma ~5 m, residuals 5-10 m: nothing to detect.)"""
    problem, _ = random_network(np.random.default_rng(seed), {"A": 10, "B": 10}, {("A", "B"): 6}, sigma_m=1.0)
    link = (problem.a_index >= 0) & (problem.b_index >= 0)
    bad = _with(problem, range_m=problem.range_m + 50.0 * link)
    result = solve_network(bad, NetworkParams(workers=1))
    for name in ("A", "B"):
        agent = result.agents[name]
        assert agent.status == Status.INCONSISTENT, (name, agent.status, agent.status_reason)
        assert any(f"row {int(k)} to " in agent.status_reason for k in np.flatnonzero(link)), agent.status_reason


@pytest.mark.parametrize("seed", range(3))
def test_one_wrong_link_with_sigma_estimated_is_named(seed):
    """Sigma estimated: one A-B range 300 m too long stands out of the residuals' robust sigma."""
    problem, _ = random_network(np.random.default_rng(seed), {"A": 12, "B": 12}, {("A", "B"): 8}, sigma_m=1.0, give_sigma=False)
    k = int(np.flatnonzero((problem.a_index >= 0) & (problem.b_index >= 0))[3])
    ranges = problem.range_m.copy()
    ranges[k] += 300.0
    result = solve_network(_with(problem, range_m=ranges), NetworkParams(workers=1))
    flagged = [a for a in result.agents.values() if a.status == Status.INCONSISTENT]
    assert flagged and all(f"row {k} to " in a.status_reason for a in flagged), {n: a.status_reason for n, a in result.agents.items()}


def test_a_network_that_fits_stays_ok():
    """The fit test leaves a correct network alone (sigma given and estimated)."""
    for give_sigma in (True, False):
        problem, _ = random_network(np.random.default_rng(5), {"A": 12, "B": 12}, {("A", "B"): 8}, sigma_m=1.0, give_sigma=give_sigma)
        result = solve_network(problem, NetworkParams(workers=1))
        assert all(a.status == Status.OK for a in result.agents.values()), {n: a.status_reason for n, a in result.agents.items()}


def test_a_swarm_with_ten_percent_nlos_ranges_is_not_ok():
    """12 agents in a ring (12 reference ranges each, 6 to each neighbour), sigma 2 m given, 10 % of
    the ranges 20-150 m long (NLOS): before most agents came out `ok` at tens of metres of error."""
    rng = np.random.default_rng(3)
    problem, _ = random_network(rng, {f"u{i}": 12 for i in range(12)}, {(f"u{i}", f"u{(i + 1) % 12}"): 6 for i in range(12)}, sigma_m=2.0)
    ranges = problem.range_m.copy()
    nlos = rng.choice(len(ranges), size=len(ranges) // 10, replace=False)
    ranges[nlos] += rng.uniform(20.0, 150.0, size=len(nlos))
    result = solve_network(_with(problem, range_m=ranges), NetworkParams(workers=1))
    assert not any(a.status == Status.OK for a in result.agents.values())


def test_the_branch_search_leaves_a_star_and_a_settled_chain_as_they_were(rng):
    """A star has no links (nothing to search); in a chain that the joint LM settled on the truth's
    branch the search finds no lower minimum: with and without it the answers are the same."""
    star, _ = random_network(rng, {f"uav{i}": 12 for i in range(4)}, sigma_m=2.0)
    chain, _ = random_network(rng, {"A": 15, "C": 12}, {("A", "B"): 15, ("C", "B"): 10}, sigma_m=2.0)
    for problem in (star, chain):
        on, off = solve_network(problem, SERIAL), solve_network(problem, NetworkParams(workers=1, branch_search=False))
        assert "branch_search" in on.timings_s and "branch_search" not in off.timings_s
        assert on.joint.final_cost == pytest.approx(off.joint.final_cost, rel=1e-12)
        assert not any("local minimum" in w for w in on.warnings)
        for name, agent in on.agents.items():
            assert agent.status == off.agents[name].status, name
            np.testing.assert_allclose(agent.world_t_local, off.agents[name].world_t_local, atol=1e-9)


def test_branch_search_takes_a_flag():
    with pytest.raises(InputError, match="branch_search must be True or False"):
        NetworkParams(branch_search="yes")


def test_joint_cost_from_the_truth_of_a_noise_free_chain_is_zero(rng):
    from fglocal.network.solver import joint_cost_from

    problem, truth = random_network(rng, {"A": 15}, {("A", "B"): 15})
    cost, poses = joint_cost_from(problem, truth)
    assert cost < 1e-12
    assert geodesic_angle_rad(poses["B"][0], truth["B"][0]) < NOISE_FREE_ROTATION_RAD
