"""Gravity-aligned 4-DOF model: factor, exact lifted yaw search, recovery, agreement with 6 DOF, real flight."""

import json
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11
from hypothesis import given, settings
from hypothesis import strategies as st

from fglocal import GravityAligned, ProblemError, RangeProblem, SolveParams, Status, read_measurements_csv, solve_agent
from fglocal.cli.main import main
from fglocal.core.findings import Code
from fglocal.core.measurement import range_geometry
from fglocal.core.normalization import Normalization
from fglocal.core.so3 import geodesic_angle_rad, rz, yaw_of, yaw_pitch_roll_deg
from fglocal.factors.model import model_range_factor, model_range_factors
from fglocal.factors.range import range_errors_and_jacobian
from fglocal.initialization.yaw_search import lifted_yaw_minima
from fglocal.pipeline.solve import check_solvable
from tests.field_sampling import field_problem
from tests.tolerances import FACTOR_ERROR_M, JACOBIAN_REL, NOISE_FREE_ROTATION_RAD, NOISE_FREE_TRANSLATION_REL

seeds = st.integers(0, 2**32 - 1)
FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
KEY, BIAS = gtsam.symbol("y", 3), gtsam.symbol("c", 3)  # a caller's own keys
FOUR = SolveParams(model="4dof")


def yaw_errors_and_jacobian(params, ref, local, ranges):
    """Errors and the 4-DOF model's Jacobian at [psi, T] (through the model's basis)."""
    rot = rz(params[0])
    diff, dist = range_geometry(rot, params[1:], ref, local)
    return dist - ranges, GravityAligned().jacobian(rot, local, diff, dist)


def _scene(problem, trans):
    points = np.vstack([problem.ref_position_m, problem.local_position_m])
    return float(np.ptp(points, axis=0).max() + np.linalg.norm(trans - problem.ref_position_m.mean(axis=0)))


@settings(max_examples=10)
@given(seeds, st.booleans())
def test_yaw_factor_jacobian_matches_numerical_derivative(seed, with_bias):
    rng = np.random.default_rng(seed)
    ref, local = rng.normal(scale=500.0, size=(5, 3)), rng.normal(scale=500.0, size=(5, 3))
    factor = model_range_factor("4dof", KEY, ref, local, rng.uniform(500, 1500, 5), 2.0, BIAS if with_bias else None)
    params, bias = np.concatenate([[rng.uniform(-np.pi, np.pi)], rng.normal(scale=800.0, size=3)]), np.array([rng.normal(scale=20.0)])
    values = gtsam.Values()
    values.insert(KEY, params)
    if with_bias:
        values.insert(BIAS, bias)

    def error_at(p, b=bias):
        v = gtsam.Values()
        v.insert(KEY, p)
        if with_bias:
            v.insert(BIAS, b)
        return factor.unwhitenedError(v)

    analytic = factor.linearize(values).jacobian()[0] * 2.0  # undo the whitening by 1 / sigma
    numeric = numericalDerivative11(error_at, params, delta=1e-6)
    if with_bias:
        numeric = np.hstack([numeric, numericalDerivative11(lambda b: error_at(params, b), bias, delta=1e-6)])
    np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_REL * np.abs(numeric).max() * 10, rtol=JACOBIAN_REL)


