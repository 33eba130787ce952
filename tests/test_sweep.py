"""Sweeps: seeded trials, streamed results, resume after an interruption, the same numbers on a
process pool and on a local Dask cluster, the summary and the command line."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fglocal.cli.main import main
from fglocal.errors import InputError
from fglocal.simulation.scenario import simulate
from fglocal.simulation.sweep import SweepGrid, TrialSpec, brute_force_best_cost, format_table, load_results, run_sweep, run_trial, summarize
from tests.processes import default_sigint

SMALL = dict(snr_db=(20.0, 40.0), n=(7, 12), trials=3, seed=7, methods=("sdp_lm", "naive_lm"), brute_force_starts=3)


def _numbers(cells):
    """The summary without its wall-clock fields."""
    return [{k: v for k, v in cell.items() if k != "seconds_per_solve"} for cell in cells]


def _records_without_time(records):
    out = {}
    for key, record in records.items():
        record = json.loads(json.dumps(record))
        for method in record["methods"].values():
            method.pop("seconds")
        out[key] = record
    return out


def test_trial_is_seeded_by_kind_n_and_trial_only():
    spec = TrialSpec("random_walk", 30.0, 9, 4, seed=3, methods=("sdp_lm",))
    a, b = run_trial(spec), run_trial(spec)
    assert _records_without_time({"x": a}) == _records_without_time({"x": b})
    other_snr = run_trial(TrialSpec("random_walk", 10.0, 9, 4, seed=3, methods=("sdp_lm",)))
    assert other_snr["sigma_m"] == pytest.approx(a["sigma_m"] * 10.0)  # same geometry, 20 dB more noise


def test_interrupted_sweep_resumes_to_the_same_summary(tmp_path):
    grid = SweepGrid(**SMALL)
    whole = run_sweep(grid, tmp_path / "whole.jsonl", workers=1, progress=False)
    path = tmp_path / "resumed.jsonl"
    part = run_sweep(grid, path, workers=1, progress=False, max_new_trials=5)
    assert len(part) == 5
    with open(path, "a") as handle:  # a torn write from the interruption
        handle.write('{"id": "random_walk|snr=20|n=7|tri')
    assert len(load_results(path, grid)) == 5
    resumed = run_sweep(grid, path, workers=2, progress=False)
    assert len(resumed) == len(grid.trials_specs()) == 12
    lines = path.read_text().splitlines()
    assert len(lines) == 1 + 12 and all(json.loads(line) for line in lines)
    assert _numbers(summarize(grid, resumed)) == _numbers(summarize(grid, whole))


def test_resuming_with_another_grid_is_refused(tmp_path):
    path = tmp_path / "r.jsonl"
    run_sweep(SweepGrid(**SMALL), path, workers=1, progress=False, max_new_trials=1)
    with pytest.raises(InputError, match="different grid"):
        run_sweep(SweepGrid(**(SMALL | {"trials": 4})), path, workers=1, progress=False)


def test_dask_local_cluster_gives_the_numbers_of_the_local_pool(tmp_path):
    pytest.importorskip("distributed")
    grid = SweepGrid(**SMALL)
    pool = run_sweep(grid, tmp_path / "pool.jsonl", workers=2, progress=False)
    dask = run_sweep(grid, tmp_path / "dask.jsonl", workers=2, dask="local", progress=False)
    assert _records_without_time(pool) == _records_without_time(dask)
    assert _numbers(summarize(grid, pool)) == _numbers(summarize(grid, dask))


def test_summary_cells_and_best_cost():
    grid = SweepGrid(**SMALL)
    records = {spec.id: run_trial(spec) for spec in grid.trials_specs()}
    cells = summarize(grid, records)
    assert len(cells) == 2 * 2 * 2
    for cell in cells:
        for key in ("snr_db", "n", "trials", "rmse_translation_m", "crlb_translation_m", "rmse_rotation_deg", "crlb_rotation_deg", "direction_error_deg_mean"):
            assert key in cell
        assert cell["trials"] == 3
        assert 0.0 <= cell["best_cost_rate"] <= 1.0
        assert cell["gaussian_coverage"] is None or 0.0 <= cell["gaussian_coverage"] <= 1.0
        # only fglocal's default computes the likelihood-ratio region; the paper's methods give the marginal
        assert (cell["region_coverage"] is not None) == (cell["method"] == "fglocal")
    for record in records.values():
        assert record["best_cost"] <= min(m["cost"] for m in record["methods"].values())


def test_brute_force_finds_the_truths_basin(rng):
    scenario = simulate(20, snr_db=60, seed=2)
    from fglocal.localize import solve_agent

    best = brute_force_best_cost(scenario.problem(), 30, rng)
    assert best == pytest.approx(solve_agent(scenario.problem()).cost, rel=1e-6)


def test_sweep_command_writes_json_with_the_required_fields(tmp_path, capsys):
    out = tmp_path / "summary.json"
    code = main(["sweep", "--snr", "30", "--n", "7,10", "--trials", "2", "--seed", "1", "--workers", "1",
                 "--out", str(tmp_path / "r.jsonl"), "--json", str(out), "--no-progress", "--method", "sdp_lm,sdp_gf"])
    assert code == 0
    cells = json.loads(out.read_text())["cells"]
    assert [(c["n"], c["method"]) for c in cells] == [(7, "sdp_lm"), (7, "sdp_gf"), (10, "sdp_lm"), (10, "sdp_gf")]
    assert "RMSE T m" in capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (["sweep", "--snr", "10,nan", "--n", "7"], "--snr 'nan'"),
    (["sweep", "--snr", "10", "--n", "3"], "--n 3"),
    (["sweep", "--snr", "10", "--n", "7", "--kind", "zigzag"], "--kind 'zigzag'"),
    (["sweep", "--snr", "10", "--n", "7", "--method", "bfgs"], "--method 'bfgs'"),
    (["sweep", "--snr", "10", "--n", "7", "--trials", "0"], "--trials 0"),
    (["simulate", "--n", "3", "--snr", "30", "-o", "x.csv"], "--n 3"),
    (["simulate", "--n", "10", "--snr", "nan", "-o", "x.csv"], "--snr 'nan'"),
    (["simulate", "--n", "10", "--snr", "30", "--kind", "loop", "-o", "x.csv"], "--kind 'loop'"),
])
def test_bad_options_give_one_line_naming_the_option(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and err.startswith("fglocal: error:")


def test_simulate_then_solve_as_a_real_subprocess(tmp_path):
    csv_path = tmp_path / "scenario.csv"
    run = lambda *a: subprocess.run([sys.executable, "-m", "fglocal.cli", *a], capture_output=True, text=True, check=True)  # noqa: E731
    run("simulate", "--n", "10", "--snr", "30", "--seed", "1", "--agents", "2", "-o", str(csv_path))
    truth = json.loads((tmp_path / "scenario.truth.json").read_text())
    assert set(truth["agents"]) == {"uav2", "uav3"} and not truth["noiseless"]
    solved = run("solve", str(csv_path), "--json", "-")
    report = json.loads(solved.stdout)
    assert set(report["agents"]) == {"uav2", "uav3"}
    assert all(math.isfinite(a["residual_rms_m"]) for a in report["agents"].values())


def test_imported_trials_are_the_ones_the_grid_would_compute(tmp_path):
    from fglocal.simulation.sweep import import_trials

    small = SweepGrid(**(SMALL | {"n": (7,)}))
    source = tmp_path / "small.jsonl"
    run_sweep(small, source, workers=1, progress=False)
    bigger = SweepGrid(**SMALL)
    target = tmp_path / "bigger.jsonl"
    assert import_trials(source, bigger, target) == 6
    imported = run_sweep(bigger, target, workers=1, progress=False)
    fresh = run_sweep(bigger, tmp_path / "fresh.jsonl", workers=1, progress=False)
    assert _records_without_time(imported) == _records_without_time(fresh)
    with pytest.raises(InputError, match="brute_force_starts"):
        import_trials(source, SweepGrid(**(SMALL | {"brute_force_starts": 0})), tmp_path / "other.jsonl")


def test_dask_address_of_a_running_scheduler(tmp_path):
    distributed = pytest.importorskip("distributed")
    grid = SweepGrid(**(SMALL | {"snr_db": (30.0,), "n": (8,), "trials": 2}))
    serial = run_sweep(grid, tmp_path / "serial.jsonl", workers=1, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        remote = run_sweep(grid, tmp_path / "remote.jsonl", dask=cluster.scheduler_address, progress=False)
    assert _records_without_time(serial) == _records_without_time(remote)


def test_unreachable_dask_scheduler_is_one_clear_error(tmp_path):
    pytest.importorskip("distributed")
    grid = SweepGrid(**(SMALL | {"trials": 1}))
    with pytest.raises(InputError, match="--dask"):
        run_sweep(grid, tmp_path / "r.jsonl", dask="tcp://127.0.0.1:9", progress=False)


def test_a_sweep_killed_by_ctrl_c_resumes_to_the_uninterrupted_numbers(tmp_path):
    import signal
    import time

    # 2 x 100 trials: long enough (seconds) that the signal always lands mid-sweep, even on an idle
    # machine (2 x 30 was, until the pipeline became 4x faster: the sweep then ended first)
    argv = ["sweep", "--snr", "30", "--n", "7,9", "--trials", "100", "--seed", "2", "--workers", "1", "--method", "sdp_lm", "--no-progress"]
    path = tmp_path / "interrupted.jsonl"
    process = subprocess.Popen([sys.executable, "-m", "fglocal.cli", *argv, "--out", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=default_sigint)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not path.exists() or len(path.read_text().splitlines()) < 3):
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    kept = len(path.read_text().splitlines()) - 1
    assert process.returncode == 130 and "rerun the same command to resume" in err
    assert 2 <= kept < 200
    assert main([*argv, "--out", str(path), "--json", str(tmp_path / "resumed.json")]) == 0
    assert main([*argv, "--out", str(tmp_path / "whole.jsonl"), "--json", str(tmp_path / "whole.json")]) == 0
    resumed = json.loads((tmp_path / "resumed.json").read_text())["cells"]
    whole = json.loads((tmp_path / "whole.json").read_text())["cells"]
    assert _numbers(resumed) == _numbers(whole)


def test_cells_report_region_and_gaussian_coverage_side_by_side():
    grid = SweepGrid(snr_db=(20.0,), n=(10,), trials=4, seed=3, methods=("fglocal", "sdp_lm"))
    records = {spec.id: run_trial(spec) for spec in grid.trials_specs()}
    fglocal, paper = summarize(grid, records)
    assert fglocal["method"] == "fglocal" and 0.0 <= fglocal["region_coverage"] <= 1.0 and 0.0 <= fglocal["gaussian_coverage"] <= 1.0
    assert paper["region_coverage"] is None and paper["gaussian_coverage"] is not None
    assert "region 95%" in format_table([fglocal, paper])


def test_a_results_file_of_an_older_format_is_refused(tmp_path):
    path = tmp_path / "old.jsonl"
    path.write_text(json.dumps({"fglocal_sweep": 1, "config": SweepGrid(**SMALL).config()}) + "\n")
    with pytest.raises(InputError, match="format 1"):
        load_results(path, SweepGrid(**SMALL))


def test_a_model_and_a_range_calibration_sweep_recovers_the_noise_free_truth():
    """Every model with the bias and scale estimated, at 160 dB (sigma 1e-8 of the range, some
    1e-5 m): the truth is the model's pose (the frame projected, the world trajectories kept) and
    comes back with the true calibration, within 5 of its Cramer-Rao sigmas (a few mm and 1e-4 deg
    here); the NEES is the model's own (its dof)."""
    from fglocal.simulation.sweep import MeasurementSpec

    for model, frame, dof in (("6dof", "so3", 6), ("4dof", "yaw", 4), ("planar", "yaw", 3)):
        m = MeasurementSpec(model=model, estimate_bias=True, estimate_scale=True, true_bias_m=4.0, true_scale=0.02)
        record = run_trial(TrialSpec("random_walk", 160.0, 14, 0, 3, ("fglocal",), frame, 0, m))
        solved = record["methods"]["fglocal"]
        assert solved["status"] == "ok", (model, solved)
        bound_t, bound_r = math.sqrt(record["crlb"]["translation_var_m2"]), math.degrees(math.sqrt(record["crlb"]["rotation_var_rad2"]))
        assert solved["translation_error_m"] < min(5 * bound_t, 1e-2) and solved["rotation_error_deg"] < min(5 * bound_r, 1e-3), (model, solved, bound_t, bound_r)
        assert solved["range_bias_m"] == pytest.approx(4.0, abs=1e-2) and solved["range_scale"] == pytest.approx(0.02, abs=1e-6), model
        assert solved["nees_dof"] == dof and not record["crlb"]["singular"]


