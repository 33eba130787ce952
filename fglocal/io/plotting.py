"""Figures. Every function returns a matplotlib Figure and never calls ``show``."""

from __future__ import annotations

import numpy as np

from fglocal.core.problem import RangeProblem
from fglocal.pipeline.result import AgentResult

#: Waypoint regions drawn per agent at most (evenly spaced along the trajectory), so a long log stays legible.
MAX_DRAWN_REGIONS = 24


def ellipsoid_wire(centre: np.ndarray, covariance: np.ndarray, scale: float, resolution: int = 12):
    """Surface points of {x : (x - c)^T C^-1 (x - c) = scale^2}."""
    values, vectors = np.linalg.eigh(covariance)
    radii = scale * np.sqrt(np.maximum(values, 0.0))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, resolution), np.linspace(0, np.pi, resolution // 2 + 1))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    points = centre + (sphere * radii) @ vectors.T
    return points[..., 0], points[..., 1], points[..., 2]


def plot_flight_3d(problems: dict[str, RangeProblem], results: dict[str, AgentResult], sigma_scale: float = 1.0, title: str = ""):
    """Paper Fig. "3D plot of the UAV positions": reference positions (circles), each agent's
    recovered world positions (triangles) with their 95 % regions (every part of each union; the
    ``sigma_scale``-sigma covariance ellipsoids when no region was computed) and the waypoints of
    each alternative (grey)."""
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
        drawn = np.unique(np.linspace(0, len(way) - 1, min(MAX_DRAWN_REGIONS, len(way))).round().astype(int))
        if result.region is not None:
            for k in drawn:
                for part in result.region.waypoint_regions[k]:
                    x, y, z = ellipsoid_wire(part["center_m"], part["shape_m2"], 1.0)
                    axes.plot_wireframe(x, y, z, color="tab:red", alpha=0.15, lw=0.5)
        elif result.world_sigmas is not None:
            for k in drawn:
                x, y, z = ellipsoid_wire(way[k], result.world_sigmas.waypoint_covariance_m2[k], sigma_scale)
                axes.plot_wireframe(x, y, z, color="tab:red", alpha=0.15, lw=0.5)
        for i, alt in enumerate(result.alternatives):
            alt_way = problem.local_position_m @ np.asarray(alt.world_R_local).T + alt.world_t_local
            axes.plot(alt_way[:, 0], alt_way[:, 1], alt_way[:, 2], color="0.5", lw=0.8, ls=":",
                      label=f"{name} alternative {i + 1} (p = {alt.p_value:.2f})")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_zlabel("z [m]")
    axes.set_title(title or f"Recovered positions with {sigma_scale:g}-sigma ellipsoids")
    axes.legend(loc="upper left", fontsize=8)
    return figure


def _new_figure(figsize):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def plot_sdp_vs_refinement(true_range_m, measured_range_m, truth, sdp, refined, title: str = "", extra=None):
    """Paper Figs. "SDP relaxation vs gradient descent refinement".

    Top: the true distances (blue line) and the noisy measurements (red line). Middle: the three
    entries of T; bottom: the nine entries of R in the order r11, r12, r13, r21, ... Markers:
    'o' true, '+' SDP relaxation (after Procrustes), 'x' refined.

    Args:
        true_range_m, measured_range_m: (N,) true and measured distances [m].
        truth, sdp: (world_R_local, world_t_local) pairs.
        refined: (label, (world_R_local, world_t_local)) of the refined estimate.
        title: figure title.
        extra: optional (label, (R, T)) for a further estimate (drawn as hollow squares).
    """
    figure = _new_figure((7.5, 8.0))
    top, middle, bottom = figure.subplots(3, 1)
    k = np.arange(1, len(true_range_m) + 1)
    top.plot(k, true_range_m, "-", color="tab:blue", label="true distance z")
    top.plot(k, measured_range_m, "-", color="tab:red", label="measured distance z~")
    top.set_xlabel("measurement")
    top.set_ylabel("distance [m]")
    top.legend(fontsize=8)
    estimates = [("true", truth, "o", "k", 8), ("SDP", sdp, "+", "tab:orange", 10), (refined[0], refined[1], "x", "tab:green", 9)]
    if extra is not None:
        estimates.append((extra[0], extra[1], "s", "tab:purple", 9))
    for label, (rot, t), marker, colour, size in estimates:
        hollow = marker in ("o", "s")
        style = dict(marker=marker, ls="none", ms=size, label=label, color=colour)
        if hollow:
            style.update(mfc="none")
        middle.plot(np.arange(1, 4), np.asarray(t), **style)
        bottom.plot(np.arange(1, 10), np.asarray(rot).ravel(), **style)
    middle.set_xticks([1, 2, 3], ["t1", "t2", "t3"])
    middle.set_ylabel("T [m]")
    middle.legend(fontsize=8, ncols=4)
    bottom.set_xticks(np.arange(1, 10), [f"r{i}{j}" for i in range(1, 4) for j in range(1, 4)])
    bottom.set_ylabel("R entries")
    bottom.set_ylim(-1.1, 1.1)
    bottom.legend(fontsize=8, ncols=4)
    figure.suptitle(title)
    return figure


def plot_error_vs_measurements(cells: list[dict], metric: str = "direction_error_deg_mean", bound: str | None = "crlb_direction_deg_mean",
                               ylabel: str = "direction error [deg]", title: str = ""):
    """Paper Fig. "direction error vs number of measurements", one panel per method.

    ``cells`` are :func:`fglocal.simulation.sweep.summarize` cells; each SNR is one colour (10 dB blue,
    20 dB red, 30 dB yellow as in the paper, then the default cycle), ``bound`` (the Cramer-Rao
    value of the same statistic) is drawn dashed in the same colour.
    """
    methods = list(dict.fromkeys(c["method"] for c in cells))
    snrs = sorted({c["snr_db"] for c in cells})
    palette = {10.0: "tab:blue", 20.0: "tab:red", 30.0: "gold"}
    figure = _new_figure((4.2 * len(methods), 4.0))
    axes = np.atleast_1d(figure.subplots(1, len(methods), sharey=True))
    for ax, method in zip(axes, methods):
        for index, snr in enumerate(snrs):
            colour = palette.get(snr, f"C{index}")
            rows = sorted((c for c in cells if c["method"] == method and c["snr_db"] == snr), key=lambda c: c["n"])
            n = [c["n"] for c in rows]
            ax.plot(n, [np.nan if c[metric] is None else c[metric] for c in rows], "-o", color=colour, ms=4, label=f"SNR {snr:g} dB")
            if bound is not None:
                ax.plot(n, [np.nan if c.get(bound) is None else c[bound] for c in rows], "--", color=colour, lw=1, label=f"CRLB {snr:g} dB")
        ax.set_yscale("log")
        ax.set_xlabel("number of measurements")
        ax.set_title(method)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[0].legend(fontsize=7)
    if title:
        figure.suptitle(title)
    return figure


def plot_plans(plans):
    """Predicted 1-sigma ellipsoids along each planned trajectory, one panel per file (a Figure)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7 * len(plans), 6.5))
    for j, plan in enumerate(plans, start=1):
        axes = figure.add_subplot(1, len(plans), j, projection="3d")
        title = plan.source
        for name, r in plan.results.items():
            ref = plan.trajectories[name].ref_position_m
            axes.plot(ref[:, 0], ref[:, 1], ref[:, 2], "o-", color="tab:blue", ms=3, lw=0.8, mfc="none", label="reference (planned)" if name == next(iter(plan.results)) else None)
            if r.waypoints_world_m is None:  # draw the planned path anyway, without ellipsoids
                way = plan.trajectories[name].local_position_m @ r.prediction.assumed_R_local.T + r.prediction.assumed_t_local
                axes.plot(way[:, 0], way[:, 1], way[:, 2], "^--", color="tab:gray", ms=4, lw=0.8, label=f"{name} (assumed transform, no covariance)")
                title += f"\n{name}: {r.status.value}"
                continue
            way = r.waypoints_world_m
            axes.plot(way[:, 0], way[:, 1], way[:, 2], "^--", color="tab:red", ms=4, lw=0.8, label=f"{name} (assumed transform)")
            covs = r.world_sigmas.waypoint_covariance_m2
            extent = float(np.ptp(np.vstack([ref, way]), axis=0).max())
            largest = float(np.sqrt(max(np.linalg.eigvalsh(c).max() for c in covs)))
            magnify = max(1.0, 10 ** np.floor(np.log10(max(0.05 * extent / max(largest, 1e-12), 1.0))))
            for centre, cov in zip(way, covs):
                x, y, z = ellipsoid_wire(centre, cov, magnify)
                axes.plot_wireframe(x, y, z, color="tab:red", alpha=0.2, lw=0.5)
            title += f"\n{name}: {r.status.value}, RMS 1-sigma {r.prediction.rms_waypoint_sigma_m:.1f} m (ellipsoids x{magnify:g})"
        axes.set_title(title, fontsize=9)
        axes.set_xlabel("x [m]")
        axes.set_ylabel("y [m]")
        axes.set_zlabel("z [m]")
        axes.legend(loc="upper left", fontsize=7)
    return figure
