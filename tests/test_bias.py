"""Range bias: the factor with a bias key, joint estimation, recovery within the reported sigma."""

import json

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11

from fglocal import SolveParams, solve_agent
from fglocal.cli.main import main
from fglocal.factors.model import model_range_factor, model_range_factors
from tests.field_sampling import field_problem
from tests.tolerances import FACTOR_ERROR_M, JACOBIAN_REL

KEY, BIAS, POINT = gtsam.symbol("x", 4), gtsam.symbol("b", 4), gtsam.symbol("p", 4)
TRUE_BIAS_M = 25.0


def test_bias_factor_matches_gtsam_range_factor_with_transform_bias(rng):
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(scale=800.0, size=3))
    ref, local = rng.normal(scale=500.0, size=3), rng.normal(scale=500.0, size=3)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 1.5)
    (ours,) = model_range_factors("6dof", KEY, ref, local, 900.0, noise, BIAS)
    builtin = gtsam.RangeFactorWithTransformBias3D(KEY, POINT, BIAS, 900.0, noise, gtsam.Pose3(gtsam.Rot3(), local))
    mine, theirs = gtsam.Values(), gtsam.Values()
    for values in (mine, theirs):
        values.insert(KEY, pose)
    mine.insert(BIAS, np.array([7.5]))
    theirs.insert(BIAS, 7.5)  # gtsam's bias is a double
    theirs.insert(POINT, ref)
    assert abs(ours.unwhitenedError(mine)[0] - builtin.unwhitenedError(theirs)[0]) < FACTOR_ERROR_M


def test_bias_factor_jacobians_match_numerical_derivatives(rng):
    ref, local = rng.normal(scale=500.0, size=(6, 3)), rng.normal(scale=500.0, size=(6, 3))
    factor = model_range_factor("6dof", KEY, ref, local, rng.uniform(500, 1500, 6), None, BIAS)
    pose, bias = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(scale=800.0, size=3)), np.array([3.0])

    def error_at(p, b):
        values = gtsam.Values()
        values.insert(KEY, p)
        values.insert(BIAS, b)
        return factor.unwhitenedError(values)

    values = gtsam.Values()
    values.insert(KEY, pose)
    values.insert(BIAS, bias)
    linear = factor.linearize(values)
    numeric_pose = numericalDerivative11(lambda p: error_at(p, bias), pose, delta=1e-5)
    np.testing.assert_allclose(linear.jacobian()[0][:, :6], numeric_pose, atol=JACOBIAN_REL * np.abs(numeric_pose).max() * 10)
    np.testing.assert_allclose(linear.jacobian()[0][:, 6:], numericalDerivative11(lambda b: error_at(pose, b), bias, delta=1e-5), atol=1e-8)


@pytest.mark.parametrize("model, aligned, trials", [("6dof", False, 12), ("4dof", True, 20)])
def test_bias_is_recovered_within_its_reported_sigma(model, aligned, trials):
    z = []
    for seed in range(trials):
        problem, *_ = field_problem(np.random.default_rng(seed), 30, sigma_m=5.0, gravity_aligned=aligned, bias_m=TRUE_BIAS_M)
        result = solve_agent(problem, SolveParams(model=model, estimate_bias=True))
        z.append((result.range_bias_m - TRUE_BIAS_M) / result.range_bias_sigma_m)
    z = np.array(z)
    assert np.all(np.abs(z) < 3.5), z
    assert abs(z.mean()) < 0.6 and 0.5 < z.std() < 1.5, (z.mean(), z.std())


def test_zero_bias_is_estimated_near_zero_and_sigma_is_estimated_with_one_more_dof(rng):
    problem, *_ = field_problem(rng, 20, sigma_m=4.0, give_sigma=False)
    result = solve_agent(problem, SolveParams(model="4dof", estimate_bias=True))
    assert abs(result.range_bias_m) < 4 * result.range_bias_sigma_m and result.dof == 5
    assert result.sigma_m == pytest.approx(np.sqrt(np.sum(result.residuals_m**2) / 15), rel=1e-9)


def test_cli_estimate_bias_json(tmp_path, capsys, rng):
    problem, *_ = field_problem(rng, 25, sigma_m=3.0, bias_m=TRUE_BIAS_M)
    rows = "".join(",".join(repr(float(v)) for v in [*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k]]) + ",3\n" for k in range(25))
    path, out = tmp_path / "biased.csv", tmp_path / "r.json"
    path.write_text("ref_x,ref_y,ref_z,local_x,local_y,local_z,range,sigma\n" + rows)
    assert main(["solve", str(path), "--model", "4dof", "--estimate-bias", "--json", str(out)]) == 0
    assert "range bias" in capsys.readouterr().out
    agent = json.loads(out.read_text())["agents"]["agent"]
    assert abs(agent["range_bias_m"] - TRUE_BIAS_M) < 4 * agent["range_bias_sigma_m"] and agent["dof"] == 5


@pytest.mark.parametrize("seed", [0, 1])
def test_bias_with_outliers_4dof_robust(seed):
    problem, rot, trans, mask = field_problem(np.random.default_rng(seed), 30, sigma_m=5.0, bias_m=TRUE_BIAS_M, outlier_fraction=0.2)
    result = solve_agent(problem, SolveParams(model="4dof", robust="tukey", estimate_bias=True))
    assert np.array_equal(np.array(result.outliers), mask)
    assert abs(result.range_bias_m - TRUE_BIAS_M) < 3 * result.range_bias_sigma_m
