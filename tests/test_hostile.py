"""Every promise kept under hostile input (issue 15), at the library level: networks report the
same ambiguity as single agents, the goodness-of-fit test, impossible ranges named as such, wrong
types and values refused with fglocal's own errors, bounded work on huge problems."""

import numpy as np
import pytest
from scipy import stats

import fglocal
from fglocal import FglocalError, InputError, NetworkProblem, RangeProblem, SolveParams, Status, solve, solve_agent, solve_network
from fglocal.pipeline.consistency import FIT_LEVEL, triangle_violations
from tests.sampling import random_problem


def test_a_network_reports_the_ambiguity_of_its_star():
    """The same agents solved as a star and as one network (joint graph): the same statuses and
    alternatives (on the old code every network agent came out ok with no alternative)."""
    star = fglocal.simulate(8, sigma_m=1.0, seed=3, agents=10).star
    alone = solve(star)
    joint = solve_network(NetworkProblem.from_star(star), fglocal.NetworkParams(workers=1))
    ambiguous = [name for name, r in alone.agents.items() if r.status == Status.AMBIGUOUS]
    assert ambiguous  # the constructed case has some
    for name, r in alone.agents.items():
        assert joint.agents[name].status == r.status, name
        assert len(joint.agents[name].alternatives) == len(r.alternatives), name
        assert joint.agents[name].status != Status.OK or not r.alternatives


def test_an_agent_localized_through_an_ambiguous_one_is_not_ok():
    star = fglocal.simulate(8, sigma_m=1.0, seed=3, agents=10).star
    alone = solve(star)
    name = next(n for n, r in alone.agents.items() if r.status == Status.AMBIGUOUS)
    first = star.agents[name]
    # a new agent "z" that sees the reference 3 times and the ambiguous agent 9 times: round 1, via it
    rng = np.random.default_rng(0)
    a_point = np.vstack([first.ref_position_m[:3], first.local_position_m[:8], first.local_position_m[:1]])
    local_z = rng.normal(scale=300.0, size=(12, 3))
    problem = NetworkProblem.from_star(star)
    world = alone.agents[name].waypoints_world_m
    targets = np.vstack([first.ref_position_m[:3], world[:8], world[:1]])
    z_world = local_z + np.array([400.0, -300.0, 50.0]) + world.mean(axis=0)
    ranges = np.linalg.norm(z_world - targets, axis=1)
    ends = ["ref"] * 3 + [name] * 9
    extended = NetworkProblem(a=list(problem.a) + ends, b=list(problem.b) + ["z"] * 12,
                              a_point_m=np.vstack([problem.a_point_m, a_point]), b_point_m=np.vstack([problem.b_point_m, local_z]),
                              range_m=np.concatenate([problem.range_m, ranges]), sigma_m=np.concatenate([problem.sigma_m, np.ones(12)]))
    result = solve_network(extended, fglocal.NetworkParams(workers=1))
    assert result.localization["z"].round == 1 and name in result.localization["z"].via
    z = result.agents["z"]
    assert z.status == Status.AMBIGUOUS and any(f.code == fglocal.Code.AMBIGUOUS_VIA for f in z.findings), z.status_reason


@pytest.mark.parametrize("ratio", [0.25, 0.5, 1.0, 2.0, 4.0, 10.0])
def test_goodness_of_fit_against_the_given_sigma(ratio):
    """Over 24 seeded problems (N = 20, 14 dof) with true sigma 10 m and a given sigma 10 m * ratio,
    the rejections of the two-sided chi-square test (99.9 %) match its power:
    P(chi2_14 > q_hi ratio^2) + P(chi2_14 < q_lo ratio^2) with q_hi, q_lo its 99.95 % and 0.05 %
    quantiles: 1.000 at ratio 0.25, 0.80 at 0.5 (band: at least 14 of 24, 2.8 sd below the mean),
    0.001 when right, 0.30 at 2 (band: 1-13 of 24, 2.7 sd either side), 1.000 at 4 and 10 (a sigma far too large: before
    the test was one-sided and 10x passed as ok with chi-square 0.19, p = 1.0)."""
    rejected, trials = 0, 24
    for seed in range(trials):
        problem, *_ = random_problem(np.random.default_rng(seed), 20, sigma_m=10.0)
        result = solve_agent(problem.with_sigma(10.0 * ratio))
        assert result.fit is not None and result.fit.dof == 14
        assert result.fit.statistic == pytest.approx(np.sum((result.residuals_m / (10.0 * ratio)) ** 2))
        if result.fit.rejected:
            rejected += 1
            assert result.status == Status.INCONSISTENT
            assert ("looks too small" if ratio < 1.0 else "looks too large") in result.status_reason
            assert result.world_R_local is not None  # the pose stands; its covariance is flagged
    alpha = (1.0 - FIT_LEVEL) / 2.0
    power = stats.chi2.sf(stats.chi2.ppf(1.0 - alpha, 14) * ratio**2, 14) + stats.chi2.cdf(stats.chi2.ppf(alpha, 14) * ratio**2, 14)
    if ratio in (0.25, 4.0, 10.0):
        assert power > 0.999 and rejected == trials
    elif ratio == 0.5:
        assert 0.78 < power < 0.82 and rejected >= 14
    elif ratio == 2.0:
        assert 0.28 < power < 0.32 and 1 <= rejected <= 13
    else:
        # P(reject) = 0.001 per trial when the sigma is right
        assert power == pytest.approx(0.001) and rejected == 0


