"""Pre-flight planning: predicted CRLB, observability, waypoint information, plan CLI."""

import dataclasses
import json
from pathlib import Path

import gtsam
import numpy as np
import pytest

from fglocal.cli.main import main
from fglocal.errors import InputError
from fglocal.factors.range import range_errors_and_jacobian
from fglocal.io.csv_files import read_trajectories_csv
from fglocal.pipeline.result import Status
from fglocal.planning.plan import PlanParams, plan_agent

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
GOOD, LINES = SCENARIOS / "plan_good.csv", SCENARIOS / "plan_parallel_lines.csv"
ASSUMED = PlanParams(sigma_m=5.0, yaw_deg=30.0, translation_m=(200.0, 1000.0, 50.0))


def _good():
    return read_trajectories_csv(GOOD)["uav2"]


def test_predicted_covariance_is_the_crlb():
    traj = _good()
    result = plan_agent(traj, ASSUMED)
    assert result.status == Status.OK
    pose = gtsam.Pose3(gtsam.Rot3(ASSUMED.world_R_local), np.array(ASSUMED.translation_m))
    ranges = np.linalg.norm(traj.local_position_m @ ASSUMED.world_R_local.T + ASSUMED.translation_m - traj.ref_position_m, axis=1)
    _, jac = range_errors_and_jacobian(pose, traj.ref_position_m, traj.local_position_m, ranges)
    np.testing.assert_allclose(result.covariance, 25.0 * np.linalg.inv(jac.T @ jac), rtol=1e-6)


def test_4dof_plan_is_tighter_and_has_a_yaw_sigma():
    six = plan_agent(_good(), ASSUMED)
    four = plan_agent(_good(), PlanParams(sigma_m=5.0, model="4dof", yaw_deg=30.0, translation_m=(200.0, 1000.0, 50.0)))
    assert four.status == Status.OK and four.yaw_sigma_deg > 0
    assert four.prediction.rms_waypoint_sigma_m < six.prediction.rms_waypoint_sigma_m


@pytest.mark.parametrize("model", ["6dof", "4dof"])
def test_parallel_lines_are_unobservable(model):
    result = plan_agent(read_trajectories_csv(LINES)["uav2"], PlanParams(sigma_m=5.0, model=model, yaw_deg=30.0, translation_m=(200.0, 1000.0, 50.0)))
    assert result.status == Status.UNOBSERVABLE and result.covariance is None and "straight" in result.status_reason


def test_waypoint_information_matches_a_brute_force_drop():
    result = plan_agent(_good(), ASSUMED)
    info = result.prediction.waypoint_information
    assert sum(w["leverage"] for w in info) == pytest.approx(6.0, rel=1e-9)  # the leverages sum to the unknowns
    traj = _good()
    k = result.prediction.most_informative_waypoints[0]
    keep = np.arange(len(traj.ref_position_m)) != k
    dropped = plan_agent(type(traj)(traj.agent, traj.ref_position_m[keep], traj.local_position_m[keep], None, None), ASSUMED)
    # RMS over all waypoints (the dropped one's position is still predicted) from the dropped plan's covariance.
    from fglocal.pipeline.uncertainty import point_covariances_world

    pose = gtsam.Pose3(gtsam.Rot3(ASSUMED.world_R_local), np.array(ASSUMED.translation_m))
    covs = point_covariances_world(pose, traj.local_position_m, dropped.covariance)
    brute = np.sqrt(np.mean(np.trace(covs, axis1=1, axis2=2)))
    assert info[k]["rms_waypoint_sigma_if_dropped_m"] == pytest.approx(brute, rel=1e-6)