def test_yaw_factor_equals_the_pose3_factor_at_a_gravity_aligned_pose(rng):
    ref, local = rng.normal(scale=500.0, size=(4, 3)), rng.normal(scale=500.0, size=(4, 3))
    psi, trans = 0.7, rng.normal(scale=800.0, size=3)
    ranges = rng.uniform(500, 1500, 4)
    e4, j4 = yaw_errors_and_jacobian(np.concatenate([[psi], trans]), ref, local, ranges)
    e6, j6 = range_errors_and_jacobian(gtsam.Pose3(gtsam.Rot3(rz(psi)), trans), ref, local, ranges)
    np.testing.assert_allclose(e4, e6, atol=FACTOR_ERROR_M)
    # d/dpsi = d/domega_z (right perturbation about the shared vertical); d/dT = d/dv R^T.
    np.testing.assert_allclose(j4[:, 0], j6[:, 2], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(j4[:, 1:], j6[:, 3:] @ rz(psi).T, rtol=1e-9, atol=1e-12)
    (single,) = model_range_factors("4dof", KEY, ref[0], local[0], ranges[0], gtsam.noiseModel.Isotropic.Sigma(1, 1.0))
    values = gtsam.Values()
    values.insert(KEY, np.concatenate([[psi], trans]))
    assert abs(single.unwhitenedError(values)[0] - e4[0]) < FACTOR_ERROR_M


def test_lifted_yaw_search_is_exact_without_noise(rng):
    problem, rot, trans, _ = field_problem(rng, 8)
    norm = Normalization.for_problem(problem)
    psi, t_n, _, cost = lifted_yaw_minima(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m)[0]
    assert cost < 1e-18 and abs(np.sin(psi - yaw_of(rot))) < 1e-8
    np.testing.assert_allclose(norm.translation_from_normalized(rz(psi), t_n), trans, atol=1e-6 * _scene(problem, trans))


@settings(max_examples=8)
@given(seeds, st.integers(5, 30))
def test_noise_free_4dof_recovery_is_exact(seed, n):
    problem, rot, trans, _ = field_problem(np.random.default_rng(seed), n)
    result = solve_agent(problem, FOUR)
    assert result.status in (Status.OK, Status.AMBIGUOUS), result.status_reason
    assert geodesic_angle_rad(result.world_R_local, rot) < NOISE_FREE_ROTATION_RAD
    assert np.linalg.norm(result.world_t_local - trans) < NOISE_FREE_TRANSLATION_REL * _scene(problem, trans)
    # Five or more noise-free ranges leave no other exact solution: every alternative fits worse.
    assert all(a.residual_rms_m > 1e-3 for a in result.alternatives)


def test_minimum_measurements_depend_on_the_model(rng):
    problem, *_ = field_problem(rng, 4)
    check_solvable(problem, FOUR)  # 4 ranges: solvable, finitely many solutions
    with pytest.raises(ProblemError, match="give at least 5"):
        check_solvable(problem.subset(np.arange(3)), FOUR)
    with pytest.raises(ProblemError, match="give at least 8"):
        check_solvable(problem, SolveParams(estimate_bias=True))
    result = solve_agent(problem, FOUR)
    assert result.status == Status.AMBIGUOUS and "5th range" in result.status_reason


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_6dof_and_4dof_agree_on_gravity_aligned_truth(seed):
    problem, rot, trans, _ = field_problem(np.random.default_rng(seed), 25, sigma_m=3.0)
    six, four = solve_agent(problem), solve_agent(problem, FOUR)
    assert six.status == Status.OK and four.status == Status.OK
    yaw6, pitch6, roll6 = yaw_pitch_roll_deg(six.world_R_local)
    sig6 = six.world_sigmas.rotation_sigma_deg
    assert abs(pitch6) < 4 * sig6.max() and abs(roll6) < 4 * sig6.max()  # the 6-DOF fit finds the truth level
    yaw4 = yaw_pitch_roll_deg(four.world_R_local)[0]
    assert abs(yaw4 - yaw6) < 4 * np.hypot(sig6[2], four.yaw_sigma_deg)
    sig_t = np.hypot(six.world_sigmas.translation_sigma_m, four.world_sigmas.translation_sigma_m)
    assert np.all(np.abs(four.world_t_local - six.world_t_local) < 4 * sig_t)
    # Knowing roll and pitch can only help: 4-DOF sigmas are no larger.
    assert np.all(four.world_sigmas.translation_sigma_m <= six.world_sigmas.translation_sigma_m * (1 + 1e-9))


def test_4dof_covariance_is_the_inverse_information_in_the_6x6_shape(rng):
    problem, rot, trans, _ = field_problem(rng, 15, sigma_m=2.0)
    result = solve_agent(problem, FOUR)
    cov = result.covariance
    assert cov.shape == (6, 6) and np.all(cov[:2] == 0) and np.all(cov[:, :2] == 0)
    _, jac = yaw_errors_and_jacobian(np.concatenate([[yaw_of(result.world_R_local)], result.world_t_local]),
                                     problem.ref_position_m, problem.local_position_m, problem.range_m)
    expected = np.linalg.inv(jac.T @ jac / 4.0)  # sigma = 2 m
    np.testing.assert_allclose(result.model_covariance, expected, rtol=1e-6)
    np.testing.assert_allclose(cov, GravityAligned().pose_covariance(result.world_R_local, expected), rtol=1e-6, atol=1e-12)
    assert result.yaw_sigma_deg == pytest.approx(np.degrees(np.sqrt(expected[0, 0])), rel=1e-6)


@pytest.fixture(scope="module")
def flight():
    return solve_agent(read_measurements_csv(FLIGHT).agents["uav2"], FOUR)


def test_real_flight_under_4dof(flight):
    # Issue 6: yaw about -26.6 deg +- 1.1 deg, height sigma near 60 m, the mirror still reported.
    yaw, pitch, roll = yaw_pitch_roll_deg(flight.world_R_local)
    assert yaw == pytest.approx(-26.6, abs=0.2) and pitch == pytest.approx(0.0, abs=1e-9) and roll == pytest.approx(0.0, abs=1e-9)
    assert flight.yaw_sigma_deg == pytest.approx(1.14, abs=0.05)
    sx, sy, sz = flight.world_sigmas.translation_sigma_m
    assert 50 < sz < 65 and sx < sz and sy < sz
    np.testing.assert_allclose(flight.world_t_local, [-957.5, 502.5, 430.4], atol=1.0)
    assert flight.residual_rms_m == pytest.approx(5.62, abs=0.01) and flight.sigma_estimated
    assert flight.status == Status.AMBIGUOUS and "coplanar" in flight.status_reason
    (mirror,) = flight.alternatives
    assert mirror.note.startswith("mirror") and mirror.p_value > 0.5
    assert yaw_pitch_roll_deg(mirror.world_R_local)[0] == pytest.approx(yaw, abs=0.5)
    assert mirror.mean_altitude_m < 50 < 700 < flight.waypoints_world_m[:, 2].mean()


def test_cli_4dof_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["solve", str(FLIGHT), "--model", "4dof", "--json", str(out)]) == 0
    assert "model 4dof, yaw 1-sigma 1.1" in capsys.readouterr().out
    agent = json.loads(out.read_text())["agents"]["uav2"]
    assert agent["model"] == "4dof" and agent["dof"] == 4 and agent["yaw_sigma_deg"] == pytest.approx(1.14, abs=0.05)
    cov = np.array(agent["covariance"])
    assert cov.shape == (6, 6) and not cov[:2].any() and not cov[:, :2].any()
    assert agent["alternatives"][0]["note"].startswith("mirror") and agent["observability"]["min_unique_measurements"] == 5


