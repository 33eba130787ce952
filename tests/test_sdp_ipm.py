"""fglocal's interior-point SDP solver (fglocal.initialization.sdp_ipm) against the reference,
cvxpy + Clarabel (``SdpSettings(solver="cvxpy")``, or fresh cvxpy problems for cases the compiled
relaxation cannot express).

What is asserted, and why X is not compared to 1e-6 (measured while it was built):

* objective: |<P, X_fast> - <P, X_cvxpy>| <= 1e-6 on every seeded case (seen: <= ~1e-7);
* X is feasible (|A(X) - b| <= 1e-7, eigenvalues >= -1e-9) and optimal, so the objective check
  is meaningful;
* X agreement: on these problems X is determined only to about 1e-5..1e-2 by a 1e-8
  tolerance: Clarabel's own X moves by up to 3e-2 between tol 1e-8 and 1e-10
  (accuracy_study.py), because the optimal face is degenerate (P has eigenvalues down to 1e-7 on
  smooth trajectories; X - X* shrinks like sqrt(mu)). So X is compared to cvxpy with a loose
  bound, and against the *exact* optimum x x^T where that is known (noise-free, tight relaxation)
  with bounds taken from the measurements, for the fast solver at 1e-8 and at 1e-10;
* the rank-1 rounding gives the same rotation on well-posed problems;
* degenerate, infeasible and unbounded cases report the right status (never raise).
"""

from __future__ import annotations

import warnings
from functools import cache

import cvxpy as cp
import numpy as np
import pytest

from fglocal.core.normalization import Normalization
from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import geodesic_angle_rad, project_to_so3
from fglocal.initialization import sdp_ipm as fs
from fglocal.initialization.lifting import ConstraintSet, constraint_matrices, theta_from_pose
from fglocal.initialization.sdp import SdpSettings, compiled_sdp, lifted_cost
from fglocal.network.simulation import random_pair
from tests.tolerances import IPM_KERNEL_OBJECTIVE_REL, IPM_KERNEL_X_ABS, KERNEL_REL


def pair_problem(seed: int, n: int, snr_db: float | None = None, coplanar: bool = False, give_sigma: bool = False):
    """(P, x_true (17,), problem, R) for random_pair(rng, n); noise sigma = mean(d) / 10^(SNR/20).
    ``coplanar`` sets every z (both trajectories) to a constant. P is built as sdp_initialize does."""
    rng = np.random.default_rng(seed)
    ref, local, rot, t = random_pair(rng, n)
    if coplanar:
        ref, local = ref.copy(), local.copy()
        ref[:, 2], local[:, 2] = ref[0, 2], local[0, 2]
    d = np.linalg.norm(local @ rot.T + t - ref, axis=1)
    sigma = None
    if snr_db is not None:
        s = d.mean() / 10 ** (snr_db / 20)
        d = np.maximum(np.abs(d + rng.normal(scale=s, size=n)), 1e-3)
        sigma = np.full(n, s) if give_sigma else None
    problem = RangeProblem(ref, local, d, sigma_m=sigma)
    norm = Normalization.for_problem(problem)
    x_true = np.r_[theta_from_pose(rot, norm.translation_to_normalized(rot, t)), 1.0]
    return lifted_cost(problem, norm), x_true, problem, rot

warnings.filterwarnings("ignore", message="Solution may be inaccurate")

NS = (7, 10, 30, 100)
SNRS = (None, 60.0, 40.0, 20.0, 10.0)
SEEDS = (0, 1)
CASES = [(n, snr, seed) for n in NS for snr in SNRS for seed in SEEDS]
OBJ_TOL = 1e-6
FEAS_TOL = 1e-7
E = np.zeros((17, 17))
E[16, 16] = 1.0


def _id(case):
    n, snr, seed = case
    return f"N{n}-{'inf' if snr is None else int(snr)}dB-s{seed}"


@cache
def problem(n, snr, seed, give_sigma=False, coplanar=False):
    return pair_problem(7000 + 100 * n + 10 * seed + (0 if snr is None else int(snr)), n, snr, coplanar=coplanar,
                        give_sigma=give_sigma)


