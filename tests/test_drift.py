"""The INS drift chain (``--ins-drift``): its spec, its factors, and a simulated drifting INS that
the chain follows where one rigid transform cannot."""

import json

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

from fglocal import RangeProblem, SolveParams, Status, solve_agent
from fglocal.cli.main import main
from fglocal.drift import DriftSpec
from fglocal.drift.factors import yaw_between_factor
from fglocal.errors import InputError
from tests.drift_sampling import drifting_run

#: The stated band (seeds 0-2, 300 s at 4 Hz, heading drift 0.15 deg/s): the rigid fit is off by
#: 4.9-6.9 m RMS and the chain by 0.09-0.11 m (planar), 0.13-0.18 m (4 DOF), 0.15-0.21 m (6 DOF).
RIGID_AT_LEAST_M, CHAIN_AT_MOST_M = 3.0, 0.3


def rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


# --- the spec ---------------------------------------------------------------------------------------


def test_the_spec_defaults_and_overrides():
    assert DriftSpec.parse(None) == DriftSpec() == DriftSpec.parse("")
    spec = DriftSpec.parse("time=0.1, heading=0.02,window=60,segment=30")
    assert (spec.time_m_per_sqrt_s, spec.heading_rad_per_sqrt_s, spec.window_s, spec.growth_s) == (0.1, 0.02, 60.0, 30.0)
    assert DriftSpec().growth_s == 120.0
    translation, rotation = DriftSpec().between_sigmas(4.0, 9.0)
    assert translation == pytest.approx(np.sqrt(0.05**2 * 4 + 0.05**2 * 9 + 0.01**2)) and rotation == pytest.approx(np.sqrt(0.01**2 * 4 + 1e-8))


@pytest.mark.parametrize("text, needle", [
    ("bogus=1", "unknown key 'bogus'"), ("time=abc", "'abc' is not a number"), ("time=-1", "must be >= 0"), ("floor=0", "must be > 0"),
    ("window=nan", "finite number"), ("time=inf", "finite number"), ("time=1,time=2", "given twice"), ("time", "key=value"),
    ("waypoint=200", "longer than window"), ("lateral=0", "must be > 0"),
])
def test_bad_specs_are_one_line_errors(text, needle):
    with pytest.raises(InputError, match=needle) as caught:
        DriftSpec.parse(text)
    assert "\n" not in str(caught.value) and str(caught.value).startswith("--ins-drift")


# --- the factors ------------------------------------------------------------------------------------


@pytest.mark.parametrize("dims", [2, 3])
def test_the_yaw_between_factor_jacobians_match_numerical_derivatives(dims, rng):
    ki, kj = gtsam.symbol("w", 0), gtsam.symbol("w", 1)
    factor = yaw_between_factor(ki, kj, rng.normal(size=dims), gtsam.noiseModel.Unit.Create(1 + dims))
    vi, vj = rng.normal(size=1 + dims), rng.normal(size=1 + dims)

    def error(a, b):
        values = gtsam.Values()
        values.insert(ki, a)
        values.insert(kj, b)
        return factor.unwhitenedError(values)

    values = gtsam.Values()
    values.insert(ki, vi)
    values.insert(kj, vj)
    jacobian = factor.linearize(values).jacobian()[0]
    numeric = np.hstack([numericalDerivative21(error, vi, vj, delta=1e-6), numericalDerivative22(error, vi, vj, delta=1e-6)])
    np.testing.assert_allclose(jacobian, numeric, atol=1e-7)


def test_a_rigid_frame_costs_nothing_between_waypoints(rng):
    ki, kj = gtsam.symbol("w", 0), gtsam.symbol("w", 1)
    psi, t, dl = 0.7, rng.normal(size=2), rng.normal(size=2)
    c, s = np.cos(psi), np.sin(psi)
    factor = yaw_between_factor(ki, kj, dl, gtsam.noiseModel.Unit.Create(3))
    values = gtsam.Values()
    values.insert(ki, np.r_[psi, t])
    values.insert(kj, np.r_[psi, t + np.array([[c, -s], [s, c]]) @ dl])
    assert factor.error(values) < 1e-24