def test_plan_cli_compares_two_trajectories(tmp_path, capsys):
    out, plot = tmp_path / "plan.json", tmp_path / "plan.png"
    argv = ["plan", str(GOOD), str(LINES), "--sigma", "5", "--yaw-deg", "30", "--translation", "200,1000,50", "--json", str(out), "--plot", str(plot)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    ranking = [line for line in text.splitlines() if line.startswith("ranking")][0]
    assert ranking.index("plan_good") < ranking.index("plan_parallel_lines") and "unobservable" in ranking
    document = json.loads(out.read_text())
    good, lines = (p["agents"]["uav2"] for p in document["plans"])
    assert good["status"] == "ok" and np.array(good["covariance"]).shape == (6, 6) and len(good["waypoint_information"]) == 20
    assert lines["status"] == "unobservable" and lines["covariance"] is None
    assert plot.stat().st_size > 10_000


def test_plan_json_single_file_has_the_solve_shape(capsys):
    assert main(["plan", str(GOOD), "--sigma", "5", "--model", "4dof", "--translation", "200,1000,50", "--json", "-"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert set(document) >= {"fglocal_version", "source", "conventions", "agents"}
    agent = document["agents"]["uav2"]
    assert {"status", "covariance", "translation_sigma_m", "waypoints", "observability", "yaw_sigma_deg"} <= set(agent)


@pytest.mark.parametrize("header, message", [
    ("ref_x,ref_y,ref_z,local_x,local_y,local_z,bogus", "unknown column 'bogus'"),
    ("ref_x,ref_y,ref_z,local_x,local_y", "missing column 'local_z'"),
])
def test_bad_plan_files_are_one_line(tmp_path, capsys, header, message):
    path = tmp_path / "bad.csv"
    path.write_text(header + "\n" + ",".join(["1"] * len(header.split(","))) + "\n")
    assert main(["plan", str(path), "--sigma", "5"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_plan_without_sigma_or_with_4dof_pitch_is_one_line(capsys):
    assert main(["plan", str(GOOD), "--translation", "200,1000,50"]) == 1
    assert "pass --sigma" in capsys.readouterr().err
    assert main(["plan", str(GOOD), "--sigma", "5", "--model", "4dof", "--pitch-deg", "3"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gravity-aligned" in err
    with pytest.raises(InputError, match="sits on the reference"):
        plan_agent(type(_good())("a", np.eye(3) * 100, np.eye(3) * 100, np.ones(3), None), PlanParams())


def test_bad_translation_option_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["plan", str(GOOD), "--sigma", "5", "--translation", "1,2"])
    assert info.value.code == 2 and "--translation" in capsys.readouterr().err


def test_plan_takes_the_sigma_column(tmp_path, capsys):
    rows = GOOD.read_text().splitlines()
    body = [r for r in rows if r and not r.startswith("#")]
    path = tmp_path / "with_sigma.csv"
    path.write_text("\n".join([body[0] + ",sigma"] + [r + ",5" for r in body[1:]]) + "\n")
    assert main(["plan", str(path), "--yaw-deg", "30", "--translation", "200,1000,50", "--json", "-"]) == 0
    agent = json.loads(capsys.readouterr().out)["agents"]["uav2"]
    assert agent["sigma_m"] == 5.0 and agent["rms_waypoint_sigma_m"] == pytest.approx(plan_agent(_good(), ASSUMED).prediction.rms_waypoint_sigma_m)


def test_plan_predicts_the_region_from_noisy_draws_and_reproduces_with_the_seed():
    traj = read_trajectories_csv(GOOD)["uav2"]
    params = PlanParams(sigma_m=5.0, yaw_deg=30.0, translation_m=(200.0, 1000.0, 50.0), region_trials=6, seed=3)
    first, again = plan_agent(traj, params), plan_agent(traj, params)
    region = first.prediction.region_95
    assert region["trials"] == 6 and region["with_region"] >= 5
    width = np.asarray(region["waypoint_half_width_m"]["median"])
    np.testing.assert_array_equal(width, again.prediction.region_95["waypoint_half_width_m"]["median"])
    # at least the Gaussian 95 % half-width of the CRLB, at most a few times it on this good geometry
    gaussian = np.median(np.sqrt(7.81) * first.world_sigmas.waypoint_sigma_m, axis=0)
    assert np.all(width >= 0.7 * gaussian) and np.all(width <= 5 * gaussian)
    off = plan_agent(traj, dataclasses.replace(params, region_trials=0))
    assert off.prediction.region_95 is None


@pytest.mark.parametrize("value", ["-1", "5000", "x"])
def test_bad_region_trials_are_one_line(value, capsys):
    assert main(["plan", str(GOOD), "--sigma", "5", "--region-trials", value]) == 1
    err = capsys.readouterr().err
    assert "--region-trials" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("bias", [False, True])
def test_a_plan_with_the_range_scale_is_the_crlb_with_its_column(bias):
    """--estimate-scale: the pose block and the scale's sigma are those of sigma^2 (J^T J)^-1 with J
    the Pose3 rows and the measurement model's calibration columns (1 for b, |p - x| for k)."""
    traj = _good()
    params = dataclasses.replace(ASSUMED, estimate_bias=bias, estimate_scale=True, region_trials=0)
    result = plan_agent(traj, params)
    # determined (at sigma 5 m the scale's column leaves the 95 % ellipsoids above a fifth of the range: weak)
    assert result.status in (Status.OK, Status.WEAK) and result.estimate_scale and result.range_scale == 0.0
    pose = gtsam.Pose3(gtsam.Rot3(ASSUMED.world_R_local), np.array(ASSUMED.translation_m))
    ranges = np.linalg.norm(traj.local_position_m @ ASSUMED.world_R_local.T + ASSUMED.translation_m - traj.ref_position_m, axis=1)
    _, jac = range_errors_and_jacobian(pose, traj.ref_position_m, traj.local_position_m, ranges)
    columns = ([np.ones_like(ranges)] if bias else []) + [ranges]
    crlb = 25.0 * np.linalg.inv(np.column_stack([jac, *columns]).T @ np.column_stack([jac, *columns]))
    np.testing.assert_allclose(result.covariance, crlb[:6, :6], rtol=1e-6)
    assert result.range_scale_sigma == pytest.approx(np.sqrt(crlb[-1, -1]), rel=1e-6)
    leverages = [w["leverage"] for w in result.prediction.waypoint_information]
    assert sum(leverages) == pytest.approx(6.0 + 1 + bias, rel=1e-9)  # the leverages sum to the unknowns
    assert result.covariance[3, 3] > plan_agent(traj, dataclasses.replace(ASSUMED, estimate_bias=bias, region_trials=0)).covariance[3, 3]


def test_plan_cli_takes_the_range_scale(capsys):
    assert main(["plan", str(GOOD), "--sigma", "5", "--yaw-deg", "30", "--translation", "200,1000,50", "--estimate-scale", "--region-trials", "0",
                 "--json", "-"]) == 0
    agent = json.loads(capsys.readouterr().out)["agents"]["uav2"]
    assert agent["range_scale"] == 0.0 and agent["range_scale_sigma"] > 0


def test_a_robust_plan_solves_its_draws_robustly_and_keeps_the_least_squares_bound(capsys):
    """plan --robust: the draws go through the robust pipeline (each reports outlier flags); on
    Gaussian draws its one-sided 3-sigma test flags few clean ranges (expected about 0.1 %; band:
    at most 1.5 % of 30 x 20 ranges); the Gaussian bound is the least-squares one, exactly."""
    traj = _good()
    params = dataclasses.replace(ASSUMED, region_trials=30, seed=5)
    robust = plan_agent(traj, dataclasses.replace(params, robust="huber"))
    plain = plan_agent(traj, params)
    np.testing.assert_allclose(robust.covariance, plain.covariance, rtol=1e-12)
    region = robust.prediction.region_95
    assert region["solved"] >= 28 and region["outlier_false_alarm_fraction"] is not None
    assert region["outlier_false_alarm_fraction"] <= 0.015
    assert plain.prediction.region_95["outlier_false_alarm_fraction"] is None
    assert main(["plan", str(GOOD), "--sigma", "5", "--robust", "tukey", "--region-trials", "4"]) == 0
    assert "flags" in capsys.readouterr().out
    with pytest.raises(InputError, match="robust must be one of huber, cauchy, tukey"):
        PlanParams(sigma_m=5.0, robust="l1")


def test_a_drift_plan_is_the_chains_bound_and_never_below_the_rigid_one(capsys):
    """plan --ins-drift: the drift chain started at the assumed transform on the noise-free ranges.
    The rigid frame is the chain with its random walks held at zero, and holding parameters can
    only shrink a Cramer-Rao bound, so every waypoint's predicted variance along every world axis is
    at least the rigid plan's (Loewner order, checked per axis)."""
    from fglocal.core.drift_spec import DriftSpec

    traj = _good()
    assumed = PlanParams(sigma_m=5.0, region_trials=0)  # the identity transform
    rigid = plan_agent(traj, assumed)
    drift = plan_agent(traj, dataclasses.replace(assumed, ins_drift=DriftSpec(window_s=100.0)))
    assert drift.drift is not None and drift.drift.waypoints == 20 and drift.world_sigmas is not None
    assert np.all(drift.world_sigmas.waypoint_sigma_m >= rigid.world_sigmas.waypoint_sigma_m * (1 - 1e-6))
    assert drift.prediction.rms_waypoint_sigma_m > rigid.prediction.rms_waypoint_sigma_m
    np.testing.assert_allclose(drift.waypoints_world_m, rigid.waypoints_world_m, atol=1e-6)  # the chain sits at the truth
    assert main(["plan", str(GOOD), "--sigma", "5", "--ins-drift", "window=100", "--region-trials", "0"]) == 0
    assert "drift chain: 20 waypoint variables" in capsys.readouterr().out
    with pytest.raises(InputError, match="ins_drift must be None or a fglocal.DriftSpec"):
        PlanParams(sigma_m=5.0, ins_drift="time=0.1")


def test_a_drift_plan_the_chain_cannot_condition_is_unobservable_in_one_sentence():
    """Known limit: at the examples' transform the 6-DOF chain with one range per waypoint has a
    condition number near 6e10 and gtsam's iSAM2 declares it indeterminate; the plan says so
    (unobservable, singular_information, what to change) rather than raising."""
    from fglocal.core.drift_spec import DriftSpec

    result = plan_agent(_good(), dataclasses.replace(ASSUMED, region_trials=0, ins_drift=DriftSpec(window_s=100.0)))
    assert result.status == Status.UNOBSERVABLE and result.world_R_local is None
    assert [f.code.value for f in result.findings] == ["singular_information"] and "give more ranges per waypoint" in result.status_reason
