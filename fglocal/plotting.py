"""Figures. Every function returns a matplotlib Figure and never calls ``show``."""

from __future__ import annotations

import numpy as np

from fglocal.problem import RangeProblem
from fglocal.result import AgentResult


def _ellipsoid_wire(centre: np.ndarray, covariance: np.ndarray, scale: float, resolution: int = 12):
    """Surface points of {x : (x - c)^T C^-1 (x - c) = scale^2}."""
    values, vectors = np.linalg.eigh(covariance)
    radii = scale * np.sqrt(np.maximum(values, 0.0))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, resolution), np.linspace(0, np.pi, resolution // 2 + 1))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    points = centre + (sphere * radii) @ vectors.T
    return points[..., 0], points[..., 1], points[..., 2]


def plot_flight_3d(problems: dict[str, RangeProblem], results: dict[str, AgentResult], sigma_scale: float = 1.0, title: str = ""):
    """Paper Fig. "3D plot of the UAV positions": reference positions (circles), each agent's
    recovered world positions (triangles) and their ``sigma_scale``-sigma covariance ellipsoids."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    figure = Figure(figsize=(8, 6.5))
    axes = figure.add_subplot(projection="3d")
    shown_ref = False
    for name, result in results.items():
        problem = problems[name]
        if not shown_ref:
            ref = problem.ref_position_m
            axes.scatter(ref[:, 0], ref[:, 1], ref[:, 2], marker="o", s=30, facecolors="none", edgecolors="tab:blue", label="reference (GPS)")
            axes.plot(ref[:, 0], ref[:, 1], ref[:, 2], color="tab:blue", lw=0.8)
            shown_ref = True
        if result.waypoints_world_m is None:
            continue
        way = result.waypoints_world_m
        axes.scatter(way[:, 0], way[:, 1], way[:, 2], marker="^", s=36, color="tab:red", label=f"{name} recovered ({result.status.value})")
        axes.plot(way[:, 0], way[:, 1], way[:, 2], color="tab:red", lw=0.8, ls="--")
        if result.world_sigmas is not None:
            for centre, cov in zip(way, result.world_sigmas.waypoint_covariance_m2):
                x, y, z = _ellipsoid_wire(centre, cov, sigma_scale)
                axes.plot_wireframe(x, y, z, color="tab:red", alpha=0.15, lw=0.5)
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_zlabel("z [m]")
    axes.set_title(title or f"Recovered positions with {sigma_scale:g}-sigma ellipsoids")
    axes.legend(loc="upper left", fontsize=8)
    return figure
