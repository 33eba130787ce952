"""The network benchmark and the iSAM2 example run in their quick modes."""

import numpy as np

from tests.scripts_loader import load_script

#: chi-square quantile, 6 degrees of freedom, 0.999: the final pose error must lie inside.
CHI2_6DOF_999 = 22.458


def test_bench_network_quick_prints_the_table(capsys):
    rows = load_script("bench_network").run(quick=True)
    out = capsys.readouterr().out
    assert "SDP init s" in out and "ms/agent" in out and "mean NEES" in out
    assert [r["agents"] for r in rows] == [10, 40] and all(r["ok"] == r["agents"] for r in rows)


def test_isam2_example_converges_to_the_truth_within_its_covariance(capsys):
    result = load_script("example_isam2_pipeline").run(quick=True)
    out = capsys.readouterr().out
    assert out.count("step ") == result["steps"] - 9  # the window's update, then one per range
    xi = result["estimate"].localCoordinates(result["truth"])  # truth = estimate * Exp(xi)
    assert xi @ np.linalg.solve(result["covariance"], xi) < CHI2_6DOF_999
    assert np.sqrt(np.diag(result["covariance"])[3:]).max() < 2.0  # metres: the ranges have pinned the frame
