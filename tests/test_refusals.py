"""One line, never a traceback (issue 23, item 2): absurd numbers, addresses, strings and booleans
where numbers or flags belong, and the library's entry points given wrong types and shapes, are
refused with fglocal's own one-line errors naming the argument."""

from pathlib import Path

import gtsam
import numpy as np
import pytest

import fglocal
from tests.processes import run_cli as run

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "scenarios" / "dstg_flight.csv"
PLAN = ROOT / "scenarios" / "plan_good.csv"




@pytest.mark.parametrize("argv, needle", [
    (["solve", FLIGHT, "--ins-drift", "time=1e300"], "time=1e+300: give at most"),
    (["solve", FLIGHT, "--ins-drift", "window=1e300"], "window=1e+300: give at most"),
    (["plan", PLAN, "--sigma", "1", "--translation", "1e300,0,0"], "--translation"),
    (["solve", FLIGHT, "--dask", "not an address"], "--dask 'not an address' is not a scheduler address"),
    (["solve", FLIGHT, "--network", "--dask", "tcp://host"], "--dask"),
    (["sweep", "--snr", "20", "--n", "7", "--trials", "1", "--dask", "not an address", "--out", "{tmp}/s.jsonl"], "not a scheduler address"),
    (["simulate", "--n", "10", "--snr", "250", "-o", "{tmp}/x.csv"], "--snr 250"),
    (["sweep", "--snr", "200", "--n", "7", "--trials", "1", "--out", "{tmp}/s.jsonl"], "--snr 200"),
])
def test_absurd_numbers_and_addresses_are_one_line(argv, needle, capsys, tmp_path, recwarn):
    argv = [str(a).replace("{tmp}", str(tmp_path)) for a in argv]
    code, err = run(argv, capsys)
    assert code in (1, 2), err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("fglocal: error:") and needle in lines[0], err
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)], "overflow warnings"
    assert not list(tmp_path.iterdir()), "nothing is written"


@pytest.mark.parametrize("snr", [160.0, 100.0])
def test_every_snr_the_parser_accepts_simulates(snr):
    """The cap is where simulate works: 160 dB gives sigma 1e-8 of the mean distance."""
    scenario = fglocal.simulate(10, snr_db=snr, seed=0)
    assert all(s > 0 for s in scenario.sigma_m.values())


@pytest.mark.parametrize("snr", [161.0, 250.0, "30", True])
def test_simulate_names_snr_db_and_its_range(snr):
    with pytest.raises(fglocal.InputError, match="snr_db") as info:
        fglocal.simulate(10, snr_db=snr, seed=0)
    assert "\n" not in str(info.value) and "sigma_m" not in str(info.value)


def test_a_sweep_grid_above_the_snr_cap_is_refused():
    from fglocal.simulation.sweep import SweepGrid

    with pytest.raises(fglocal.InputError, match="--snr 20,200: give SNR levels from -160 to 160 dB"):
        SweepGrid(snr_db=(20, 200), n=(7,), trials=1)


PROBLEM = fglocal.simulate(10, snr_db=30, seed=0).problem()