def cvxpy_solve(p, constraints=ConstraintSet.EXTENDED, rlt=False):
    """base's compiled path with its default (Clarabel) settings; X copied (cvxpy reuses buffers)."""
    x, status, _ = compiled_sdp(SdpSettings(constraints=constraints, rlt=rlt, solver="cvxpy")).solve(p)
    return (None if x is None else np.array(x)), status


def fresh_cvxpy(p, mats, rhs):
    """A fresh cvxpy problem for cases base's CompiledSdp cannot express (added constraints)."""
    x = cp.Variable((17, 17), PSD=True)
    prob = cp.Problem(cp.Minimize(cp.trace(p @ x)), [cp.trace(a @ x) == v for a, v in zip(mats, rhs)])
    prob.solve(solver=cp.CLARABEL)
    return x.value, prob.status, prob.value


def assert_feasible(x, st=None, rlt=False):
    st = st or fs.relaxation_structure("extended", rlt)
    resid = st.a_flat @ x.ravel() - st.b
    assert np.abs(resid).max() <= FEAS_TOL
    ev = np.linalg.eigvalsh(x)
    assert ev[0] >= -1e-9 * max(1.0, ev[-1])
    # the dropped redundant row C11 holds too
    assert abs(np.sum(constraint_matrices(ConstraintSet.EXTENDED)[10] * x)) <= FEAS_TOL
    if rlt:
        g = np.sum(st.u * (x @ st.v), axis=0)
        assert g.min() >= -FEAS_TOL


def leading_rotation(x):
    w, v = np.linalg.eigh((x + x.T) / 2)
    lead = v[:, -1] * np.sqrt(max(w[-1], 0.0))
    theta = lead[:16] / lead[16]
    return project_to_so3(theta[:9].reshape(3, 3)), w[-2] / w[-1]


# ---------------------------------------------------------------------------------------------
# agreement with base's cvxpy + Clarabel path


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_objective_agrees_with_cvxpy_and_x_is_feasible(case):
    p, *_ = problem(*case)
    x_ref, status_ref = cvxpy_solve(p)
    sol = fs.solve_relaxation(p)
    assert status_ref == "optimal"
    assert sol.status == "optimal", sol.detail
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    assert abs(np.sum(p * sol.X) - sol.primal_objective) <= 1e-12 * max(1.0, abs(sol.primal_objective))
    assert sol.gap <= 1e-7
    assert_feasible(sol.X)
    # loose: X is not determined better than ~3e-2 by tol 1e-8 on these problems (module docstring)
    assert np.abs(sol.X - x_ref).max() <= 5e-2


@pytest.mark.parametrize("case", [c for c in CASES if c[1] is not None and c[2] == 0], ids=_id)
def test_per_range_weights(case):
    """sigma given (sdp_initialize weights each lifted row by sigma_min / sigma)."""
    _, _, prob, _ = problem(*case, give_sigma=True)
    rng = np.random.default_rng(case[0])
    sigma = prob.sigma_m * rng.uniform(0.5, 2.0, size=len(prob.sigma_m))
    weighted = type(prob)(prob.ref_position_m, prob.local_position_m, prob.range_m, sigma_m=sigma)
    p = lifted_cost(weighted, Normalization.for_problem(weighted))
    x_ref, _ = cvxpy_solve(p)
    sol = fs.solve_relaxation(p)
    assert sol.status == "optimal"
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    assert_feasible(sol.X)


@pytest.mark.parametrize("constraints", ["paper", "extended"])
@pytest.mark.parametrize("case", [(7, None, 0), (10, 40.0, 1), (30, 20.0, 0), (100, 10.0, 1)], ids=_id)
def test_constraint_sets(case, constraints):
    p, *_ = problem(*case)
    x_ref, _ = cvxpy_solve(p, ConstraintSet(constraints))
    sol = fs.solve_relaxation(p, constraints)
    assert sol.status == "optimal"
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    st = fs.relaxation_structure(constraints)
    assert np.abs(st.a_flat @ sol.X.ravel() - st.b).max() <= FEAS_TOL


