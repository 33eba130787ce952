"""``fglocal solve --truth``: errors, pose NEES and region share against simulate's truth JSON or a truth CSV."""

import json
import warnings
from pathlib import Path

import gtsam
import numpy as np
import pytest

import fglocal
from fglocal.cli.main import main
from fglocal.io.truth_files import AgentTruthRecord, read_truth_file
from fglocal.simulation.truth import compare_to_truth, pose_nees
from tests.tolerances import TRUTH_NEES_MEDIAN_BAND, TRUTH_NOISELESS_M, TRUTH_REGION_SHARE_MIN

ROOT = Path(__file__).resolve().parents[1]


def _record(scenario, agent=None):
    truth = scenario.truth_of(agent)
    return AgentTruthRecord(truth.world_R_local, truth.world_t_local, truth.world_position_m)


def test_pose_nees_is_the_quadratic_form_in_the_estimates_tangent(rng):
    estimate = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(scale=500.0, size=3))
    a = rng.normal(size=(6, 6)) * np.array([1e-3] * 3 + [10.0] * 3)[:, None]  # rad and m rows
    covariance = a @ a.T
    xi = rng.multivariate_normal(np.zeros(6), covariance)
    value, dof = pose_nees(estimate, estimate.retract(xi), covariance)
    assert dof == 6
    np.testing.assert_allclose(value, xi @ np.linalg.solve(covariance, xi), rtol=1e-6)


def test_noise_free_truth_gives_zero_errors():
    scenario = fglocal.simulate(30, sigma_m=1e-4, seed=1)
    problem = scenario.problem()
    c = compare_to_truth(fglocal.solve_agent(problem), _record(scenario), problem)
    assert c.waypoint_error_max_m <= TRUTH_NOISELESS_M and c.translation_error_m <= TRUTH_NOISELESS_M
    assert c.rotation_error_deg <= 1e-2 and c.region_share == 1.0 and c.waypoint_dims == 3 and c.pose_nees_dof == 6


def test_nees_and_region_share_on_seeded_problems_are_honest():
    """Statistical: 40 seeded 60 dB problems, N = 30: the median pose NEES in TRUTH_NEES_MEDIAN_BAND
    (chi-square(6)) and the mean share of true waypoints in the 95 % region >= TRUTH_REGION_SHARE_MIN."""
    values, shares = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in range(40):
            scenario = fglocal.simulate(30, snr_db=60.0, seed=seed)
            problem = scenario.problem()
            c = compare_to_truth(fglocal.solve_agent(problem), _record(scenario), problem)
            values.append(c.pose_nees)
            shares.append(c.region_share)
    low, high = TRUTH_NEES_MEDIAN_BAND
    assert low <= np.median(values) <= high, np.median(values)
    assert np.mean(shares) >= TRUTH_REGION_SHARE_MIN, np.mean(shares)


