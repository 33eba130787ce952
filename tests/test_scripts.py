"""Every script runs in its quick mode (pymanopt's habit: examples are tests)."""

import pytest

from tests.scripts_loader import load_script


def test_bench_pipeline_quick(capsys):
    figures = load_script("bench_pipeline").run(quick=True, repeats=1, problems=2)
    out = capsys.readouterr().out
    assert "pipeline stages" in out and "Factor variants" in out
    assert figures["config"]["quick"] is True
    for n, variants in figures["factors"].items():  # every factor variant reaches the same cost
        costs = [v["cost_sum"] for v in variants.values()]
        assert max(costs) - min(costs) <= 1e-8 * max(costs), (n, costs)


def test_bench_global_quick(capsys):
    figures = load_script("bench_global").run(quick=True, trials=3, workers=1, seed=5)
    out = capsys.readouterr().out
    assert "fglocal/paper time" in out
    assert set(figures["overall"]) == {"paper", "identity", "restart10", "brute200", "fglocal"}
    assert figures["overall"]["fglocal"] >= figures["overall"]["paper"]
    for row in figures["table"].values():
        assert all(0.0 <= v["rate"] <= 1.0 and v["median_s"] > 0 for v in row.values())


def test_bench_sdp_quick(capsys):
    figures = load_script("bench_sdp").run(quick=True, seeds=1, repeat=1)
    assert "cvxpy/ipm" in capsys.readouterr().out
    for row in figures["table"].values():  # the two solvers agree on the relaxation's value
        assert row["max_objective_difference"] <= 1e-6 and row["ipm_ms"] > 0


def test_bench_memory_quick(capsys):
    figures = load_script("bench_memory").run(sizes=(300, 3000))
    assert "peak MB" in capsys.readouterr().out
    small, large = figures["rows"][300], figures["rows"][3000]
    assert small["status"] == large["status"] == "ok"
    # memory grows with the rows by far less than the old 13 kB per row of the search
    assert (large["peak_mb"] - small["peak_mb"]) * 1024 / 2700 < 13


def test_bench_coverage_quick(capsys):
    figures = load_script("bench_coverage").run(quick=True, problems=3, workers=1)
    out = capsys.readouterr().out
    assert "region" in out and "gaussian" in out and "cells at 15-60 dB" in out
    for row in figures["rows"]:
        assert row["solved"] >= 2 and 0.0 <= row["region"][0] <= 1.0 and row["region_ms_median"] > 0


def test_bench_coverage_hard_quick(capsys):
    """The hard cells' table: statuses, coverage over every problem and the ok ones, and the exact
    region's verdict on each true waypoint, whose miss and padding shares are computed."""
    figures = load_script("bench_coverage").run_hard(quick=True, problems=4, workers=1)
    out = capsys.readouterr().out
    assert "the exact region" in out and "the ok problems" in out
    for row in figures["rows"]:
        assert sum(row["statuses"].values()) == 4
        if row["with_region"]:
            assert 0.0 <= row["region"][0] <= 1.0 and 0.0 <= row["exact"][0] <= 1.0
            assert 0.0 <= row["missed"] <= 1.0 and 0.0 <= row["padded"] <= 1.0


def test_bench_exploration_quick(capsys):
    """The quick mode prints both settings per cell; on its fixed seeded problems the default
    exploration misses fewer true waypoints (where the truth is in the exact set) than before's."""
    bench = load_script("bench_exploration")
    figures = bench.run(quick=True)
    out = capsys.readouterr().out
    assert "pooled miss" in out and "worst cell" in out
    assert [(r["family"], r["model"], r["n"]) for r in figures["rows"]] == [c[:3] for c in bench.QUICK_CELLS]
    for row in figures["rows"]:
        for name in ("before", "last", "default"):
            assert 0.0 <= row[name]["coverage"] <= 1.0 and row[name]["region_ms"] > 0
    assert figures["pooled_miss"]["default"] < figures["pooled_miss"]["before"]