@pytest.mark.parametrize("constraints", ["extended", "paper"])
@pytest.mark.parametrize("case", [(7, None, 0), (10, None, 1), (10, 40.0, 0), (30, 20.0, 1), (100, None, 0), (100, 10.0, 0)], ids=_id)
def test_rlt_agrees_with_cvxpy(case, constraints):
    p, *_ = problem(*case)
    x_ref, status_ref = cvxpy_solve(p, ConstraintSet(constraints), rlt=True)
    sol = fs.solve_relaxation(p, constraints, rlt=True)
    assert status_ref == "optimal"
    assert sol.status == "optimal", sol.detail
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    st = fs.relaxation_structure(constraints, True)
    assert np.abs(st.a_flat @ sol.X.ravel() - st.b).max() <= FEAS_TOL
    assert np.sum(st.u * (sol.X @ st.v), axis=0).min() >= -FEAS_TOL
    assert np.linalg.eigvalsh(sol.X)[0] >= -1e-9
    assert np.abs(sol.X - x_ref).max() <= 5e-2


def test_rlt_rows_match_base():
    """The homogenised rank-2 rows are base's four RLT families (duplicates dropped)."""
    st = fs.relaxation_structure("extended", True)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(size=17)
        x[16] = 1.0
        mine = np.sort(np.sum(st.u * (np.outer(x, x) @ st.v), axis=0))
        pairs = [(a, b) for a in range(9) for b in range(a, 9)]
        ra = np.array([x[a] for a, _ in pairs])
        rb = np.array([x[b] for _, b in pairs])
        xab = ra * rb
        base = np.concatenate([xab - ra - rb + 1, xab + ra + rb + 1, -xab + rb - ra + 1, -xab - rb + ra + 1])
        assert len(mine) == len(base) - 9  # family 4 repeats family 3 when a == b
        assert set(np.round(base, 9)) == set(np.round(mine, 9))


# ---------------------------------------------------------------------------------------------
# accuracy of X where the exact optimum is known


TIGHT_CASES = [c for c in CASES if c[1] is None and c[0] >= 10] + [(10, None, s) for s in (2, 3, 4)] + [(30, None, s) for s in (2, 3)]


@pytest.mark.parametrize("case", TIGHT_CASES, ids=_id)
def test_x_near_exact_optimum_when_tight(case):
    """Noise-free with a tight relaxation: X* = x x^T of the true pose is the exact optimum."""
    p, x_true, *_ = problem(*case)
    x_ref, _ = cvxpy_solve(p)
    _, ratio_ref = leading_rotation(x_ref)
    if ratio_ref > 1e-3:
        pytest.skip(f"relaxation not tight here (lambda2/lambda1 = {ratio_ref:.1e})")
    x_star = np.outer(x_true, x_true)
    err_ref = np.abs(x_ref - x_star).max()
    sol8 = fs.solve_relaxation(p)
    sol10 = fs.solve_relaxation(p, tol=1e-10)
    assert sol8.status == "optimal" and sol10.status in fs.SOLVED
    err8 = np.abs(sol8.X - x_star).max()
    err10 = np.abs(sol10.X - x_star).max()
    # bounds from the measurements (accuracy_study.py): at equal tolerance the IPM is on median
    # ~5x closer to X* than Clarabel, never more than ~1e-3 away; at 1e-10 within ~2e-4.
    assert err8 <= max(3.0 * err_ref, 1e-4)
    assert err8 <= 2e-3
    assert err10 <= 3e-4


# ---------------------------------------------------------------------------------------------
# rank-1 rounding


WELL_POSED = [(n, snr, s) for n in (10, 30, 100) for snr in (None, 60.0, 40.0, 20.0) for s in (0, 1, 2)]
_TIGHT_SDP = []


def cvxpy_tight(p):
    """Clarabel through cvxpy at tol 1e-10, on a separate compiled problem (cvxpy's solver cache
    keeps the last call's settings, so base's cached problem must not see these)."""
    from fglocal.initialization.sdp import CompiledSdp

    if not _TIGHT_SDP:
        _TIGHT_SDP.append(CompiledSdp(SdpSettings()))
    sdp = _TIGHT_SDP[0]
    sdp.cost.value = (p + p.T) / 2
    sdp.problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, tol_ktratio=1e-8, max_iter=400)
    return np.array(sdp.X.value)


