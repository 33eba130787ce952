"""Paper Fig. "3D plot of the UAV positions in global coordinate systems" for the real DSTG flight
(paper Table "UAV localization trial", scenarios/dstg_flight.csv): the reference UAV1 (circles)
and UAV2's positions recovered by SDP + gtsam LM (triangles, 1-sigma ellipsoids), with the
recovery by the paper's gradient flow beside it (crosses).

    python scripts/fig_real_flight.py --out docs/figures [--quick]

The paper's solid line (UAV2's true trajectory) is not in the published table, so it is not drawn.
"""

from __future__ import annotations

import argparse
import math
import warnings
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "scenarios" / "dstg_flight.csv"


def run(out_dir, quick: bool = True) -> list[Path]:
    """Solve the flight with both refiners and draw the 3D figure; returns the written paths."""
    from fglocal.core.so3 import geodesic_angle_rad
    from fglocal.io.csv_files import read_measurements_csv
    from fglocal.io.plotting import plot_solve
    from fglocal.localize import solve
    from fglocal.pipeline.params import SolveParams

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    star = read_measurements_csv(DATA)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lm = solve(star, SolveParams(refiner="lm"))
        flow = solve(star, SolveParams(refiner="gradient_flow"))
    figure = plot_solve(dict(star.agents), dict(lm.agents), title="DSTG flight: UAV1 (GPS) and UAV2 recovered (SDP + LM, 95 % regions)")
    axes = figure.axes[0]
    for name, result in flow.agents.items():
        way = result.waypoints_world_m
        axes.scatter(way[:, 0], way[:, 1], way[:, 2], marker="x", s=40, color="tab:green", label=f"{name} recovered (gradient flow)")
        other = lm.agents[name]
        print(f"{name}: LM cost {other.cost:.4f}, residual RMS {other.residual_rms_m:.2f} m; gradient flow cost {result.cost:.4f}; "
              f"the two differ by {np.linalg.norm(other.world_t_local - result.world_t_local):.3f} m in T and "
              f"{math.degrees(geodesic_angle_rad(other.world_R_local, result.world_R_local)):.4f} deg in R")
    axes.legend(loc="upper left", fontsize=8)
    path = out / "fig_real_flight.png"
    figure.savefig(path, dpi=60 if quick else 110)
    return [path]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/figures", help="folder for the PNG")
    parser.add_argument("--quick", action="store_true", help="low resolution (what the tests run)")
    args = parser.parse_args(argv)
    for path in run(args.out, quick=args.quick):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
