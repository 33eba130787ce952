"""Range calibration: the range scale error beside the bias, one mechanism for both, in every model."""

import json

import numpy as np
import pytest

from fglocal import RangeProblem, SolveParams, Status, solve_agent
from fglocal.cli.main import main
from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement import calibration_columns
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.errors import ProblemError
from fglocal.models import MODELS
from fglocal.pipeline.solve import check_solvable
from tests.test_models import model_problem

EVERY_MODEL = pytest.mark.parametrize("model", list(MODELS.values()), ids=list(MODELS))
TRUE_SCALE, TRUE_BIAS_M = 0.07, 2.0


def calibrated(problem: RangeProblem, rot, trans, scale=TRUE_SCALE, bias=TRUE_BIAS_M, sigma_m=0.0, rng=None):
    """The same geometry with ranges (1 + k) |p - x| + b (+ noise)."""
    dist = np.linalg.norm(problem.local_position_m @ rot.T + trans - problem.ref_position_m, axis=1)
    noise = 0.0 if rng is None else sigma_m * rng.normal(size=len(dist))
    return RangeProblem(problem.ref_position_m, problem.local_position_m, (1 + scale) * dist + bias + noise, sigma_m=sigma_m or None)


def test_the_calibration_counts_and_names():
    both = RangeCalibration(bias=True, scale=True)
    assert both.names == ("bias", "scale") and both.count == 2 and RangeCalibration(scale=True).names == ("scale",)
    assert RangeCalibration.of(True) == RangeCalibration(bias=True) and not RangeCalibration()
    assert both.split(both.vector(1.5, 0.02)) == (1.5, 0.02) and RangeCalibration(scale=True).split([0.03]) == (0.0, 0.03)
    np.testing.assert_allclose(calibration_columns(both, np.array([2.0, 3.0])), [[1.0, 2.0], [1.0, 3.0]])
    params = SolveParams(model="planar", estimate_bias=True, estimate_scale=True)
    assert (params.dof, params.min_solvable, params.min_unique) == (5, 5, 6)
    assert not both.is_physical(-0.6) and both.is_physical(0.07)


def test_too_few_ranges_name_the_scale(rng):
    problem, *_ = model_problem(MODELS["planar"], rng, 4)
    with pytest.raises(ProblemError, match="the range bias and scale"):
        check_solvable(problem, SolveParams(model="planar", estimate_bias=True, estimate_scale=True))


@EVERY_MODEL
@pytest.mark.parametrize("seed", [1, 2])
def test_noise_free_scale_and_bias_are_recovered(model, seed):
    problem, rot, trans = model_problem(model, np.random.default_rng(seed), 25)
    result = solve_agent(calibrated(problem, rot, trans), SolveParams(model=model, estimate_bias=True, estimate_scale=True))
    assert result.status in (Status.OK, Status.AMBIGUOUS), result.status_reason
    assert result.dof == model.dof + 2
    assert result.range_scale == pytest.approx(TRUE_SCALE, abs=1e-7) and result.range_bias_m == pytest.approx(TRUE_BIAS_M, abs=1e-4)
    assert geodesic_angle_rad(result.world_R_local, rot) < 1e-6


@pytest.mark.parametrize("model, trials", [("planar", 16), ("4dof", 12)])
def test_the_scale_is_recovered_within_its_reported_sigma(model, trials):
    z = []
    for seed in range(trials):
        rng = np.random.default_rng(100 + seed)
        problem, rot, trans = model_problem(MODELS[model], rng, 40)
        result = solve_agent(calibrated(problem, rot, trans, bias=0.0, sigma_m=3.0, rng=rng), SolveParams(model=model, estimate_scale=True))
        z.append((result.range_scale - TRUE_SCALE) / result.range_scale_sigma)
    z = np.array(z)
    assert np.all(np.abs(z) < 3.5), z
    assert abs(z.mean()) < 0.7 and 0.5 < z.std() < 1.5, (z.mean(), z.std())


def test_the_fisher_rank_includes_the_calibration(rng):
    problem, rot, trans = model_problem(MODELS["planar"], rng, 20)
    result = solve_agent(calibrated(problem, rot, trans, sigma_m=1.0, rng=rng), SolveParams(model="planar", estimate_bias=True, estimate_scale=True))
    assert result.fisher.rank == 5 and len(result.fisher.singular_values) == 5
    assert result.observability.fisher.names == ("yaw", "t_x", "t_y", "bias", "scale")