@pytest.mark.parametrize("case", WELL_POSED, ids=_id)
def test_rank1_rounding_gives_the_same_rotation(case):
    """Leading eigenvector -> R block -> SO(3). Differences to cvxpy at its default tolerance are
    cvxpy's own (it moves by up to 0.3 deg between tol 1e-8 and 1e-10); against the tight
    solution the fast solver is within 0.06 deg at 1e-8 (median 0.006) and 0.03 deg at 1e-10."""
    p, *_ = problem(*case)
    x_ref, _ = cvxpy_solve(p)
    rot_ref, ratio_ref = leading_rotation(x_ref)
    if ratio_ref > 1e-3:
        pytest.skip(f"not well posed: relaxation not tight (lambda2/lambda1 = {ratio_ref:.1e})")
    rot_tight, _ = leading_rotation(cvxpy_tight(p))
    sol = fs.solve_relaxation(p)
    rot, ratio = leading_rotation(sol.X)
    rot10, _ = leading_rotation(fs.solve_relaxation(p, tol=1e-10).X)
    assert ratio < 1e-3
    assert np.degrees(geodesic_angle_rad(rot, rot_ref)) < 0.5
    assert np.degrees(geodesic_angle_rad(rot, rot_tight)) < 0.1
    assert np.degrees(geodesic_angle_rad(rot10, rot_tight)) < 0.05


# ---------------------------------------------------------------------------------------------
# degenerate inputs


@pytest.mark.parametrize("case", [(10, None, 0), (30, None, 1), (30, 40.0, 0), (100, 20.0, 1)], ids=_id)
def test_coplanar_trajectories(case):
    """All z equal in both frames: the lifted system loses rank (rotation about z ambiguous)."""
    p, *_ = problem(*case, coplanar=True)
    x_ref, status_ref = cvxpy_solve(p)
    sol = fs.solve_relaxation(p)
    assert sol.status == "optimal", sol.detail
    assert status_ref in ("optimal", "optimal_inaccurate")
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    assert_feasible(sol.X)


@pytest.mark.parametrize("seed", range(6))
def test_weak_geometry_n7(seed):
    """N = 7, the fewest that generically determine the pose; the relaxation is often not tight."""
    p, *_ = problem(7, None, 10 + seed)
    x_ref, _ = cvxpy_solve(p)
    sol = fs.solve_relaxation(p)
    assert sol.status == "optimal"
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    assert_feasible(sol.X)


def _low_rank_costs():
    rng = np.random.default_rng(11)
    a = rng.normal(size=(5, 17))
    b = rng.normal(size=(1, 17))
    return {"zero": np.zeros((17, 17)), "E": E.copy(), "rank1": b.T @ b, "rank5": a.T @ a / 5,
            "psd_rank16": problem(100, None, 0)[0]}


@pytest.mark.parametrize("name", ["zero", "E", "rank1", "rank5", "psd_rank16"])
def test_low_rank_and_zero_cost(name):
    """X is not unique here (P = 0: every feasible X is optimal), so only status, objective and
    feasibility are compared."""
    p = _low_rank_costs()[name]
    x_ref, status_ref = cvxpy_solve(p)
    sol = fs.solve_relaxation(p)
    assert status_ref == "optimal"
    assert sol.status == "optimal", sol.detail
    assert abs(sol.primal_objective - np.sum(p * x_ref)) <= OBJ_TOL
    assert_feasible(sol.X)


# ---------------------------------------------------------------------------------------------
# infeasible, unbounded, bad input


def _with_extra(extra, value):
    qs = constraint_matrices(ConstraintSet.EXTENDED)
    return [*qs, E, extra], np.r_[np.zeros(len(qs)), 1.0, value]


def _e(i, j):
    m = np.zeros((17, 17))
    m[i, j] = m[j, i] = 1.0
    return m


INFEASIBLE = ["X00 = 2 (row norm 1 and PSD)", "X00 + X11 + X22 = 2 (linear)", "t1 r11 = 5 (PSD bound)"]


