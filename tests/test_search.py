import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from fglocal import InitialEstimate, Pose6, SearchSettings, SolveParams, Status, solve_agent
from fglocal.core.normalization import Normalization
from fglocal.core.so3 import geodesic_angle_rad, project_to_so3, random_rotations
from fglocal.initialization.starts import mirror_of, plane_reflection, translation_given_rotation
from fglocal.pipeline.ambiguity import likelihood_ratio_close
from fglocal.pipeline.lm import RefineSettings
from fglocal.pipeline.refine import AgentGraph, refine_lm
from fglocal.pipeline.search import search
from tests.sampling import random_problem, random_rotation
from tests.scripts_loader import load_script
from tests.tolerances import POLISH_SIGMA

seeds = st.integers(0, 2**32 - 1)


@given(seeds)
def test_translation_given_the_true_rotation_is_exact(seed):
    problem, rot, trans = random_problem(np.random.default_rng(seed), 9)
    norm = Normalization.for_problem(problem)
    t_n = translation_given_rotation(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m, rot)
    np.testing.assert_allclose(norm.translation_from_normalized(rot, t_n), trans, atol=1e-6 * np.linalg.norm(trans))
    stacked = translation_given_rotation(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m, np.stack([rot, rot]))
    np.testing.assert_allclose(stacked[1], t_n)


def test_mirror_of_planar_trajectories_keeps_every_range(rng):
    ref = np.c_[rng.uniform(-800, 800, (10, 2)), np.full(10, 100.0)]  # flat reference
    local = np.c_[rng.uniform(-500, 500, (10, 2)), np.full(10, -20.0)]  # flat agent
    rot, trans = random_rotation(rng), rng.normal(scale=500, size=3)
    mirrored_rot, mirrored_t = mirror_of(rot, trans, plane_reflection(ref), plane_reflection(local))
    assert np.allclose(mirrored_rot @ mirrored_rot.T, np.eye(3)) and np.linalg.det(mirrored_rot) == pytest.approx(1.0)
    before = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    after = np.linalg.norm(local @ mirrored_rot.T + mirrored_t - ref, axis=1)
    np.testing.assert_allclose(after, before, rtol=1e-12)
    assert np.linalg.norm(mirrored_t - trans) > 1.0  # a genuinely different transform


def test_batched_helpers_match_the_single_ones(rng):
    rotations = random_rotations(rng, 500)
    assert np.allclose(np.einsum("kji,kjl->kil", rotations, rotations), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rotations), 1.0)
    assert abs(rotations[:, 2, 2].mean()) < 0.1  # uniform: E[r33] = 0
    matrices = rng.normal(size=(20, 3, 3))
    np.testing.assert_allclose(project_to_so3(matrices), np.stack([project_to_so3(m) for m in matrices]), atol=1e-12)
    singular = np.zeros((2, 3, 3))
    singular[:, 0, 0] = 1.0  # rank 1: det(U V^T) may come out 0 or -1; the result must still be a rotation
    assert np.allclose(np.linalg.det(project_to_so3(singular)), 1.0)


def test_likelihood_ratio_test():
    assert likelihood_ratio_close(10.0, 10.0, 20, False, 0.95) == (True, 1.0)
    close, p = likelihood_ratio_close(10.0, 10.0 + 0.5 * stats.chi2.ppf(0.95, 6) + 0.01, 20, False, 0.95)
    assert not close and p == pytest.approx(0.05, abs=0.002)
    close, p = likelihood_ratio_close(10.0, 10.0 + 0.5 * stats.chi2.ppf(0.95, 6) - 0.01, 20, False, 0.95)
    assert close
    # sigma estimated: F(6, N - 6) on the ratio of the cost increase to the residual variance
    statistic = stats.f.ppf(0.95, 6, 14)
    cost_best = 7.0  # SSR = 14, variance = 1
    assert not likelihood_ratio_close(cost_best, cost_best + 3.0 * statistic + 0.01, 20, True, 0.95)[0]
    assert likelihood_ratio_close(cost_best, cost_best + 3.0 * statistic - 0.01, 20, True, 0.95)[0]


def _search(problem, params=SolveParams()):
    norm = params.model.normalization(problem)
    init = params.model.initial_starts(problem, norm, norm.apply(problem), params)
    return search(params.model, list(init.starts), norm, norm.apply(problem), params.search, params.estimate_bias)


def test_search_is_deterministic(rng):
    problem, *_ = random_problem(rng, 8, sigma_m=3.0)
    a, b = _search(problem), _search(problem)
    assert a.num_starts == b.num_starts > 50
    assert [m.screen_cost for m in a.candidates] == [m.screen_cost for m in b.candidates]
    assert isinstance(SolveParams().model, Pose6)


