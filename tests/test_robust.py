"""Robust estimation: per-range m-estimators, the consensus initializer, outlier flags."""

import json
from pathlib import Path

import gtsam
import numpy as np
import pytest

from fglocal import SolveParams, solve_agent
from fglocal.cli.main import main
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.pipeline.consensus import ConsensusSettings, consensus
from fglocal.pipeline.robust import ESTIMATOR_K, robust_noise_model
from tests.field_sampling import field_problem

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
#: Seeds of field_problem(N = 30, sigma 8 m, 20 % outliers +20..300 m) on which plain least squares fails.
LS_FAILS = (0, 4, 7, 8)


def test_gtsam_robust_loss_acts_on_the_whole_factor_norm():
    """Why robust graphs use one factor per range: a robust N-dimensional factor is rho(|e|), not sum rho(e_i)."""
    key = gtsam.symbol("z", 0)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.0)
    factor = gtsam.CustomFactor(gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Unit.Create(3)), [key],
                                lambda this, values, jac: values.atVector(key))
    values = gtsam.Values()
    values.insert(key, np.array([5.0, 0.5, 0.2]))
    assert factor.error(values) == pytest.approx(huber.loss(np.linalg.norm([5.0, 0.5, 0.2])))
    per_component = sum(huber.loss(abs(e)) for e in (5.0, 0.5, 0.2))
    assert abs(factor.error(values) - per_component) > 0.1


def test_robust_noise_model_scale_is_in_sigma():
    model = robust_noise_model("tukey", 10.0)
    assert model.dim() == 1 and ESTIMATOR_K == {"huber": 1.345, "cauchy": 2.385, "tukey": 4.685}


def _pair(seed):
    dirty, rot, trans, mask = field_problem(np.random.default_rng(seed), 30, sigma_m=8.0, gravity_aligned=False, outlier_fraction=0.2)
    clean, *_ = field_problem(np.random.default_rng(seed), 30, sigma_m=8.0, gravity_aligned=False)  # same noise, no outliers
    return clean, dirty, rot, trans, mask


@pytest.mark.parametrize("seed", LS_FAILS)
def test_robust_survives_20_percent_outliers_where_least_squares_fails(seed):
    clean, dirty, rot, trans, mask = _pair(seed)
    e_clean = np.linalg.norm(solve_agent(clean).world_t_local - trans)
    e_ls = np.linalg.norm(solve_agent(dirty).world_t_local - trans)
    result = solve_agent(dirty, SolveParams(robust="cauchy"))
    e_robust = np.linalg.norm(result.world_t_local - trans)
    assert e_ls > 3 * e_clean  # plain least squares follows the outliers
    assert e_robust <= 2 * e_clean, (e_robust, e_clean)
    flags = np.array(result.outliers)
    big = mask & ((dirty.range_m - clean.range_m) > 5 * 8.0)
    assert flags[big].all() and not flags[~mask].any()


def test_consensus_is_deterministic_and_near_the_truth():
    _, dirty, rot, trans, _ = _pair(7)
    a, b = consensus(dirty), consensus(dirty)
    assert all(np.array_equal(x.world_R_local, y.world_R_local) and np.array_equal(x.world_t_local, y.world_t_local) for x, y in zip(a, b))
    assert geodesic_angle_rad(a[0].world_R_local, rot) < np.radians(15)  # a start inside the capture region, not the answer


def test_consensus_subset_sizes():
    auto = ConsensusSettings()
    assert [auto.size("6dof", n, False) for n in (7, 14, 21, 30, 100)] == [7, 7, 7, 10, 10]
    assert auto.size("6dof", 30, True) == 11 and auto.size("4dof", 30, False) == 5 and auto.size("4dof", 30, True) == 6
    assert (auto.num_subsets("6dof"), auto.num_subsets("4dof")) == (300, 80)
    fixed = ConsensusSettings(subsets=50, subset_size=3)
    assert fixed.size("6dof", 30, False) == 7 and fixed.num_subsets("6dof") == 50  # never below the minimal size
    assert ConsensusSettings(subset_size=12).size("6dof", 9, False) == 9  # never more than N


def test_consensus_with_minimal_subsets_still_works():
    _, dirty, rot, _, _ = _pair(7)
    (best, *_) = consensus(dirty, settings=ConsensusSettings(subsets=80, subset_size=7))
    assert geodesic_angle_rad(best.world_R_local, rot) < np.radians(15)


def test_robust_on_clean_data_matches_least_squares():
    clean, _, rot, trans, _ = _pair(4)
    ls, robust = solve_agent(clean), solve_agent(clean, SolveParams(robust="huber"))
    assert not any(robust.outliers)
    assert geodesic_angle_rad(ls.world_R_local, robust.world_R_local) < 1e-6
    np.testing.assert_allclose(robust.world_t_local, ls.world_t_local, atol=1e-4)
    np.testing.assert_allclose(robust.covariance, ls.covariance, rtol=1e-5, atol=1e-12)