def _infeasible(what):
    """(equality matrices, right-hand sides) of an infeasible variant of the relaxation."""
    extra, value = {"X00 = 2 (row norm 1 and PSD)": (_e(0, 0), 2.0),
                    "X00 + X11 + X22 = 2 (linear)": (_e(0, 0) + _e(1, 1) + _e(2, 2), 2.0),
                    "t1 r11 = 5 (PSD bound)": (_e(0, 9) / 2, 5.0)}[what]
    mats, rhs = _with_extra(extra, value)
    if what.startswith("t1"):
        # |X[0, 9]| <= sqrt(X00 X99) with X00 <= 1 and X99 <= X[9..11] trace = X[15, 16]: bounded
        # only through the cost, so add a cap X[15, 16] = 1 to make it infeasible
        mats, rhs = [*mats, _e(15, 16) / 2], np.r_[rhs, 1.0]
    return mats, rhs


@pytest.mark.parametrize("what", INFEASIBLE)
def test_infeasible_is_reported(what):
    mats, rhs = _infeasible(what)
    p = problem(10, 40.0, 0)[0]
    _, status_ref, _ = fresh_cvxpy(p, mats, rhs)
    sol = fs.solve_sdp(p, fs.build_structure(mats, rhs))
    assert status_ref == "infeasible"
    assert sol.status == "infeasible", sol.detail
    assert sol.X is None


def test_feasible_added_constraint_matches_fresh_cvxpy():
    mats, rhs = _with_extra(_e(0, 0), 0.5)
    p = problem(10, 40.0, 0)[0]
    x_ref, status_ref, value_ref = fresh_cvxpy(p, mats, rhs)
    sol = fs.solve_sdp(p, fs.build_structure(mats, rhs))
    assert status_ref == "optimal" and sol.status == "optimal"
    assert abs(sol.primal_objective - value_ref) <= OBJ_TOL
    assert abs(sol.X[0, 0] - 0.5) <= FEAS_TOL


@pytest.mark.parametrize("p", [-np.eye(17), -np.outer(np.eye(17)[15], np.eye(17)[15])], ids=["-I", "-e15e15"])
def test_unbounded_is_reported(p):
    x_ref, status_ref = cvxpy_solve(p)
    sol = fs.solve_relaxation(p)
    assert status_ref == "unbounded"
    assert sol.status == "unbounded" and sol.X is None


def test_never_raises_on_numerical_trouble():
    p = problem(10, None, 0)[0].copy()
    p[3, 4] = np.nan
    sol = fs.solve_relaxation(p)
    assert sol.status == "numerical_error" and sol.X is None
    huge = problem(10, None, 0)[0] * 1e150
    assert fs.solve_relaxation(huge).status in ("optimal", "optimal_inaccurate", "numerical_error", "max_iterations")
    tiny_iters = fs.solve_relaxation(problem(30, 20.0, 0)[0], max_iter=3)
    assert tiny_iters.status in ("max_iterations", "optimal_inaccurate") and tiny_iters.iterations == 3
    with pytest.raises(ValueError):  # a wrong shape is an input error, not numerical trouble
        fs.solve_relaxation(np.eye(3))


def test_structure_is_cached_and_drops_the_dependent_row():
    st = fs.relaxation_structure("extended")
    assert st is fs.relaxation_structure("extended")
    assert len(st.b) == 29 and 10 not in st.kept  # C11 = C1 + C2 + C3 - C4 - C5
    assert len(fs.relaxation_structure("paper").b) == 14
    assert np.linalg.matrix_rank(st.a_flat) == len(st.b)


def test_solution_is_a_frozen_dataclass():
    sol = fs.solve_relaxation(problem(10, 40.0, 0)[0])
    with pytest.raises(AttributeError):
        sol.status = "x"
    assert sol.iterations > 0 and sol.solve_s > 0
    assert sol.gap == pytest.approx(abs(sol.primal_objective - sol.dual_objective))


# ---------------------------------------------------------------------------------------------
# the compiled loop (sdp_kernel, the default) against the numpy reference loop


def both_loops(p, st=None, **options):
    """(numpy reference, compiled) solutions of the same problem."""
    st = st or fs.relaxation_structure("extended")
    return fs.solve_sdp(p, st, compiled=False, **options), fs.solve_sdp(p, st, **options)