def test_solve_truth_json_in_the_summary_and_the_json(tmp_path, capsys):
    csv = tmp_path / "two.csv"
    assert main(["simulate", "--n", "20", "--snr", "40", "--agents", "2", "--seed", "3", "-o", str(csv)]) == 0
    out = tmp_path / "out.json"
    assert main(["solve", str(csv), "--truth", str(tmp_path / "two.truth.json"), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    report = json.loads(out.read_text())
    truth = json.loads((tmp_path / "two.truth.json").read_text())
    for name, agent in report["agents"].items():
        record = agent["truth"]
        assert f"agent {name} truth: waypoint error RMS" in text
        assert set(record) >= {"waypoint_error_rms_m", "waypoint_error_max_m", "rotation_error_deg", "translation_error_m",
                               "pose_nees", "pose_nees_dof", "region_share", "gaussian_share", "notes"}
        expected = np.linalg.norm(np.array(agent["translation"]) - truth["agents"][name]["translation"])
        assert record["translation_error_m"] == pytest.approx(expected, rel=1e-9)
        errors = np.linalg.norm(np.array([w["world_m"] for w in agent["waypoints"]]) - truth["agents"][name]["world_position_m"], axis=1)
        assert record["waypoint_error_max_m"] == pytest.approx(errors.max(), rel=1e-9)
        assert 0.0 <= record["region_share"] <= 1.0


def test_solve_plot_draws_the_truth_it_was_given(tmp_path, capsys, monkeypatch):
    """--truth with --plot hands each agent's true positions to the figure (its truth lines and the
    error panel), a truth CSV without heights as NaN z."""
    import fglocal.io.plotting as plotting

    drawn = {}
    real = plotting.plot_solve

    def recording(problems, results, truth=None, title=""):
        drawn.update(truth or {})
        return real(problems, results, truth=truth, title=title)

    monkeypatch.setattr(plotting, "plot_solve", recording)
    csv = tmp_path / "two.csv"
    assert main(["simulate", "--n", "12", "--snr", "40", "--agents", "2", "--seed", "3", "-o", str(csv)]) == 0
    assert main(["solve", str(csv), "--truth", str(tmp_path / "two.truth.json"), "--plot", str(tmp_path / "two.png"), "--no-region"]) == 0
    truth = json.loads((tmp_path / "two.truth.json").read_text())
    assert set(drawn) == {"uav2", "uav3"} and (tmp_path / "two.png").stat().st_size > 0
    for name, positions in drawn.items():
        np.testing.assert_allclose(positions, truth["agents"][name]["world_position_m"])
    from fglocal.cli.solve import _positions3

    assert np.isnan(_positions3(np.ones((4, 2)))[:, 2]).all()


def test_a_truth_csv_of_the_planar_model_compares_horizontal_positions(tmp_path, capsys):
    rows = 400
    measurements = (ROOT / "scenarios" / "plaza1.csv").read_text().splitlines()
    truth_lines = (ROOT / "scenarios" / "plaza1_truth.csv").read_text().splitlines()
    (tmp_path / "cut.csv").write_text("\n".join(measurements[:2 + rows]) + "\n")  # comment, header, rows
    (tmp_path / "cut_truth.csv").write_text("\n".join(truth_lines[:2 + rows]) + "\n")
    out = tmp_path / "out.json"
    assert main(["solve", str(tmp_path / "cut.csv"), "--model", "planar", "--truth", str(tmp_path / "cut_truth.csv"), "--json", str(out)]) == 0
    record = json.loads(out.read_text())["agents"]["plaza1"]["truth"]
    assert record["waypoint_dims"] == 2 and record["pose_nees"] is None and "no pose" in record["notes"][0]
    assert record["waypoint_error_rms_m"] > 0 and 0.0 <= record["region_share"] <= 1.0
    assert "(horizontal)" in capsys.readouterr().out


@pytest.mark.parametrize("content, name, message", [
    ("t,x\n1,2\n", "a_truth.csv", "missing column 'y'"),
    ("", "b_truth.csv", "empty"),
    ("x,y\n1,oops\n", "c_truth.csv", "line 2: a non-numeric"),
    ('{"agents": {"uav2": {"rotation": [1, 2]}}}', "d.truth.json", "not a truth JSON"),
])
def test_bad_truth_files_are_one_line(tmp_path, content, name, message):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(fglocal.InputError, match=message) as caught:
        read_truth_file(path)
    assert "\n" not in str(caught.value)


def test_a_truth_of_another_file_stops_with_one_line(tmp_path, capsys):
    (tmp_path / "short_truth.csv").write_text("x,y\n1,2\n3,4\n")
    assert main(["solve", str(ROOT / "scenarios" / "dstg_flight.csv"), "--no-region", "--truth", str(tmp_path / "short_truth.csv")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "11 ranges but its truth 2 positions" in err[0]
    assert main(["solve", str(ROOT / "scenarios" / "dstg_flight.csv"), "--truth", str(tmp_path / "missing.json")]) == 1
    assert "cannot read it" in capsys.readouterr().err


def test_truth_with_a_network_is_refused(tmp_path, capsys):
    (tmp_path / "t.truth.json").write_text("{}")
    assert main(["solve", str(ROOT / "scenarios" / "dstg_flight.csv"), "--network", "--truth", str(tmp_path / "t.truth.json")]) == 1
    assert "--truth compares agent-by-agent solves" in capsys.readouterr().err


def test_a_drift_chains_gaussian_share_uses_each_waypoints_own_covariance():
    """--truth on a drift chain: the Gaussian share is over each range's own position covariance
    on the chain (world_sigmas), not the first waypoint's frame covariance carried to every INS
    point. On this seeded drifting run the carried covariance is some 30 times larger (median
    trace) and held every true position (share 1.0); the chain's own gives 0.971."""
    import gtsam
    from scipy import stats

    from fglocal.pipeline.uncertainty import point_covariances_world
    from fglocal.simulation.sweep import waypoint_coverage
    from tests.drift_sampling import drifting_run

    problem, world, _ = drifting_run(np.random.default_rng(2), duration_s=200.0, sigma_m=0.3, heading_drift_deg_s=0.3, walk_m_per_sqrt_s=0.05)
    result = fglocal.solve_agent(problem, fglocal.SolveParams(model="planar", ins_drift=fglocal.DriftSpec(), region=None))
    assert result.world_sigmas is not None
    _, share = waypoint_coverage(result, world, problem.local_position_m)
    err = (world - result.waypoints_world_m)[:, :2]

    def inside(covs):
        return float(np.mean(np.einsum("ni,nij,nj->n", err, np.linalg.inv(covs[:, :2, :2]), err) <= stats.chi2.ppf(0.95, 2)))

    assert share == pytest.approx(inside(result.world_sigmas.waypoint_covariance_m2), abs=1e-12)
    pose = gtsam.Pose3(gtsam.Rot3(result.world_R_local), np.asarray(result.world_t_local))
    carried = inside(point_covariances_world(pose, problem.local_position_m, result.covariance))
    assert share < 0.99 < carried, (share, carried)