def _brute_force_cost(problem, starts, rng):
    graph = AgentGraph(problem, "6dof", problem.sigma_m)
    norm = Normalization.for_problem(problem)
    best = np.inf
    for rot in random_rotations(rng, starts):
        t_n = translation_given_rotation(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m, rot)
        refinement, _ = refine_lm(problem, InitialEstimate(rot, norm.translation_from_normalized(rot, t_n), "given"), RefineSettings(), graph)
        best = min(best, refinement.final_cost)
    return best


def test_success_rate_on_seeded_random_problems():
    """The pipeline reaches the best of a 100-start brute force on (almost) every problem,
    where the paper's single rounding does not."""
    misses, paper_misses, trials = 0, 0, 0
    for seed in range(16):
        for n, sigma in ((7, 0.0), (8, 5.0), (10, 20.0)):
            rng = np.random.default_rng(1000 + seed)
            problem, *_ = random_problem(rng, n, sigma_m=sigma)
            best = min(_brute_force_cost(problem, 100, rng), np.inf)
            ours = solve_agent(problem).refinement.final_cost
            paper = solve_agent(problem, SolveParams(search=SearchSettings(enabled=False))).refinement.final_cost
            tolerance = 1e-6 * best + 1e-16
            misses += ours > best + tolerance
            paper_misses += paper > best + tolerance
            trials += 1
    assert misses <= 1, f"{misses} of {trials} problems missed the global minimum"
    assert paper_misses >= misses  # the search never does worse than the single rounding it includes


@settings(max_examples=10)
@given(seeds)
def test_the_search_never_loses_the_papers_minimum(seed):
    problem, *_ = random_problem(np.random.default_rng(seed), 7, sigma_m=10.0)
    ours = solve_agent(problem)
    paper = solve_agent(problem, SolveParams(search=SearchSettings(enabled=False)))
    assert ours.refinement.final_cost <= paper.refinement.final_cost * (1 + 1e-9) + 1e-12


def _adaptive_cells():
    """Seeded problems at N = 7 and N = 30 (sigma known)."""
    out = []
    for seed in range(12):
        for n in (7, 30):
            problem, *_ = random_problem(np.random.default_rng(4000 + seed), n, sigma_m=2.0)
            out.append(problem)
    return out


def test_the_adaptive_search_reaches_what_the_full_search_reaches():
    """Stopping at the primary starts never costs the global minimum nor an alternative on a seeded set."""
    stopped = 0
    for problem in _adaptive_cells():
        adaptive = solve_agent(problem, SolveParams(region=None))
        full = solve_agent(problem, SolveParams(region=None, search=SearchSettings(adaptive=False)))
        assert adaptive.cost <= full.cost * (1 + 1e-6) + 1e-9
        assert len(adaptive.alternatives) == len(full.alternatives) and adaptive.status == full.status
        stopped += adaptive.num_starts < full.num_starts
    assert stopped >= 6  # it does stop early on the tight, unambiguous ones


def test_adaptive_search_screens_every_start_when_the_sdp_is_not_trusted():
    problem, *_ = random_problem(np.random.default_rng(1), 7, sigma_m=2.0)  # N = 7: never trusted
    model = Pose6()
    norm = model.normalization(problem)
    data = norm.apply(problem)
    init = model.initial_starts(problem, norm, data, SolveParams())
    assert not init.confident
    outcome = search(model, list(init.starts), norm, data, SearchSettings(), False, init.confident)
    assert outcome.num_starts == len(init.starts) and outcome.escalated
    primary = [s for s in init.starts if s.primary]
    trusting = search(model, list(init.starts), norm, data, SearchSettings(), False, True, unambiguous=lambda c: True)
    assert trusting.num_starts in (len(primary), len(init.starts))


def test_starts_of_one_basin_are_one_candidate(rng):
    """The screen stops at the basin (1e-6): its starts are clustered at the basin thresholds, so a
    flat valley's copies do not crowd the other basins out of the polish."""
    problem, *_ = random_problem(rng, 10, sigma_m=5.0)
    model = Pose6()
    norm = model.normalization(problem)
    data = norm.apply(problem)
    init = model.initial_starts(problem, norm, data, SolveParams())
    outcome = search(model, list(init.starts), norm, data, SearchSettings(adaptive=False), False)
    for i, a in enumerate(outcome.candidates):
        for b in outcome.candidates[i + 1:]:
            t_a = norm.translation_to_normalized(a.world_R_local, a.world_t_local)
            t_b = norm.translation_to_normalized(b.world_R_local, b.world_t_local)
            assert geodesic_angle_rad(a.world_R_local, b.world_R_local) >= SearchSettings().basin_rotation_rad or \
                np.linalg.norm(t_a - t_b) >= SearchSettings().basin_translation_rel