def test_the_fit_tests_false_alarm_rate_stays_near_its_level():
    """Statistical: 300 seeded problems (N = 20, 14 dof; 6-DOF, 4-DOF, planar alike) solved with
    their true sigma: each side of the two-sided test rejects with probability 0.0005, so the
    count of rejections is Binomial(300, 0.001), mean 0.3; band: at most 3 (P(X >= 4) = 2.6e-4).
    A lower tail that fired on the nonlinear fit's slightly small residuals would exceed it."""
    from tests.test_planar import ground_problem

    rejected = 0
    for seed in range(300):
        rng = np.random.default_rng(1000 + seed)
        if seed % 3 == 2:
            problem, *_ = ground_problem(rng, n=17, sigma_m=0.3)  # 17 - 3 = 14 dof
            params = SolveParams(model="planar", region=None)
        else:
            problem, *_ = random_problem(rng, 20, sigma_m=10.0)
            params = SolveParams(region=None)
        result = solve_agent(problem, params)
        assert result.fit is not None and result.fit.dof == 14
        rejected += result.fit.rejected
    assert stats.binom.sf(3, 300, 1.0 - FIT_LEVEL) < 3e-4 and rejected <= 3


def test_the_suggested_sigma_is_the_residual_sigma():
    problem, *_ = random_problem(np.random.default_rng(7), 30, sigma_m=15.0)
    result = solve_agent(problem.with_sigma(1.0))
    assert result.status == Status.INCONSISTENT
    assert result.fit.suggested_sigma_m == pytest.approx(np.sqrt(np.sum(result.residuals_m**2) / 24))
    assert 9.0 < result.fit.suggested_sigma_m < 20.0 and f"{result.fit.suggested_sigma_m:.3g} m" in result.status_reason
    assert result.fit.p_value < 1e-6 and result.fit.side == "too_small"
    assert result.fit.p_value == pytest.approx(2.0 * stats.chi2.sf(result.fit.statistic, 24), rel=1e-6, abs=1e-300)  # two-sided


def test_sigma_estimated_has_no_fit_test():
    problem, *_ = random_problem(np.random.default_rng(7), 30, sigma_m=15.0, give_sigma=False)
    assert solve_agent(problem).fit is None


@pytest.mark.parametrize("sigma", [1e-300, 1e-12, 0.0, -1.0])
def test_non_physical_sigma_is_refused(sigma):
    problem, *_ = random_problem(np.random.default_rng(1), 10, sigma_m=1.0)
    with pytest.raises(InputError, match="sigma_m"):
        problem.with_sigma(sigma)


def test_one_gross_range_is_named_not_blamed_on_the_geometry():
    problem, *_ = random_problem(np.random.default_rng(2), 15, sigma_m=1.0)
    ranges = problem.range_m.copy()
    ranges[6] += 1e6
    bad = RangeProblem(problem.ref_position_m, problem.local_position_m, ranges, sigma_m=1.0)
    result = solve_agent(bad)
    assert result.status == Status.INCONSISTENT and "rows from 0: 6" in result.status_reason and "--robust" in result.status_reason
    assert "flight pattern" not in result.status_reason and result.world_R_local is None
    robust = solve_agent(bad, SolveParams(robust="tukey"))
    assert robust.status == Status.OK and robust.outliers[6] and sum(robust.outliers) == 1


