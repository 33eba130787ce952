"""Every script runs in its quick mode (pymanopt's habit: examples are tests)."""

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