def assert_same_run(ref, sol, compare_x=True):
    """The same iterations to the same status; with a solution the same objective and (where X is
    well determined) the same X, to round-off amplified by the degenerate optimal face."""
    assert (sol.status, sol.iterations, sol.detail) == (ref.status, ref.iterations, ref.detail)
    assert (sol.X is None) == (ref.X is None)
    if ref.X is None:
        return
    for a, b in ((sol.primal_objective, ref.primal_objective), (sol.dual_objective, ref.dual_objective)):
        assert abs(a - b) <= IPM_KERNEL_OBJECTIVE_REL * max(1.0, abs(b))
    assert max(sol.primal_residual, sol.dual_residual) <= FEAS_TOL
    if compare_x:
        assert np.abs(sol.X - ref.X).max() <= IPM_KERNEL_X_ABS


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_compiled_loop_matches_numpy_loop(case):
    assert_same_run(*both_loops(problem(*case)[0]))


@pytest.mark.parametrize("options", [dict(project=False), dict(max_iter=3), dict(max_iter=0), dict(step_fraction=0.9)],
                         ids=["no-projection", "max_iter3", "max_iter0", "step0.9"])
@pytest.mark.parametrize("case", [(7, None, 0), (30, 40.0, 0), (100, 10.0, 1)], ids=_id)
def test_compiled_loop_matches_numpy_loop_with_options(case, options):
    assert_same_run(*both_loops(problem(*case)[0], **options))


@pytest.mark.parametrize("case", [(7, None, 0), (10, None, 0), (30, None, 0), (100, 10.0, 1)], ids=_id)
def test_compiled_loop_matches_numpy_loop_at_tol_1e10(case):
    """Near the attainable accuracy round-off decides the run: where P moving by 1e-16 leaves the
    numpy loop's iterations unchanged (these cases; not e.g. N30-40dB-s0, where they range over
    20-29 and the status over optimal / optimal_inaccurate), the compiled loop takes them too. X
    moves by up to ~2e-6 between the loops at this tolerance, as between perturbed numpy runs."""
    assert_same_run(*both_loops(problem(*case)[0], tol=1e-10), compare_x=False)


@pytest.mark.parametrize("case", [(7, None, 0), (10, 40.0, 1), (30, 20.0, 0), (100, 10.0, 1)], ids=_id)
def test_compiled_loop_matches_numpy_loop_paper_constraints(case):
    assert_same_run(*both_loops(problem(*case)[0], fs.relaxation_structure("paper")))


@pytest.mark.parametrize("case", [(10, None, 0), (30, None, 1), (30, 40.0, 0), (100, 20.0, 1)], ids=_id)
def test_compiled_loop_matches_numpy_loop_coplanar(case):
    assert_same_run(*both_loops(problem(*case, coplanar=True)[0]))


@pytest.mark.parametrize("seed", range(6))
def test_compiled_loop_matches_numpy_loop_weak_geometry(seed):
    """Loose relaxations: X is poorly determined (the numpy loop's own X moves by up to 3e-5 when
    P moves by 1e-16, the compiled one's by 5e-5 from it), so status, iterations and objective."""
    assert_same_run(*both_loops(problem(7, None, 10 + seed)[0]), compare_x=False)


@pytest.mark.parametrize("name", ["zero", "E", "rank1", "rank5", "psd_rank16"])
def test_compiled_loop_matches_numpy_loop_low_rank_cost(name):
    """X is not unique here (test_low_rank_and_zero_cost)."""
    assert_same_run(*both_loops(_low_rank_costs()[name]), compare_x=name == "psd_rank16")


@pytest.mark.parametrize("what", INFEASIBLE)
def test_compiled_loop_matches_numpy_loop_infeasible(what):
    """The same certificate at the same iteration, except for the inconsistent linear equalities
    (a singular Schur complement): there round-off decides when the certificate holds (the numpy
    loop itself takes 10-17 iterations when P moves by 1e-16), so the status only."""
    mats, rhs = _infeasible(what)
    ref, sol = both_loops(problem(10, 40.0, 0)[0], fs.build_structure(mats, rhs))
    assert ref.status == sol.status == "infeasible" and sol.X is None
    if "linear" not in what:
        assert_same_run(ref, sol)