# --- the chain on a simulated drifting INS ------------------------------------------------------------


@pytest.mark.parametrize("model, dims, tilt", [("planar", 2, 0.0), ("4dof", 3, 0.0), ("6dof", 3, 3.0)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_chain_follows_a_drifting_ins_that_a_rigid_transform_cannot(model, dims, tilt, seed):
    problem, world, _ = drifting_run(np.random.default_rng(seed), dims=dims, tilt_deg=tilt)
    rigid = solve_agent(problem, SolveParams(model=model))
    chain = solve_agent(problem, SolveParams(model=model, ins_drift=DriftSpec()))
    assert chain.status == Status.OK, chain.status_reason
    assert rms(rigid.waypoints_world_m, world) > RIGID_AT_LEAST_M
    assert rms(chain.waypoints_world_m, world) < CHAIN_AT_MOST_M
    error = chain.waypoints_world_m - world  # the chain's own covariance is honest: mean squared Mahalanobis distance near 2 (3)
    cov = chain.world_sigmas.waypoint_covariance_m2[:, :dims, :dims]
    nees = np.mean(np.einsum("ni,nij,nj->n", error[:, :dims], np.linalg.inv(cov), error[:, :dims]))
    assert 0.3 * dims < nees < 3.0 * dims, nees


def test_scale_and_bias_are_variables_of_the_chain():
    problem, world, _ = drifting_run(np.random.default_rng(3), scale=0.05, bias_m=0.8)
    chain = solve_agent(problem, SolveParams(model="planar", estimate_bias=True, estimate_scale=True, ins_drift=DriftSpec()))
    assert abs(chain.range_scale - 0.05) < 4 * chain.range_scale_sigma and abs(chain.range_bias_m - 0.8) < 4 * chain.range_bias_sigma_m
    assert rms(chain.waypoints_world_m, world) < CHAIN_AT_MOST_M
    plain = solve_agent(problem, SolveParams(model="planar", ins_drift=DriftSpec()))  # the same chain, blind to the calibration
    assert rms(plain.waypoints_world_m, world) > 2 * rms(chain.waypoints_world_m, world)


def test_the_pose_is_the_frame_at_the_first_waypoint_and_rows_keep_their_order():
    problem, world, (r0, t0) = drifting_run(np.random.default_rng(4), duration_s=200.0)
    shuffled = np.random.default_rng(5).permutation(problem.num_measurements)
    mixed = problem.subset(shuffled)
    chain = solve_agent(mixed, SolveParams(model="planar", ins_drift=DriftSpec()))
    np.testing.assert_allclose(chain.waypoints_world_m, solve_agent(problem, SolveParams(model="planar", ins_drift=DriftSpec())).waypoints_world_m[shuffled],
                               atol=1e-6)
    first = np.argmin(mixed.time_s)
    np.testing.assert_allclose(chain.world_R_local @ mixed.local_position_m[first] + chain.world_t_local, chain.waypoints_world_m[first], atol=1e-9)
    assert chain.covariance.shape == (6, 6) and chain.model_covariance.shape == (3, 3) and chain.drift.waypoints == 200


def test_a_robust_chain_flags_the_nlos_ranges():
    rows = list(range(50, 1200, 97))
    problem, world, _ = drifting_run(np.random.default_rng(6), outlier_rows=rows)
    chain = solve_agent(problem, SolveParams(model="planar", robust="huber", ins_drift=DriftSpec()))
    flagged = np.flatnonzero(chain.outliers)
    assert set(rows) <= set(flagged) and len(flagged) < len(rows) + 10
    assert rms(chain.waypoints_world_m, world) < CHAIN_AT_MOST_M


def test_an_ins_heading_changes_nothing_with_isotropic_noise_and_sets_the_axes_of_lateral():
    with_yaw, world, _ = drifting_run(np.random.default_rng(7), duration_s=150.0, give_yaw=True)
    without = RangeProblem(with_yaw.ref_position_m, with_yaw.local_position_m, with_yaw.range_m, time_s=with_yaw.time_s)
    a = solve_agent(with_yaw, SolveParams(model="planar", ins_drift=DriftSpec()))
    b = solve_agent(without, SolveParams(model="planar", ins_drift=DriftSpec()))
    np.testing.assert_allclose(a.waypoints_world_m, b.waypoints_world_m, atol=1e-9)
    assert a.drift.orientation == "local_yaw_deg" and b.drift.orientation is None
    lateral = solve_agent(with_yaw, SolveParams(model="planar", ins_drift=DriftSpec(lateral=0.5)))
    assert lateral.status == Status.OK and not np.allclose(lateral.waypoints_world_m, a.waypoints_world_m, atol=1e-6)
    with pytest.raises(InputError, match="needs the INS body axes"):
        solve_agent(without, SolveParams(model="planar", ins_drift=DriftSpec(lateral=0.5)))


def test_what_the_chain_refuses(rng):
    problem, *_ = drifting_run(rng, duration_s=60.0)
    timeless = RangeProblem(problem.ref_position_m, problem.local_position_m, problem.range_m)
    with pytest.raises(InputError, match="add a 't' column"):
        solve_agent(timeless, SolveParams(model="planar", ins_drift=DriftSpec()))
    attitude = RangeProblem(problem.ref_position_m, problem.local_position_m, problem.range_m, time_s=problem.time_s,
                            local_quaternion_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (problem.num_measurements, 1)))
    with pytest.raises(InputError, match="use --model 6dof"):
        solve_agent(attitude, SolveParams(model="planar", ins_drift=DriftSpec()))
    heading = RangeProblem(problem.ref_position_m, problem.local_position_m, problem.range_m, time_s=problem.time_s,
                           local_yaw_deg=np.zeros(problem.num_measurements))
    with pytest.raises(InputError, match="local_qw, local_qx"):
        solve_agent(heading, SolveParams(model="6dof", ins_drift=DriftSpec()))
    with pytest.raises(InputError, match="ins_drift must be"):
        SolveParams(ins_drift="time=1")


def test_no_solvable_window_is_unobservable_with_the_reason(rng):
    problem, *_ = drifting_run(rng, duration_s=60.0)
    result = solve_agent(problem, SolveParams(model="planar", ins_drift=DriftSpec(window_s=0.7, waypoint_s=0.5)))  # 3 ranges per window
    assert result.status == Status.UNOBSERVABLE and "window" in result.status_reason and result.world_R_local is None


def test_cli_ins_drift_json(tmp_path, capsys):
    problem, world, _ = drifting_run(np.random.default_rng(9), duration_s=150.0, give_yaw=True)
    from fglocal import StarProblem, write_measurements_csv

    path, out = tmp_path / "rover.csv", tmp_path / "r.json"
    write_measurements_csv(path, StarProblem({"rover": problem}))
    assert main(["solve", str(path), "--model", "planar", "--ins-drift", "time=0.05", "--json", str(out)]) == 0
    assert "INS drift chain" in capsys.readouterr().out
    agent = json.loads(out.read_text())["agents"]["rover"]
    assert agent["drift"]["spec"]["time"] == 0.05 and agent["drift"]["orientation"] == "local_yaw_deg" and agent["drift"]["passes"] == 2
    assert len(agent["waypoints"]) == problem.num_measurements and agent["waypoints"][0]["sigma_m"][2] == 0.0
    positions = np.array([w["world_m"] for w in agent["waypoints"]])
    assert rms(positions, world) < CHAIN_AT_MOST_M