def test_the_screen_holds_the_scale_at_the_start_and_the_polish_frees_it(rng):
    from fglocal.initialization.starts import Start
    from fglocal.pipeline.search import SearchSettings, search

    model = MODELS["planar"]
    problem, rot, trans = model_problem(model, rng, 20)
    problem = calibrated(problem, rot, trans)
    norm = model.normalization(problem)
    start = Start("truth", rot, norm.translation_to_normalized(rot, trans), TRUE_BIAS_M / norm.scale_m, 0.03)
    outcome = search(model, [start], norm, norm.apply(problem), SearchSettings(), RangeCalibration(bias=True, scale=True))
    assert outcome.candidates[0].scale == 0.03  # held fixed while screening
    result = solve_agent(problem, SolveParams(model=model, estimate_bias=True, estimate_scale=True), initial=None)
    assert result.range_scale == pytest.approx(TRUE_SCALE, abs=1e-7)


def test_cli_estimate_scale_json(tmp_path, capsys, rng):
    problem, rot, trans = model_problem(MODELS["planar"], rng, 25)
    problem = calibrated(problem, rot, trans, sigma_m=0.5, rng=rng)
    rows = "".join(",".join(repr(float(v)) for v in [*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k]]) + ",0.5\n"
                   for k in range(25))
    path, out = tmp_path / "scaled.csv", tmp_path / "r.json"
    path.write_text("ref_x,ref_y,ref_z,local_x,local_y,local_z,range,sigma\n" + rows)
    assert main(["solve", str(path), "--model", "planar", "--estimate-scale", "--estimate-bias", "--json", str(out)]) == 0
    assert "range scale error" in capsys.readouterr().out
    agent = json.loads(out.read_text())["agents"]["agent"]
    assert abs(agent["range_scale"] - TRUE_SCALE) < 4 * agent["range_scale_sigma"] and agent["dof"] == 5
    assert agent["model_covariance"]["parameters"] == ["yaw", "t_x", "t_y"] and agent["partial"] is None and agent["drift"] is None


def test_the_region_profiles_the_scale_out(rng):
    problem, rot, trans = model_problem(MODELS["4dof"], rng, 30)
    noisy = calibrated(problem, rot, trans, sigma_m=1.0, rng=rng)
    result = solve_agent(noisy, SolveParams(model="4dof", estimate_bias=True, estimate_scale=True))
    assert result.region is not None and result.region.minima[0]["scale"] == pytest.approx(result.range_scale, abs=1e-6)
    assert result.region.contains_waypoints(problem.local_position_m @ rot.T + trans).mean() >= 0.9


def test_a_scale_no_sensor_has_is_named_not_a_crash():
    """12 ranges at 60 m noise: every minimum needs 1 + k = 0.38; the fit is reported as inconsistent, with the reason."""
    rng = np.random.default_rng([7, 14])
    problem, rot, trans = model_problem(MODELS["planar"], rng, 12)
    result = solve_agent(calibrated(problem, rot, trans, scale=0.05, sigma_m=60.0, rng=rng),
                         SolveParams(model="planar", estimate_bias=True, estimate_scale=True))
    assert result.status == Status.INCONSISTENT and "no ranging sensor has" in result.status_reason
    assert any(f.code.value == "nonphysical_scale" for f in result.findings)


@pytest.mark.parametrize("model_name", ["planar", "6dof"])
@pytest.mark.parametrize("free", [RangeCalibration(), RangeCalibration(bias=True, scale=True), RangeCalibration(scale=True)])
def test_the_compiled_screen_carries_the_scale_as_the_numpy_screen_does(model_name, free):
    from fglocal.pipeline.search import screen

    model = MODELS[model_name]
    for seed in range(3):
        rng = np.random.default_rng(600 + seed)
        problem, rot, trans = model_problem(model, rng, 15)
        problem = calibrated(problem, rot, trans, sigma_m=2.0, rng=rng)
        norm = model.normalization(problem)
        data = norm.apply(problem)
        init = model.initial_starts(problem, norm, data, SolveParams(model=model, estimate_bias=True, estimate_scale=True))
        starts = [s for s in init.starts]
        values = np.array([[TRUE_BIAS_M / norm.scale_m, 0.05]] * len(starts))  # held, or the start of the free ones
        args = (model, np.stack([s.rotation for s in starts]), np.stack([s.translation_n for s in starts]), values, data.ref, data.local,
                data.ranges, data.weights, 100, free)
        _, _, numpy_calib, numpy_cost, _ = screen(*args, rel_tol=1e-10, compiled=False)
        _, _, numba_calib, numba_cost, _ = screen(*args, rel_tol=1e-10, compiled=True)
        assert numba_cost.min() == pytest.approx(numpy_cost.min(), rel=1e-6)
        np.testing.assert_allclose(numba_calib[np.argmin(numba_cost)], numpy_calib[np.argmin(numpy_cost)], rtol=1e-4, atol=1e-7)
        if not free.scale:
            assert np.all(numba_calib[:, 1] == 0.05)