@pytest.mark.parametrize("call, needle", [
    (lambda: fglocal.cramer_rao_bound(np.eye(3), np.zeros(3), np.zeros((5, 2)), np.zeros((5, 2)), 1.0), "ref_position_m must be an array of shape (N, 3)"),
    (lambda: fglocal.cramer_rao_bound(np.eye(3), np.zeros(3), np.zeros((5, 3)), np.zeros((4, 3)), 1.0), "local_position_m"),
    (lambda: fglocal.cramer_rao_bound(np.eye(3), np.zeros(3), np.zeros((5, 3)), np.zeros((5, 3)), -1.0), "sigma_m"),
    (lambda: fglocal.cramer_rao_bound("R", np.zeros(3), np.zeros((5, 3)), np.zeros((5, 3)), 1.0), "world_R_local"),
    (lambda: fglocal.problem_crlb("x", np.eye(3), np.zeros(3)), "problem_crlb: problem"),
    (lambda: fglocal.world_sigmas(gtsam.Pose3(), np.eye(3), np.zeros((4, 3))), "world_sigmas: covariance must be an array of shape (6, 6)"),
    (lambda: fglocal.world_sigmas("pose", np.eye(6), np.zeros((4, 3))), "world_sigmas: world_T_local"),
    (lambda: fglocal.point_covariances_world(gtsam.Pose3(), np.zeros((4, 2)), np.eye(6)), "local_points_m"),
    (lambda: fglocal.add_reference_ranges("x", gtsam.Values(), 1, PROBLEM), "add_reference_ranges: graph"),
    (lambda: fglocal.add_reference_ranges(gtsam.NonlinearFactorGraph(), "v", 1, PROBLEM), "add_reference_ranges: values"),
    (lambda: fglocal.add_reference_ranges(gtsam.NonlinearFactorGraph(), gtsam.Values(), "k", PROBLEM), "pose_key"),
    (lambda: fglocal.add_reference_ranges(gtsam.NonlinearFactorGraph(), gtsam.Values(), 1, "p"), "add_reference_ranges: problem"),
    (lambda: fglocal.add_link_ranges("g", gtsam.Values(), 1, 2, np.zeros((2, 3)), np.zeros((2, 3)), [1.0, 2.0]), "add_link_ranges: graph"),
    (lambda: fglocal.add_link_ranges(gtsam.NonlinearFactorGraph(), gtsam.Values(), 1, 2, np.zeros((2, 2)), np.zeros((2, 3)), [1.0, 2.0]), "a_local_m"),
    (lambda: fglocal.nees("a", "b"), "err_xi"),
    (lambda: fglocal.nees(np.zeros(6), np.eye(3)), "covariance must be an array of shape (6, 6)"),
    (lambda: fglocal.sdp_initialize("x"), "sdp_initialize: problem"),
    (lambda: fglocal.linear_initialize("x"), "linear_initialize: problem"),
    (lambda: fglocal.initial_pose("x"), "initial_pose: problem"),
    (lambda: fglocal.refine_lm("x", gtsam.Pose3()), "refine_lm: problem"),
    (lambda: fglocal.refine_lm(PROBLEM, "start"), "refine_lm: initial"),
    (lambda: fglocal.refine_gradient_flow(PROBLEM, 3), "refine_gradient_flow: initial"),
    (lambda: fglocal.project_to_so3("x"), "matrix"),
    (lambda: fglocal.project_to_so3(np.eye(2)), "matrix must be an array of shape (..., 3, 3)"),
    (lambda: fglocal.SolveParams(estimate_bias="yes"), "estimate_bias must be True or False, got 'yes'"),
    (lambda: fglocal.SolveParams(estimate_scale="False"), "estimate_scale must be True or False"),
    (lambda: fglocal.SolveParams(refit_inliers=1), "refit_inliers must be True or False"),
    (lambda: fglocal.SolveParams(robust_k="a"), "robust_k"),
    (lambda: fglocal.SolveParams(outlier_sigma=None), "outlier_sigma"),
    (lambda: fglocal.SolveParams(search="fast"), "search must be a fglocal SearchSettings"),
    (lambda: fglocal.RangeTracker(model=gtsam.Pose3()), "model must be one of 6dof, 4dof, planar (or a fglocal.Model), got Pose3"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], 10.0, t="abc"), "t must be a finite time"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], True), "range_m must be a positive distance"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], "10"), "range_m must be a positive distance"),
    (lambda: fglocal.range_factor(1, True, 1.0, [0, 0, 0], [1, 2, 3]), "range_m"),
    (lambda: fglocal.RangeTracker(sigma_m=True), "sigma_m"),
])
def test_library_entry_points_refuse_wrong_types_and_shapes(call, needle):
    """On the old code each raised a raw ValueError/TypeError/AttributeError, a multi-line message,
    or (the flags, booleans as ranges) nothing at all."""
    with pytest.raises(fglocal.InputError) as info:
        call()
    assert needle in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_a_flag_given_as_a_numpy_bool_is_a_flag():
    assert fglocal.SolveParams(estimate_bias=np.bool_(True)).estimate_bias is True


@pytest.mark.parametrize("kwargs, needle", [
    ({"accuracy_m": -1}, "accuracy_m must be a positive number of metres"),
    ({"accuracy_m": "5"}, "accuracy_m must be a positive number of metres"),
    ({"workers": 0}, "workers must be a whole number of processes >= 1"),
    ({"workers": 2.0}, "workers must be a whole number of processes >= 1"),
    ({"chunks_per_worker": 0}, "chunks_per_worker must be a whole number >= 1"),
    ({"marginals": "no"}, "marginals must be True or False"),
    ({"region": "x"}, "region must be a fglocal RegionSettings or None"),
])
def test_network_params_refuse_bad_values_in_one_line(kwargs, needle):
    from fglocal.network.solver import NetworkParams

    with pytest.raises(fglocal.InputError) as info:
        NetworkParams(**kwargs)
    assert needle in str(info.value) and "\n" not in str(info.value)