def test_import_plaza_reads_the_installed_gtsam_data_and_writes_the_shipped_files(tmp_path, capsys):
    from pathlib import Path

    import numpy as np

    from fglocal import read_measurements_csv

    facts = load_script("import_plaza").run(tmp_path, quiet=True)
    assert facts["Plaza1"]["ranges_written"] == 3529 and facts["Plaza2"]["ranges_written"] == 1816  # every TD row, none dropped
    assert facts["Plaza1"]["heading_is_truth"] and not facts["Plaza2"]["heading_is_truth"]
    shipped = Path(__file__).resolve().parents[1] / "scenarios"
    for name in ("plaza1.csv", "plaza1_truth.csv", "plaza2.csv", "plaza2_truth.csv"):  # deterministic: byte for byte
        assert (tmp_path / name).read_bytes() == (shipped / name).read_bytes(), name
    one, two = (read_measurements_csv(tmp_path / f"plaza{k}.csv").agents[f"plaza{k}"] for k in (1, 2))
    assert one.local_yaw_deg is None and two.local_yaw_deg is not None  # Plaza 1's heading column is the RTK heading: left out
    for problem, span in ((one, 1932.1), (two, 409.4)):  # units: seconds, metres, planar
        assert np.all(np.diff(problem.time_s) >= 0) and abs(problem.time_s[-1] - problem.time_s[0] - span) < 0.1
        assert 4.0 < problem.range_m.min() and problem.range_m.max() < 90.0
        assert np.all(problem.ref_position_m[:, 2] == 0) and np.all(problem.local_position_m[:, 2] == 0)
        assert len(np.unique(problem.ref_position_m, axis=0)) == 4
    truth = np.loadtxt(tmp_path / "plaza2_truth.csv", delimiter=",", skiprows=2)
    speed = np.hypot(*np.diff(truth[:, 1:3], axis=0).T) / np.maximum(np.diff(truth[:, 0]), 1e-3)
    assert truth.shape == (1816, 4) and np.percentile(speed, 99) < 5.0 and np.median(speed) > 0.3  # a robot's m/s: metres and seconds


def test_bench_plaza_quick(capsys):
    figures = load_script("bench_plaza").run(quick=True)
    out = capsys.readouterr().out
    assert "120 s windows" in out and "plain gtsam Pose2" in out
    runs = figures["runs"]["plaza2"]
    assert runs["drift planar+scale+bias"]["rms_m"] < 0.5 < runs["rigid planar+scale+bias"]["rms_m"]
    assert runs["drift planar+scale+bias huber"]["status"] == "ok" and 0.5 < runs["drift planar+scale+bias"]["in_95"] <= 1.0
    assert figures["windows"]["planar+scale+bias"]["ok"] == figures["windows"]["planar+scale+bias"]["windows"] == 1
    assert runs["plain gtsam Pose2, bias 2.5 m by hand"]["rms_m"] < 5.0


def test_bench_tracker_quick(capsys):
    figures = load_script("bench_tracker").run(quick=True, sequences=1, length=16, snrs=(30.0,))
    out = capsys.readouterr().out
    assert "within one chi-square unit" in out and "per-range linearisation" in out
    row = figures["rows"][30.0]
    assert 0.0 <= row["share"] <= 1.0 and row["scored"] == 16 - 8 + 1
    assert row["final_equal"] == row["sequences"] == 1
    assert row["paper_ms"] > 0 and 0 < row["add_median_ms"] <= row["add_p95_ms"]
    assert all(v > 0 for v in figures["linearisation_us"].values())


def test_bench_factors_quick(capsys):
    figures = load_script("bench_factors").run(quick=True)
    assert "serialize" in capsys.readouterr().out
    rows = {row["family"]: row for row in figures["rows"]}
    assert set(rows) == {"range_factor", "batch_range_factor", "model_range_factor", "range_factor_to_point"}
    errors = [row["final_error"] for row in rows.values()]
    assert max(errors) - min(errors) <= 1e-3 * max(errors)  # every family reaches the same minimum
    assert rows["range_factor_to_point"]["serialize"] and rows["range_factor_to_point"]["pickle"]
    assert not any(rows[f]["serialize"] or rows[f]["pickle"] for f in ("range_factor", "batch_range_factor", "model_range_factor"))


def test_bench_propose_quick(capsys):
    """The quick mode prints every strategy's success per cell and the pooled figures; they are
    computed (shares in [0, 1], times positive), whatever their values."""
    bench = load_script("bench_propose")
    figures = bench.run(quick=True)
    out = capsys.readouterr().out
    assert "pooled" in out and "worst cell" in out and "margin over the best baseline" in out
    assert [(r["family"], r["model"], r["n"]) for r in figures["rows"]] == list(bench.QUICK_CELLS)
    for row in figures["rows"]:
        assert row["kept"] >= 1 and all(0.0 <= row["success"][s] <= 1.0 for s in bench.STRATEGIES)
        assert 0.0 <= row["width_within_2"] <= 1.0 and 0 < row["seconds_median"] <= row["seconds_max"]
        assert sum(row["statuses"].values()) == row["kept"]
    pooled = figures["pooled"]
    assert pooled["flights"] == sum(r["kept"] for r in figures["rows"])
    assert pooled["margin"] == pytest.approx(pooled["success"]["propose"] - max(pooled["success"][s] for s in bench.STRATEGIES[1:]))