def test_compiled_loop_matches_numpy_loop_feasible_added_constraint():
    mats, rhs = _with_extra(_e(0, 0), 0.5)
    assert_same_run(*both_loops(problem(10, 40.0, 0)[0], fs.build_structure(mats, rhs)))


@pytest.mark.parametrize("p", [-np.eye(17), -np.outer(np.eye(17)[15], np.eye(17)[15])], ids=["-I", "-e15e15"])
def test_compiled_loop_matches_numpy_loop_unbounded(p):
    ref, sol = both_loops(p)
    assert ref.status == "unbounded"
    assert_same_run(ref, sol)


@pytest.mark.parametrize("scale", [1e100, 1e150, 1e300, 1e-300])
def test_compiled_loop_matches_numpy_loop_extreme_scales(scale):
    """Near overflow the two loops' different summation orders overflow at different places: the
    same status (no X), the detail may differ (at 1e150 numpy's eigvalsh meets a NaN, the compiled
    step a vanished step length)."""
    ref, sol = both_loops(problem(10, None, 0)[0] * scale)
    assert sol.status == ref.status and (sol.X is None) == (ref.X is None)
    if ref.X is not None:
        assert sol.iterations == ref.iterations


def test_compiled_loop_non_finite_cost():
    p = problem(10, None, 0)[0].copy()
    p[3, 4] = np.inf
    assert_same_run(*both_loops(p))


def test_the_default_is_the_compiled_loop_and_history_uses_the_numpy_loop(monkeypatch):
    p = problem(30, 40.0, 0)[0]
    ref = fs.solve_relaxation(p, compiled=False)
    history: list = []
    with_history = fs.solve_sdp(p, fs.relaxation_structure("extended"), history=history)
    assert len(history) == ref.iterations + 1
    assert with_history.iterations == ref.iterations and np.array_equal(with_history.X, ref.X)  # the same (numpy) code

    def numpy_loop(*args):
        raise AssertionError("the numpy loop ran")

    monkeypatch.setattr(fs, "_loop_plain", numpy_loop)
    assert fs.solve_relaxation(p).status == "optimal"
    assert compiled_sdp(SdpSettings()).solve(p)[1] == "optimal"  # the pipeline's solver too
    with pytest.raises(AssertionError):
        fs.solve_relaxation(p, compiled=False)
    with pytest.raises(AssertionError):
        compiled_sdp(SdpSettings(compiled=False)).solve(p)


def test_kernel_codes_are_the_numpy_loops_words():
    """The compiled loop's status and detail codes map to the strings the numpy loop uses."""
    import inspect

    from fglocal.initialization import sdp_kernel as kern

    assert len(fs._KERNEL_STATUS) == kern.STALLED + 1 and len(fs._KERNEL_DETAIL) == kern.EIGEN
    assert (fs._KERNEL_STATUS[kern.OPTIMAL], fs._KERNEL_STATUS[kern.STALLED]) == ("optimal", "stalled")
    assert fs._KERNEL_DETAIL[kern.CHOLESKY_X] == "Cholesky factorisation of X failed"  # _chol(x, "X")
    assert fs._KERNEL_DETAIL[kern.CHOLESKY_Z] == "Cholesky factorisation of Z failed"
    source = inspect.getsource(fs._loop_plain) + inspect.getsource(fs._Monitor) + inspect.getsource(fs._schur_factor)
    for code in (kern.SCHUR, kern.TAU, kern.NON_FINITE, kern.NO_PROGRESS, kern.STEP_VANISHED):
        assert f'"{fs._KERNEL_DETAIL[code]}"' in source


def _symmetric(rng, scale=1.0):
    a = rng.normal(size=(17, 17)) * scale
    return a + a.T