def test_robust_4dof_with_unknown_sigma():
    dirty, rot, trans, mask = field_problem(np.random.default_rng(11), 30, sigma_m=5.0, outlier_fraction=0.2, give_sigma=False)
    result = solve_agent(dirty, SolveParams(model="4dof", robust="tukey"))
    flags = np.array(result.outliers)
    assert flags[mask].mean() >= 0.8 and not flags[~mask].any()
    assert result.sigma_estimated and 3.0 < result.sigma_m < 8.0
    assert np.linalg.norm(result.world_t_local - trans) < 5 * result.world_sigmas.translation_sigma_m.max()


def test_cli_robust_json_flags_outliers(tmp_path, capsys):
    _, dirty, _, _, mask = _pair(0)
    rows = "".join(",".join(repr(float(v)) for v in [*dirty.ref_position_m[k], *dirty.local_position_m[k], dirty.range_m[k], 8.0]) + "\n" for k in range(30))
    path, out = tmp_path / "nlos.csv", tmp_path / "r.json"
    path.write_text("ref_x,ref_y,ref_z,local_x,local_y,local_z,range,sigma\n" + rows)
    assert main(["solve", str(path), "--robust", "tukey", "--json", str(out)]) == 0
    assert f"outliers: {int(mask.sum())} of 30 ranges" in capsys.readouterr().out
    agent = json.loads(out.read_text())["agents"]["agent"]
    assert agent["robust"] == {"estimator": "tukey", "k_sigma": 4.685}
    assert agent["outliers"] == mask.tolist() and agent["num_outliers"] == int(mask.sum())


def test_bad_robust_option_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["solve", str(FLIGHT), "--robust", "l1"])
    assert info.value.code == 2 and "--robust" in capsys.readouterr().err


def test_robust_4dof_real_flight_keeps_the_mirror():
    from fglocal import read_measurements_csv

    problem = read_measurements_csv(FLIGHT).agents["uav2"]
    plain, robust = solve_agent(problem, SolveParams(model="4dof")), solve_agent(problem, SolveParams(model="4dof", robust="tukey"))
    assert not any(robust.outliers) and len(robust.alternatives) == 1 and robust.alternatives[0].note.startswith("mirror")
    assert robust.alternatives[0].p_value == pytest.approx(plain.alternatives[0].p_value, abs=1e-6)
    np.testing.assert_allclose(robust.world_t_local, plain.world_t_local, atol=1e-3)


def test_robust_6dof_real_flight_matches_least_squares():
    """No range of the real flight is an outlier, so the robust answer is the least-squares one
    (it used to stop in the basin of a worse least-squares minimum: RMS 4.82 against 4.65 m)."""
    from fglocal import read_measurements_csv

    problem = read_measurements_csv(FLIGHT).agents["uav2"]
    plain, robust = solve_agent(problem), solve_agent(problem, SolveParams(robust="tukey"))
    assert not any(robust.outliers) and robust.residual_rms_m == pytest.approx(plain.residual_rms_m, rel=1e-6)
    np.testing.assert_allclose(robust.world_t_local, plain.world_t_local, atol=1e-3)
    assert len(robust.alternatives) == 1 and robust.alternatives[0].note.startswith("mirror")


@pytest.mark.parametrize(("n", "seed"), [(12, 0), (12, 1), (12, 2), (30, 1)])
def test_outlier_flags_are_exactly_the_ranges_left_out(n, seed):
    """sigma unknown: the rejection is iterated to a consistent set, so the estimate is the
    least-squares fit of the ranges not flagged, and every range flagged lies beyond 3 sigma of it
    (at N = 12 a single rejection with the consensus scale broke this in 11 of 15 seeds)."""
    from fglocal import InitialEstimate
    from fglocal.pipeline.refine import refine_lm, residuals_m

    dirty, _, _, mask = field_problem(np.random.default_rng(seed), n, sigma_m=8.0, gravity_aligned=False, outlier_fraction=0.1 if n < 20 else 0.2, give_sigma=False)
    result = solve_agent(dirty, SolveParams(robust="tukey"))
    flags = np.array(result.outliers)
    refit, _ = refine_lm(dirty.subset(~flags), InitialEstimate(result.world_R_local, result.world_t_local, "given"))
    np.testing.assert_allclose(refit.world_t_local, result.world_t_local, atol=1e-3)
    r = residuals_m(dirty, result.world_R_local, result.world_t_local)
    assert np.all(r[flags] < -3 * result.sigma_m) and np.all(r[~flags] >= -3 * result.sigma_m)


def test_outlier_test_is_one_sided_by_default():
    """NLOS only lengthens ranges: a range shorter than the fit is noise, not an outlier."""
    from fglocal.pipeline.robust import is_outlier

    residuals = np.array([-10.0, -2.0, 0.0, 2.0, 10.0])  # predicted - measured [m]
    assert SolveParams().one_sided
    np.testing.assert_array_equal(is_outlier(residuals, 3.0, True), [True, False, False, False, False])
    np.testing.assert_array_equal(is_outlier(residuals, 3.0, False), [True, False, False, False, True])