def test_the_4dof_sweep_nees_is_honest_on_a_seeded_set():
    """40 seeded 4-DOF trials with the range bias estimated (60 dB, N = 12): the mean NEES of the
    model's parameters [yaw, T] lies within [0.7, 1.5] x its 4 dof (the NEES of an honest
    covariance is chi-square(4): the mean of 40 has a 95 % band of about [3.1, 4.9]; measured 4.2).
    At 40 dB the same set's mean is 16.6, from four `ok` trials at NEES 15-287 whose 95 % regions
    hold every true waypoint: the Gaussian's failure where the geometry is weak (issue 21)."""
    from fglocal.simulation.sweep import MeasurementSpec

    grid = SweepGrid(snr_db=(60.0,), n=(12,), trials=40, seed=5, frame="yaw", measurement=MeasurementSpec(model="4dof", estimate_bias=True, true_bias_m=2.0))
    records = [run_trial(spec) for spec in grid.trials_specs()]
    (cell,) = summarize(grid, {r["id"]: r for r in records})
    assert cell["nees_dof"] == 4 and cell["failed"] == 0
    assert 0.7 * 4 <= cell["nees_mean"] <= 1.5 * 4, cell["nees_mean"]


@pytest.mark.parametrize("kwargs, words", [
    ({"methods": ("sdp_lm",), "frame": "yaw", "model": "4dof"}, ["--method sdp_lm", "16 unknowns", "--method fglocal"]),
    ({"methods": ("fglocal", "naive_lm"), "estimate_bias": True}, ["--method naive_lm", "range bias"]),
    ({"methods": ("fglocal",), "model": "planar"}, ["--model planar", "--frame yaw"]),
    ({"methods": ("fglocal",), "robust": "huber", "brute_force_starts": 5}, ["--brute-force", "least-squares", "--robust"]),
    ({"methods": ("fglocal",), "true_scale": 1.5}, ["--range-scale", "1 + k"]),
])
def test_cells_that_cannot_work_are_refused_with_the_reason(kwargs, words):
    from fglocal.simulation.sweep import MeasurementSpec

    grid_keys = {"methods", "frame", "brute_force_starts"}
    with pytest.raises(InputError) as info:
        SweepGrid(snr_db=(30.0,), n=(10,), trials=1, **{k: v for k, v in kwargs.items() if k in grid_keys},
                  measurement=MeasurementSpec(**{k: v for k, v in kwargs.items() if k not in grid_keys}))
    assert all(w in str(info.value) for w in words) and "\n" not in str(info.value)