def test_kernel_smallest_eigenvalue_matches_eigvalsh():
    """The step length's tridiagonalisation + bisection against LAPACK (to |W| eps, as dsyevd), below
    and above a ceiling (min(smallest eigenvalue, ceiling))."""
    from fglocal.initialization import sdp_kernel as kern

    rng = np.random.default_rng(4)
    work = [np.empty((17, 17))] + [np.empty(17) for _ in range(4)]
    g = rng.normal(size=(17, 17))
    lower = np.linalg.cholesky(g @ g.T + np.eye(17))
    mats = [_symmetric(rng, 10.0 ** e) for e in (-200, -5, 0, 5, 160, 300)]
    u = rng.normal(size=(17, 2))
    mats += [u @ u.T * 1e6 + _symmetric(rng, 1e-6), np.diag(rng.choice([-1.0, 2.0], 17)), np.zeros((17, 17)), np.eye(17)]
    for d in mats:
        ev = np.linalg.eigvalsh(lower @ d @ lower.T)
        for ceiling in (np.inf, ev[0] * (1.0 + 1e-3), ev[0] * (1.0 - 1e-3), 0.5 * (ev[0] + ev[1])):
            expected = min(ev[0], ceiling)
            assert abs(kern._smallest_eigenvalue(lower, d, ceiling, *work) - expected) <= KERNEL_REL * max(np.abs(ev).max(), 1e-300)
    d = mats[2].copy()
    d[4, 3] = np.nan
    assert np.isnan(kern._smallest_eigenvalue(lower, d, np.inf, *work))


def test_kernel_cholesky_fails_where_lapack_does():
    """As LAPACK's dpotrf, also on a NaN pivot (reference LAPACK's test; OpenBLAS lets NaN through)."""
    from scipy.linalg import lapack

    from fglocal.initialization import sdp_kernel as kern

    rng = np.random.default_rng(5)
    out = np.empty((17, 17))
    g = _symmetric(rng)
    for a in (g @ g + np.eye(17), g, np.outer(g[0], g[0]), np.zeros((17, 17))):
        c, info = lapack.dpotrf(a, lower=1, clean=1)
        assert kern._cholesky(a, out) == (info == 0)
        if info == 0:
            assert np.abs(out - c).max() <= KERNEL_REL * np.abs(c).max()
    assert not kern._cholesky(np.where(np.eye(17) > 0, np.nan, g @ g), out)


def test_kernel_gram_lower_triangle():
    from fglocal.initialization import sdp_kernel as kern

    f = np.random.default_rng(6).normal(size=(31, 289))
    g = np.zeros((31, 31))
    kern._gram_lower(f, g)
    assert np.abs(np.tril(g) - np.tril(f @ f.T)).max() <= KERNEL_REL * np.abs(f @ f.T).max()
    assert not np.triu(g, 1).any()


# ---------------------------------------------------------------------------------------------
# the Clarabel-direct comparison path (bench_fast_sdp.py) solves the same problem


def test_the_pipeline_uses_it_and_cvxpy_takes_over_when_it_fails(monkeypatch):
    """compiled_sdp gives the interior-point method by default and cvxpy with solver="cvxpy", with
    the same solve() convention; when the IPM reports no solution, cvxpy answers and says so."""
    from fglocal.initialization import sdp

    p, _, prob, _ = problem(30, 40.0, 0)
    for settings in (SdpSettings(), SdpSettings(constraints=ConstraintSet.PAPER), SdpSettings(rlt=True)):
        x, status, seconds = compiled_sdp(settings).solve(p)
        x_ref, status_ref, _ = compiled_sdp(sdp.dataclasses.replace(settings, solver="cvxpy")).solve(p)
        assert isinstance(compiled_sdp(settings), fs.IpmSdp)
        assert status == status_ref == "optimal" and seconds > 0
        assert abs(np.sum(p * x) - np.sum(p * x_ref)) <= OBJ_TOL
    estimate = sdp.sdp_initialize(prob)
    assert estimate.sdp.solver == "ipm"
    monkeypatch.setattr(fs.IpmSdp, "solve", lambda self, cost: (None, "numerical_error", 0.001))
    fallback = sdp.sdp_initialize(prob)
    assert fallback.sdp.solver == "cvxpy (ipm: numerical_error)" and fallback.sdp.status == "optimal"
    assert geodesic_angle_rad(fallback.world_R_local, estimate.world_R_local) < np.radians(1.0)