@pytest.mark.parametrize("model_name, free_bias", [("6dof", False), ("6dof", True), ("4dof", False)])
def test_the_compiled_screen_reaches_the_numpy_screens_minima(model_name, free_bias):
    """Same step, damping and stop in numba and in numpy: the same best minimum on seeded problems."""
    from fglocal.models import get_model
    from fglocal.pipeline.search import screen

    model = get_model(model_name)
    for seed in range(6):
        problem, *_ = random_problem(np.random.default_rng(500 + seed), 12, sigma_m=3.0)
        norm = model.normalization(problem)
        data = norm.apply(problem)
        init = model.initial_starts(problem, norm, data, SolveParams(model=model))
        rot = np.stack([s.rotation for s in init.starts])
        t = np.stack([s.translation_n for s in init.starts])
        biases = np.zeros(len(rot)) if free_bias else None
        args = (model, rot, t, biases, data.ref, data.local, data.ranges, data.weights, 100, free_bias)
        numpy_rot, _, _, numpy_cost, _ = screen(*args, rel_tol=1e-10, compiled=False)
        numba_rot, _, _, numba_cost, _ = screen(*args, rel_tol=1e-10, compiled=True)
        assert numba_cost.min() == pytest.approx(numpy_cost.min(), rel=1e-6)
        assert geodesic_angle_rad(numba_rot[np.argmin(numba_cost)], numpy_rot[np.argmin(numpy_cost)]) < 1e-4
        np.testing.assert_allclose(np.einsum("kij,kil->kjl", numba_rot, numba_rot), np.broadcast_to(np.eye(3), numba_rot.shape), atol=1e-12)


def _polish_cells():
    """Seeded problems for the two polish engines: 6 DOF at N = 7 / 12 / 30 and low to high noise,
    4 DOF with a range bias, planar with bias and scale (tests/test_regions' generator)."""
    bench = load_script("bench_coverage")
    out = []
    for seed in range(6):
        for n, sigma in ((7, 20.0), (12, 5.0), (30, 1.0)):
            problem, *_ = random_problem(np.random.default_rng(7000 + seed), n, sigma_m=sigma)
            out.append((problem, SolveParams()))
        problem, _ = bench.make_problem(np.random.default_rng(7100 + seed), 12, 20.0, "4dof", True)
        out.append((problem, SolveParams(model="4dof", estimate_bias=True)))
        problem, _ = bench.make_problem(np.random.default_rng(7200 + seed), 15, 30.0, "planar", True)
        out.append((problem, SolveParams(model="planar", estimate_bias=True, estimate_scale=True)))
    return out


def test_the_compiled_polish_reaches_the_gtsam_polish_minima():
    """Converging every basin with the compiled LM and then refining the best with gtsam never ends
    at a higher cost than gtsam LM from every basin, and where gtsam converges to an unambiguous
    minimum it gives the same minimum and status; the reported step is gtsam's. (Where gtsam stops
    at its iteration cap, crawling along a flat valley - 4 DOF with a range bias at N = 12 - the two
    stop at different points of the valley, and the compiled one's is the lower.)"""
    import dataclasses

    compared = 0
    for problem, params in _polish_cells():
        compiled = solve_agent(problem, params)
        reference = solve_agent(problem, dataclasses.replace(params, search=dataclasses.replace(params.search, polish_engine="gtsam")))
        assert compiled.cost <= reference.cost * (1 + 1e-9) + 1e-9
        assert compiled.refinement.method == reference.refinement.method  # gtsam's LM took the last step
        if not (reference.refinement.converged and reference.status in (Status.OK, Status.WEAK)):  # one minimum
            continue
        compared += 1
        assert compiled.status == reference.status and not compiled.alternatives
        assert compiled.cost == pytest.approx(reference.cost, rel=1e-9, abs=1e-9)
        # LM stops on the cost's relative change, so the two starts leave a weak direction apart by a
        # tiny fraction of its own 1-sigma
        sigmas = reference.world_sigmas
        assert np.degrees(geodesic_angle_rad(compiled.world_R_local, reference.world_R_local)) <= POLISH_SIGMA * np.linalg.norm(sigmas.rotation_sigma_deg)
        assert np.all(np.abs(compiled.waypoints_world_m - reference.waypoints_world_m) <= POLISH_SIGMA * sigmas.waypoint_sigma_m + 1e-9)
    assert compared >= 15


def test_the_polish_engine_is_checked():
    from fglocal.errors import InputError

    with pytest.raises(InputError, match="polish_engine"):
        SolveParams(search=SearchSettings(polish_engine="scipy"))