def test_ranges_breaking_the_triangle_inequality_are_inconsistent():
    rng = np.random.default_rng(4)
    problem, *_ = random_problem(rng, 12, sigma_m=2.0)
    swapped = problem.range_m.copy()
    swapped[[0, 11]] = swapped[[11, 0]] + np.array([3000.0, -0.5 * swapped[0]])  # no rigid motion explains these
    bad = RangeProblem(problem.ref_position_m, problem.local_position_m, np.abs(swapped) + 1.0, sigma_m=2.0)
    flags, excess = triangle_violations(bad, 2.0)
    assert flags[0] and excess[0] > 100
    assert solve_agent(bad).status == Status.INCONSISTENT
    clean_flags, _ = triangle_violations(problem, 2.0)
    assert not clean_flags.any()


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("sigma_m", [2.0, None])  # sigma given: the fit test (the pose kept); estimated: the pair named
def test_one_pair_breaking_the_triangle_inequality_by_500_m_is_inconsistent(seed, sigma_m):
    """Range 0 made 500 m longer than range 1 plus everything their displacements allow: no
    transform explains both. Before, with sigma estimated: `ambiguous` (seeds 0, 4) or `ok` (2, 5),
    the one violated pair being fewer than half of range 0's anchors."""
    problem, *_ = random_problem(np.random.default_rng(seed), 12, sigma_m=2.0)
    ranges = problem.range_m.copy()
    slack = np.linalg.norm(problem.ref_position_m[0] - problem.ref_position_m[1]) + np.linalg.norm(problem.local_position_m[0] - problem.local_position_m[1])
    ranges[0] = ranges[1] + slack + 500.0
    result = solve_agent(RangeProblem(problem.ref_position_m, problem.local_position_m, ranges, sigma_m=sigma_m))
    assert result.status == Status.INCONSISTENT, result.status_reason
    if sigma_m is None:
        assert any(f.code == fglocal.Code.INCONSISTENT_RANGES for f in result.findings) and "row" in result.status_reason
        assert result.world_R_local is None


@pytest.mark.parametrize("value", [1e20, 1e156, -1e10])
def test_huge_numbers_are_refused_with_the_field(value):
    problem, *_ = random_problem(np.random.default_rng(1), 10, sigma_m=1.0)
    ranges = problem.range_m.copy()
    ranges[3] = abs(value)
    with pytest.raises(InputError, match="range_m at measurement 3"):
        RangeProblem(problem.ref_position_m, problem.local_position_m, ranges)
    ref = problem.ref_position_m.copy()
    ref[2, 1] = value
    with pytest.raises(InputError, match="ref_position_m at measurement 2"):
        RangeProblem(ref, problem.local_position_m, problem.range_m)


@pytest.mark.parametrize("field, value, message", [
    ("range_m", np.full(10, 100.0) + 1j, "complex"),
    ("range_m", np.ones(10, bool), "booleans"),
    ("sigma_m", "5", "numeric"),
    ("ref_position_m", [["a", "b", "c"]] * 10, "numeric"),
    ("sigma_m", np.ones(10) * (1 + 1j), "complex"),
])
def test_wrong_types_are_refused(field, value, message):
    problem, *_ = random_problem(np.random.default_rng(1), 10, sigma_m=1.0)
    kwargs = {"ref_position_m": problem.ref_position_m, "local_position_m": problem.local_position_m, "range_m": problem.range_m, field: value}
    with pytest.raises(InputError, match=message):
        RangeProblem(**kwargs)


@pytest.mark.parametrize("call", [
    lambda: solve_agent([1, 2, 3]),
    lambda: solve_agent(None),
    lambda: solve({"a": 1}),
    lambda: solve_network("links.csv"),
    lambda: fglocal.read_measurements_csv(None),
    lambda: fglocal.read_links_csv(3),
    lambda: solve_agent(random_problem(np.random.default_rng(1), 10)[0], "fast"),
    lambda: solve_agent(random_problem(np.random.default_rng(1), 10)[0], initial="identity"),
    lambda: SolveParams(model="5dof"),
    lambda: SolveParams(robust="lasso"),
    lambda: fglocal.simulate("ten", sigma_m=1.0),
])
def test_library_entry_points_raise_fglocal_errors(call):
    with pytest.raises(FglocalError):
        call()


def test_a_far_local_origin_does_not_double_the_minimum(rng):
    problem, *_ = random_problem(rng, 12, sigma_m=2.0)
    far = RangeProblem(problem.ref_position_m, problem.local_position_m + 3e7, problem.range_m, sigma_m=2.0)
    near_result, far_result = solve_agent(problem), solve_agent(far)
    assert far_result.status == near_result.status and len(far_result.alternatives) == len(near_result.alternatives)
