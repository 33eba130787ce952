"""Figure: the CMU Plaza runs: RTK ground truth, the dead reckoning, the drift chain's estimate with
its 95 % regions, and the beacons; below, the error over time against the chain's own 95 % bound.

    python scripts/fig_plaza.py [--out docs/figures]       # writes fig_plaza.png there

The dead reckoning is drawn as placed by one rigid planar + scale + bias solve of the whole run
from the ranges (the truth is not used to place anything). The estimate is
``--model planar --estimate-bias --estimate-scale --ins-drift`` with its defaults; its 95 % ellipses
(chi-square 2 dof, from each range's own covariance) are drawn at about 60 instants, magnified
as the legend says, since at 0.2 m they would not show at the scale of the plaza.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHI2_95_2DOF = 5.991
MAGNIFY = 10.0
#: About this many 95 % regions drawn per run.
REGIONS = 60


def solve_run(name: str, span_s: float | None = None):
    """(problem, truth (N, 2), rigid result, drift result) of one run."""
    import sys

    from fglocal import SolveParams, solve_agent
    from fglocal.drift import DriftSpec

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_plaza import load  # the benchmark's reader of the runs and their truth

    problem, truth = load(name, span_s)
    options = dict(model="planar", estimate_bias=True, estimate_scale=True)
    return problem, truth, solve_agent(problem, SolveParams(**options)), solve_agent(problem, SolveParams(**options, ins_drift=DriftSpec()))


def ellipse(centre: np.ndarray, covariance: np.ndarray, scale: float) -> np.ndarray:
    values, vectors = np.linalg.eigh(covariance)
    angle = np.linspace(0, 2 * np.pi, 40)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1) * np.sqrt(np.maximum(values, 0.0) * CHI2_95_2DOF) * scale
    return centre + circle @ vectors.T


def figure(runs: dict):
    """A matplotlib Figure with one column per run (never shown)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5 * len(runs), 10.5), layout="constrained")
    axes = fig.subplots(2, len(runs), squeeze=False, height_ratios=[2.2, 1])
    for column, (name, (problem, truth, rigid, drift)) in enumerate(runs.items()):
        top, bottom = axes[0, column], axes[1, column]
        top.plot(truth[:, 0], truth[:, 1], "-", color="k", lw=2.2, label="RTK ground truth")
        top.plot(rigid.waypoints_world_m[:, 0], rigid.waypoints_world_m[:, 1], "-", color="tab:gray", lw=0.9,
                 label="dead reckoning (one rigid fit to the ranges)")
        way = drift.waypoints_world_m
        top.plot(way[:, 0], way[:, 1], "-", color="tab:blue", lw=0.9, label="fglocal --ins-drift (planar, scale + bias)")
        covs = drift.world_sigmas.waypoint_covariance_m2[:, :2, :2]
        for k, index in enumerate(range(0, len(way), max(1, len(way) // REGIONS))):
            outline = ellipse(way[index, :2], covs[index], MAGNIFY)
            top.fill(outline[:, 0], outline[:, 1], color="tab:blue", alpha=0.25, lw=0, label=f"95 % regions (x{MAGNIFY:g})" if k == 0 else None)
        beacons = np.unique(problem.ref_position_m[:, :2], axis=0)
        top.plot(beacons[:, 0], beacons[:, 1], "^", color="tab:red", ms=10, label="beacons")
        top.set_aspect("equal")
        top.set_xlabel("x [m]")
        top.set_ylabel("y [m]")
        top.set_title(f"{name}: {problem.num_measurements} ranges over {problem.time_s[-1] - problem.time_s[0]:.0f} s")
        top.legend(fontsize=8, loc="best")
        t = problem.time_s - problem.time_s[0]
        error = np.hypot(*(way[:, :2] - truth).T)
        bound = np.sqrt(CHI2_95_2DOF * np.linalg.eigvalsh(covs)[:, -1])
        rigid_error = np.hypot(*(rigid.waypoints_world_m[:, :2] - truth).T)
        bottom.plot(t, rigid_error, "-", color="tab:gray", lw=0.8, label="rigid fit")
        bottom.plot(t, error, "-", color="tab:blue", lw=0.8, label="drift chain")
        bottom.plot(t, bound, "--", color="k", lw=0.8, label="chain's 95 % bound (major axis)")
        bottom.set_yscale("log")
        bottom.set_xlabel("t [s]")
        bottom.set_ylabel("|position - RTK| [m]")
        bottom.legend(fontsize=8)
    return fig


def run(out_dir: str | Path = ROOT / "docs" / "figures", quick: bool = False) -> list[Path]:
    """Solve both runs (``quick``: Plaza 2's first 150 s) and write ``fig_plaza.png`` in ``out_dir``."""
    names = ("plaza2",) if quick else ("plaza1", "plaza2")
    runs = {name: solve_run(name, 150.0 if quick else None) for name in names}
    out = Path(out_dir) / "fig_plaza.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    figure(runs).savefig(out, dpi=80)
    print(f"wrote {out}")
    return [out]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"), help="folder for fig_plaza.png")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    run(args.out, args.quick)


if __name__ == "__main__":
    main()