def test_a_default_sweeps_header_is_unchanged_so_older_files_resume():
    from fglocal.simulation.sweep import MeasurementSpec

    assert "measurement" not in SweepGrid(snr_db=(30.0,), n=(10,), trials=1).config()
    config = SweepGrid(snr_db=(30.0,), n=(10,), trials=1, frame="yaw", measurement=MeasurementSpec(model="4dof")).config()
    assert config["measurement"]["model"] == "4dof"


def test_sweep_command_takes_the_model_and_the_calibration(tmp_path, capsys):
    out = tmp_path / "s.jsonl"
    assert main(["sweep", "--snr", "80", "--n", "10", "--trials", "2", "--model", "4dof", "--frame", "yaw", "--estimate-scale", "--range-scale", "0.01",
                 "--out", str(out), "--workers", "1", "--no-progress", "--json", "-"]) == 0
    cells = json.loads(capsys.readouterr().out)["cells"]
    assert cells[0]["nees_dof"] == 4 and cells[0]["trials"] == 2
    trials = load_results(out)
    assert all(abs(t["methods"]["fglocal"]["range_scale"] - 0.01) < 1e-3 for t in trials.values())


def test_a_drift_sweep_solves_each_trial_as_a_chain_and_its_marginals_stay_conservative(tmp_path, capsys):
    """--ins-drift in a sweep: each rigid trial solved by the drift chain (the zero-drift special
    case). Nearly noise-free (120 dB) the chain returns the truth within 5 of its own sigmas (at
    160 dB gtsam's iSAM2 finds the chain too ill-conditioned, and the trial is `unobservable` with
    that sentence); on 12 seeded trials at 40 dB its frame's NEES is at most the rigid dof on
    average (the chain's covariance carries random walks the truth does not have: measured mean
    3.6 of 6 on 10 trials at N = 20); the paper's methods and the brute force are refused."""
    from fglocal.core.drift_spec import DriftSpec
    from fglocal.drift.chain import solve_drift
    from fglocal.simulation.sweep import MeasurementSpec, trial_problem, trial_seed

    m = MeasurementSpec(ins_drift=DriftSpec())
    scenario = simulate(14, snr_db=120.0, seed=trial_seed(3, "random_walk", 14, 0), kind="random_walk", frame="so3")
    problem, truth = trial_problem(scenario, m)
    result = solve_drift(problem, m.solve_params())
    assert result.status.value == "ok" and result.world_sigmas is not None
    error = np.abs(result.world_t_local - truth.world_t_local)
    assert np.all(error <= 5 * result.world_sigmas.translation_sigma_m), (error, result.world_sigmas.translation_sigma_m)
    record = run_trial(TrialSpec("random_walk", 120.0, 14, 0, 3, ("fglocal",), "so3", 0, m))
    assert record["methods"]["fglocal"]["translation_error_m"] == pytest.approx(float(np.linalg.norm(error)), rel=1e-6)
    grid = SweepGrid(snr_db=(40.0,), n=(20,), trials=12, seed=5, measurement=m)
    (cell,) = summarize(grid, {r["id"]: r for r in (run_trial(spec) for spec in grid.trials_specs())})
    assert cell["failed"] == 0 and cell["nees_dof"] == 6 and cell["nees_mean"] <= 6.0, cell
    with pytest.raises(InputError, match="--method sdp_lm.*drifting frame"):
        SweepGrid(snr_db=(30.0,), n=(10,), trials=1, methods=("sdp_lm",), measurement=m)
    with pytest.raises(InputError, match="--brute-force searches the 6 unknowns"):
        SweepGrid(snr_db=(30.0,), n=(10,), trials=1, brute_force_starts=3, measurement=m)
    out = tmp_path / "s.jsonl"
    assert main(["sweep", "--snr", "40", "--n", "12", "--trials", "2", "--ins-drift", "time=0.1", "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    assert json.loads(out.read_text().splitlines()[0])["config"]["measurement"]["ins_drift"]["time_m_per_sqrt_s"] == 0.1