def test_cli_too_few_for_4dof_is_one_line(tmp_path, capsys, rng):
    problem, *_ = field_problem(rng, 3)
    rows = "".join("a," + ",".join(repr(float(v)) for v in [*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k]]) + "\n" for k in range(3))
    path = tmp_path / "few.csv"
    path.write_text("agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range\n" + rows)
    assert main(["solve", str(path), "--model", "4dof"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "3 measurements cannot determine the 4 unknowns" in err


def test_bad_model_option_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["solve", str(FLIGHT), "--model", "5dof"])
    assert info.value.code == 2 and "--model" in capsys.readouterr().err


def test_small_sdp_is_exact_without_noise(rng):
    from fglocal.initialization.yaw_search import sdp_yaw

    problem, rot, trans, _ = field_problem(rng, 7)
    norm = Normalization.for_problem(problem)
    psi, ratio = sdp_yaw(norm.world(problem.ref_position_m), norm.local(problem.local_position_m), problem.range_m / norm.scale_m)
    assert abs(np.sin(psi - yaw_of(rot))) < 1e-3 and np.cos(psi - yaw_of(rot)) > 0 and ratio > 1e3  # interior-point accuracy


# --- issue 23, item 7: level flights at different heights ---------------------------------------------


def level_problem(rng, n=30, sigma_m=5.0, ref_height_m=300.0, agent_height_m=700.0):
    """The reference level at ``ref_height_m``, the agent level at ``agent_height_m`` (400 m above),
    its INS frame yawed at random with its own level 50 m below the world's offset: returns
    (problem, yaw, T). The ranges fix T_z up to the mirror below the reference's plane."""
    s = np.linspace(0, 1, n)
    ref = np.c_[400 * np.cos(2 * np.pi * s), 250 * np.sin(2 * np.pi * s), np.full(n, ref_height_m)]
    world = np.c_[300 * np.sin(3 * np.pi * s) + 100, 350 * np.cos(2 * np.pi * s) - 50, np.full(n, agent_height_m)]
    yaw = rng.uniform(-np.pi, np.pi)
    trans = np.array([rng.uniform(-200, 200), rng.uniform(-200, 200), agent_height_m - 50.0])
    local = (world - trans) @ rz(yaw)
    ranges = np.linalg.norm(world - ref, axis=1) + sigma_m * rng.normal(size=n)
    return RangeProblem(ref, local, ranges, sigma_m=sigma_m), yaw, trans


@pytest.mark.parametrize("seed", range(4))
def test_level_flights_at_different_heights_find_the_truth_and_its_mirror(seed):
    """Before: `unobservable`, "t_z is not determined", residual RMS ~70 m where the truth fits at
    ~5 m (the lifted T_z column vanishes, so every start had T_z = 0: a saddle of the cost)."""
    problem, yaw, trans = level_problem(np.random.default_rng(seed))
    result = solve_agent(problem, FOUR)
    assert result.status == Status.AMBIGUOUS, result.status_reason
    assert result.residual_rms_m < 2.0 * 5.0
    assert not any(f.code == Code.RANK_DEFICIENT for f in result.findings)
    solutions = [(result.world_R_local, result.world_t_local)] + [(a.world_R_local, a.world_t_local) for a in result.alternatives]
    truth_like = [t for r, t in solutions if np.degrees(geodesic_angle_rad(r, rz(yaw))) < 3.0 and np.linalg.norm(t - trans) < 25.0]
    local_height = 700.0 - trans[2]
    mirror_like = [t for r, t in solutions if abs(t[2] - (2 * 300.0 - 700.0 - local_height)) < 25.0]  # the agent at -100 m
    assert truth_like and mirror_like, solutions


@pytest.mark.parametrize("seed", range(4))
def test_level_flights_in_one_plane_are_never_ok(seed):
    """Both level at the same height: t_z has no gradient at the truth, so either it is named free
    (`unobservable`, the rest under partial), or the noise puts the agent a little above or below
    the plane and the mirror pair is `ambiguous` with the truth inside 3.3 sigma of t_z."""
    problem, _, trans = level_problem(np.random.default_rng(seed), agent_height_m=300.0)
    result = solve_agent(problem, FOUR)
    if result.status == Status.UNOBSERVABLE:
        assert result.partial is not None and result.partial.undetermined == ("t_z",)
    else:
        assert result.status == Status.AMBIGUOUS, result.status_reason
        assert abs(result.world_t_local[2] - trans[2]) < 3.3 * result.world_sigmas.translation_sigma_m[2]
