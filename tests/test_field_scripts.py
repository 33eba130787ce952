"""The field-realities benchmark runs in its quick mode (the scripts-are-tests habit)."""

import numpy as np

from tests.scripts_loader import load_script


def test_bench_outliers_quick(capsys):
    figures = load_script("bench_outliers").run(quick=True, trials=2, seed=3)
    out = capsys.readouterr().out
    assert "NLOS outliers" in out and "ls " in out and "tukey" in out
    assert figures["config"]["quick"] is True and figures["config"]["n"] == 30
    assert set(figures["rates"]) == {"ls", "oracle", "genie3", "huber", "cauchy", "tukey", "tukey2"}
    assert figures["rates_vs_oracle"]["oracle"] == 1.0 and set(figures["tukey_failure_causes"]) == {"cost", "search"}
    assert all(0.0 <= r <= 1.0 for r in figures["rates"].values())


def test_bench_outliers_gaussian_ceiling():
    bench = load_script("bench_outliers")
    # An efficient estimator that drops 20 % of the ranges: the per-trial "2x the outlier-free error" test
    # passes in ~95 % of trials for isotropic errors, far fewer for elongated ones, none fewer with no loss.
    assert abs(bench.gaussian_ceiling((1, 1, 1), 0.2) - 0.95) < 0.01
    assert bench.gaussian_ceiling((1, 0.1, 0.1), 0.2) < 0.88
    assert bench.gaussian_ceiling((1, 0.1, 0.1), 0.0) == 1.0


def test_bench_bias_quick(capsys):
    figures = load_script("bench_bias").run(quick=True, trials=2, seed=1)
    assert "Range bias" in capsys.readouterr().out
    assert set(figures["models"]) == {"6dof", "4dof"}
    assert all(0.0 <= row["within_3_sigma"] <= 1.0 for row in figures["models"].values())


def test_bench_yaw_init_quick(capsys):
    figures = load_script("bench_yaw_init").run(quick=True, trials=2, seed=2)
    assert "exact lifted yaw search vs 9x9 SDP" in capsys.readouterr().out
    (row,) = figures["table"].values()
    assert row["exact_ms"] > 0 and row["sdp_ms"] > 0 and 0.0 <= row["solver_reaches_best"] <= 1.0


def test_bench_drift_regions_quick(capsys):
    figures = load_script("bench_drift_regions").run(quick=True, runs=1, seed=5)
    out = capsys.readouterr().out
    assert "INS drift chain: 95 % region_95 vs the marginal's 95 % ellipses, 1 seeded runs per family (quick: short runs)" in out
    rows = {row["family"]: row for row in figures["rows"]}
    assert set(rows) == {"planar ground robot", "3-D flyer", "short runs", "low SNR", "short, low SNR", "matched drift spec"}
    assert f"worst cell: {figures['worst']}, region" in out and figures["worst"] == min(rows, key=lambda name: rows[name]["region"][0])
    for name, row in rows.items():
        share, low, high = row["region"]
        assert name in out and 0.0 <= low <= share <= high <= 1.0 and row["waypoints"] > 0
        assert share >= row["marginal"][0]  # the region holds every marginal ellipse
        assert row["factor_max"] >= 1.0 and row["seconds_with"] > row["seconds_without"] > 0.0
        assert f"{row['middle_region'][0]}/1 / {row['middle_marginal'][0]}/1" in out


def test_bench_drift_regions_intervals():
    bench = load_script("bench_drift_regions")
    low, high = bench.wilson(19, 20)
    assert 0.76 < low < 0.77 and 0.99 < high < 1.0  # the Wilson score interval of 19/20: [0.764, 0.991]
    share, lo, hi = bench.bootstrap_share([np.ones(10, bool), np.zeros(10, bool)])
    assert share == 0.5 and lo == 0.0 and hi == 1.0  # two runs: resampling whole runs gives 0, 1/2 or 1
