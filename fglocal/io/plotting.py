"""Figures. Every function returns a matplotlib Figure and never calls ``show``."""

from __future__ import annotations

import dataclasses
from typing import Any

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


#: chi-square 95 % quantiles by dimension: a covariance C's 95 % ellipsoid is x^T C^-1 x <= q
CHI2_95 = {1: 3.841, 2: 5.991, 3: 7.815}
#: marker per agent (colours follow matplotlib's cycle from C1; the reference is black)
AGENT_MARKERS = ("^", "s", "D", "v", "P", "X", "<", ">", "h", "*")


def _agent_style(index: int) -> tuple[str, str]:
    return f"C{(index + 1) % 10}", AGENT_MARKERS[index % len(AGENT_MARKERS)]


def _drawn(count: int) -> np.ndarray:
    """At most MAX_DRAWN_REGIONS waypoint indices, evenly spaced."""
    return np.unique(np.linspace(0, count - 1, min(MAX_DRAWN_REGIONS, count)).round().astype(int))


def _short(note: str) -> str:
    """An alternative's note up to its first colon ("mirror solution")."""
    return note.split(":")[0].strip() if note else "another minimum"


def _alternative_waypoints(problem: RangeProblem, alt) -> np.ndarray:
    return problem.local_position_m @ np.asarray(alt.world_R_local).T + np.asarray(alt.world_t_local)


def _region_parts(problem: RangeProblem, result: AgentResult) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The 95 % region's parts as (name, centres (N, 3), shapes (N, 3, 3)): each named by the
    solution it surrounds (the estimate, or the nearest alternative); without a region the
    Gaussian 95 % ellipsoids of the marginal."""
    way = result.waypoints_world_m
    if way is None:
        return []
    if result.region is None:
        if result.world_sigmas is None:
            return []
        dims = 2 if result.model == "planar" else 3
        return [("Gaussian 95 % (marginal)", way, result.world_sigmas.waypoint_covariance_m2 * CHI2_95[dims])]
    solutions = [("the estimate", way)] + [(f"alternative {i + 1}", _alternative_waypoints(problem, a)) for i, a in enumerate(result.alternatives)]
    parts = []
    for centres, shapes in zip(result.region.waypoint_centres, result.region.waypoint_shapes):
        name = min(solutions, key=lambda s: float(np.mean(np.linalg.norm(s[1] - centres, axis=1))))[0]
        parts.append((f"about {name}", centres, shapes))
    return parts


def _ellipse(centre: np.ndarray, shape: np.ndarray, magnify: float = 1.0, points: int = 40) -> np.ndarray:
    """Outline (points, 2) of {x : (x - c)^T S^-1 (x - c) <= magnify^2} for a 2x2 S."""
    values, vectors = np.linalg.eigh(shape)
    angle = np.linspace(0, 2 * np.pi, points)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1) * np.sqrt(np.maximum(values, 0.0)) * magnify
    return centre + circle @ vectors.T


def _magnification(extent_m: float, parts) -> float:
    """1, 2 or 5 times a power of ten that makes the median drawn region (its largest semi-axis)
    about 4 % of the plot's extent, when it is smaller than that (1: drawn to scale)."""
    if not parts:
        return 1.0
    semi_axes = np.concatenate([np.sqrt(np.maximum(np.linalg.eigvalsh(shapes[:, :2, :2])[:, -1], 0.0)) for _, _, shapes in parts])
    typical = float(np.median(semi_axes))
    if typical <= 0.0 or typical >= 0.04 * extent_m:
        return 1.0
    wanted = 0.04 * extent_m / typical
    decade = 10 ** np.floor(np.log10(wanted))
    return float(max(step * decade for step in (1, 2, 5) if step * decade <= wanted))


def _beacons(ref: np.ndarray) -> np.ndarray | None:
    """The distinct reference points when the reference is a few fixed beacons (None: it moves)."""
    distinct = np.unique(np.round(ref, 6), axis=0)
    return distinct if len(distinct) <= max(8, len(ref) // 10) else None


def _axis_time(problem: RangeProblem) -> tuple[np.ndarray, str]:
    if problem.time_s is not None:
        return np.asarray(problem.time_s) - problem.time_s[0], "t [s] from the first range"
    return np.arange(len(problem.range_m)), "waypoint index"


def _equal_3d(axes, points: np.ndarray) -> None:
    """Axes limits from ``points`` with one metre the same length along x, y and z."""
    low, high = points.min(axis=0), points.max(axis=0)
    span = np.maximum(high - low, 1e-3 * max(float(np.max(high - low)), 1.0))
    centre = (low + high) / 2
    axes.set_xlim(centre[0] - span[0] / 2, centre[0] + span[0] / 2)
    axes.set_ylim(centre[1] - span[1] / 2, centre[1] + span[1] / 2)
    axes.set_zlim(centre[2] - span[2] / 2, centre[2] + span[2] / 2)
    axes.set_box_aspect(tuple(span / span.max()))
    from matplotlib.ticker import MaxNLocator

    for axis, share in zip((axes.xaxis, axes.yaxis, axes.zaxis), span / span.max()):
        axis.set_major_locator(MaxNLocator(max(2, int(round(6 * share)))))


@dataclasses.dataclass
class _SolvePanels:
    """The solve figure's axes: a top view always; a 3-D view and altitude for 3-D models, a region-size
    panel for the planar model; the error panel with a truth."""

    figure: Any  # matplotlib's Figure and Axes (imported only when drawing)
    top: Any
    view3d: Any
    altitude: Any
    size: Any
    error: Any
    planar: bool


def _solve_panels(planar: bool, with_truth: bool) -> _SolvePanels:
    figure = _new_figure((13.0, 8.5) if not planar else (11.0, 6.5))
    if planar:
        grid = figure.add_gridspec(2, 2, width_ratios=[1.6, 1.0])
        return _SolvePanels(figure, figure.add_subplot(grid[:, 0]), None, None, figure.add_subplot(grid[0, 1] if with_truth else grid[:, 1]),
                            figure.add_subplot(grid[1, 1]) if with_truth else None, True)
    grid = figure.add_gridspec(2, 2, width_ratios=[1.25, 1.0])
    view3d = figure.add_subplot(grid[0, 0], projection="3d")
    top = figure.add_subplot(grid[0, 1])
    altitude = figure.add_subplot(grid[1, 0] if with_truth else grid[1, :])
    return _SolvePanels(figure, top, view3d, altitude, None, figure.add_subplot(grid[1, 1]) if with_truth else None, False)


def _line(panels: _SolvePanels, points: np.ndarray, t: np.ndarray, style: str, **kwargs) -> None:
    """One path in the top view, the 3-D view and the altitude panel (those the figure has)."""
    panels.top.plot(points[:, 0], points[:, 1], style, **kwargs)
    if panels.view3d is not None:
        panels.view3d.plot(points[:, 0], points[:, 1], points[:, 2], style, **kwargs)
    if panels.altitude is not None:
        panels.altitude.plot(t, points[:, 2], style, **kwargs)


def _draw_reference(panels: _SolvePanels, problem0: RangeProblem, beacons) -> None:
    ref = problem0.ref_position_m
    if beacons is not None:
        panels.top.plot(beacons[:, 0], beacons[:, 1], "o", color="k", ms=7, mfc="none", mew=1.5, ls="none", label=f"beacons ({len(beacons)})")
        if panels.view3d is not None:
            panels.view3d.scatter(beacons[:, 0], beacons[:, 1], beacons[:, 2], marker="o", color="k", s=40, label=f"beacons ({len(beacons)})")
    else:
        panels.top.plot(ref[:, 0], ref[:, 1], "o-", color="k", ms=3, lw=0.8, mfc="none", label="reference (GPS)")
        if panels.view3d is not None:
            panels.view3d.plot(ref[:, 0], ref[:, 1], ref[:, 2], "o-", color="k", ms=3, lw=0.8, mfc="none", label="reference (GPS)")
    if panels.altitude is not None:
        t_ref, _ = _axis_time(problem0)
        panels.altitude.plot(t_ref, ref[:, 2], "o-", color="k", ms=3, lw=0.8, mfc="none", label="reference (GPS)" if beacons is None else "beacons")


_PART_STYLES = ("-", "--", ":", "-.")


def _draw_region(panels: _SolvePanels, name: str, problem: RangeProblem, result: AgentResult, colour, t: np.ndarray, extent: float) -> list:
    """The 95 % region's parts (magnified in the planar view when too small to see); returns the parts."""
    parts = _region_parts(problem, result)
    magnify = 1.0 if not panels.planar else _magnification(extent, parts)
    drawn = _drawn(problem.num_measurements if result.waypoints_world_m is None else len(result.waypoints_world_m))
    for j, (part_name, centres, shapes) in enumerate(parts):
        style = _PART_STYLES[j % len(_PART_STYLES)]
        factor = f", drawn x{magnify:g}" if magnify != 1.0 else ""
        part_label = f"{name} 95 % region{factor}, part {j + 1}: {part_name}" if result.region is not None else f"{name} {part_name}{factor}"
        for n, k in enumerate(drawn):
            outline = _ellipse(centres[k, :2], shapes[k, :2, :2], magnify)
            if panels.planar:
                panels.top.fill(outline[:, 0], outline[:, 1], color=colour, alpha=0.35 if j == 0 else 0.15, lw=0, label=part_label if n == 0 else None)
            else:
                panels.top.plot(outline[:, 0], outline[:, 1], style, color=colour, lw=0.7, alpha=0.8, label=part_label if n == 0 else None)
        if panels.view3d is not None:
            for k in drawn[::3]:
                x, y, z = ellipsoid_wire(centres[k], shapes[k], 1.0, resolution=10)
                panels.view3d.plot_wireframe(x, y, z, color=colour, alpha=0.12, lw=0.4, linestyles=style)
        if panels.altitude is not None:
            half = np.sqrt(np.maximum(shapes[:, 2, 2], 0.0))
            panels.altitude.fill_between(t, centres[:, 2] - half, centres[:, 2] + half, color=colour, alpha=0.12 if j == 0 else 0.06,
                                         hatch=None if j == 0 else "//", lw=0.0, label=f"{name} 95 % region in z, part {j + 1}: {part_name}")
        if panels.size is not None:
            radius = np.sqrt(np.maximum(np.linalg.eigvalsh(shapes[:, :2, :2])[:, -1], 0.0))
            panels.size.plot(t, radius, style, color=colour, lw=0.9, label=f"{name}, part {j + 1}: {part_name}" if result.region is not None else name)
    return parts


def _draw_agent(panels: _SolvePanels, index: int, name: str, problem: RangeProblem, result: AgentResult, true: np.ndarray | None, extent: float) -> None:
    """One agent: its truth (dashed black), estimate, region, alternatives and error against the truth."""
    colour, marker = _agent_style(index)
    t, _ = _axis_time(problem)
    if true is not None:
        _line(panels, true, t, "--", color="k", lw=1.2, alpha=0.8, label=f"{name} truth")
    if result.waypoints_world_m is None:
        panels.top.plot([], [], " ", label=f"{name}: {result.status.value}, no pose")
        return
    way = result.waypoints_world_m
    few = len(way) <= 200
    _line(panels, way, t, marker + "-" if few else "-", color=colour, ms=4, lw=0.9 if few else 0.6, label=f"{name} estimate ({result.status.value})")
    parts = _draw_region(panels, name, problem, result, colour, t, extent)
    for i, alt in enumerate(result.alternatives):
        _line(panels, _alternative_waypoints(problem, alt), t, ":", color=colour, lw=1.2, alpha=0.7,
              label=f"{name} alternative {i + 1} (p = {alt.p_value:.2f}): {_short(alt.note)}")
    if panels.error is not None and true is not None:
        dims = 2 if panels.planar else 3
        panels.error.plot(t, np.linalg.norm(way[:, :dims] - true[:, :dims], axis=1), "-", color=colour, lw=0.9, label=f"{name} |estimate - truth|")
        if parts:
            bound = np.sqrt(np.maximum(np.linalg.eigvalsh(parts[0][2][:, :dims, :dims])[:, -1], 0.0))
            panels.error.plot(t, bound, "--", color=colour, lw=0.8, label=f"{name} 95 % region's largest semi-axis")


def _label_panels(panels: _SolvePanels, every: list, time_label: str) -> None:
    top = panels.top
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title("top view (to scale)" if not panels.planar else "positions and 95 % regions (to scale)")
    top.legend(fontsize=7, loc="best")
    top.grid(True, alpha=0.3)
    if panels.view3d is not None:
        _equal_3d(panels.view3d, np.vstack([p[:, :3] for p in every]))
        panels.view3d.set_xlabel("x [m]")
        panels.view3d.set_ylabel("y [m]")
        panels.view3d.set_zlabel("z [m]")
        panels.view3d.set_title("3-D view (to scale)")
    for axes, ylabel, title in ((panels.altitude, "z [m]", "altitude"), (panels.size, "largest semi-axis [m]", "95 % region size along the run (not magnified)"),
                                (panels.error, "position error [m]", "error against the truth")):
        if axes is None:
            continue
        axes.set_xlabel(time_label)
        axes.set_ylabel(ylabel)
        axes.set_title(title)
        axes.legend(fontsize=7, loc="best")
        axes.grid(True, which="both", alpha=0.3)
    if panels.size is not None:
        panels.size.set_ylim(bottom=0.0)
    if panels.error is not None:
        panels.error.set_yscale("log")


def plot_solve(problems: dict[str, RangeProblem], results: dict[str, AgentResult], truth: dict[str, np.ndarray] | None = None, title: str = ""):
    """The solve's figure (``fglocal solve --plot``): for 3-D models a 3-D view, a top view and
    altitude against time (or waypoint index), all to scale; for the planar model a top view with
    the beacons as points. Each agent has its own colour; the 95 % region's parts are named by the
    solution they surround (magnified, with the factor in the legend, when too small to see) and
    each alternative by its note. ``truth``: per agent the true world positions at its ranges
    (N, 3) [m], drawn dashed black, and then a panel of the error |estimate - truth| against time."""
    planar = bool(results) and all(r.model == "planar" for r in results.values())
    truth = {name: np.asarray(t, dtype=float) for name, t in (truth or {}).items()}
    panels = _solve_panels(planar, bool(truth))
    problem0 = next(iter(problems.values()))
    ref = problem0.ref_position_m
    every = [ref] + [r.waypoints_world_m for r in results.values() if r.waypoints_world_m is not None] + list(truth.values())
    every += [_alternative_waypoints(problems[name], alt) for name, r in results.items() for alt in r.alternatives]
    extent = float(np.max(np.ptp(np.vstack([p[:, :2] for p in every]), axis=0)))
    _draw_reference(panels, problem0, _beacons(ref))
    for index, (name, result) in enumerate(results.items()):
        _draw_agent(panels, index, name, problems[name], result, truth.get(name), extent)
    _label_panels(panels, every, _axis_time(problem0)[1])
    if title:
        panels.figure.suptitle(title, fontsize=10)
    return panels.figure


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


def _wrap(text: str, width: int = 70, lines: int = 4) -> str:
    import textwrap

    wrapped = textwrap.wrap(text, width)
    return "\n".join(wrapped[:lines]) + (" ..." if len(wrapped) > lines else "")


def plot_plans(plans):
    """``fglocal plan --plot``: one panel per plan in a grid (two columns), each a 3-D view to scale
    of the planned reference and agents with the predicted 95 % ellipsoids (the Gaussian region of
    the predicted covariance, the level ``solve`` draws; magnified when too small to see, the factor
    in the legend), the most informative waypoints starred, and the verdict and its reason."""
    columns = 1 if len(plans) == 1 else 2
    rows = -(-len(plans) // columns)
    figure = _new_figure((7.0 * columns, 6.2 * rows))
    for j, plan in enumerate(plans):
        axes = figure.add_subplot(rows, columns, j + 1, projection="3d")
        lines = [plan.source]
        points = []
        for index, (name, r) in enumerate(plan.results.items()):
            colour, marker = _agent_style(index)
            ref = plan.trajectories[name].ref_position_m
            points.append(ref)
            if index == 0:
                axes.plot(ref[:, 0], ref[:, 1], ref[:, 2], "o-", color="k", ms=3, lw=0.8, mfc="none", label="reference (planned)")
            way = r.waypoints_world_m
            if way is None:  # the planned path at the assumed transform, without a covariance
                way = plan.trajectories[name].local_position_m @ r.prediction.assumed_R_local.T + r.prediction.assumed_t_local
            points.append(way)
            axes.plot(way[:, 0], way[:, 1], way[:, 2], marker + "--", color=colour, ms=4, lw=0.8, label=f"{name} (assumed transform)")
            lines.append(f"{name}: {r.status.value}" + (f" - {_wrap(r.status_reason, 80, 2)}" if r.status_reason else ""))
            if r.world_sigmas is None:
                continue
            dims = 2 if r.model == "planar" else 3
            shapes = r.world_sigmas.waypoint_covariance_m2 * CHI2_95[dims]
            extent = float(np.max(np.ptp(np.vstack([ref, way]), axis=0)))
            largest = float(np.sqrt(max(np.linalg.eigvalsh(c).max() for c in shapes)))
            magnify = 1.0 if largest >= 0.03 * extent else float(10 ** np.floor(np.log10(0.03 * extent / max(largest, 1e-12))))
            for k in _drawn(len(way)):
                x, y, z = ellipsoid_wire(way[k], shapes[k], magnify, resolution=10)
                axes.plot_wireframe(x, y, z, color=colour, alpha=0.2, lw=0.5)
            axes.plot([], [], "-", color=colour, alpha=0.5, label=f"{name} predicted 95 % ellipsoids" + (f", drawn x{magnify:g}" if magnify != 1 else ""))
            best = [k for k in r.prediction.most_informative_waypoints if k < len(way)]
            if best:
                axes.scatter(way[best, 0], way[best, 1], way[best, 2], marker="*", s=140, color="gold", edgecolors="k", zorder=5,
                             label=f"{name} most informative waypoints ({', '.join(str(k) for k in best)})")
            if r.prediction.rms_waypoint_sigma_m is not None:
                lines[-1] += f"\n  RMS predicted waypoint 1-sigma {r.prediction.rms_waypoint_sigma_m:.1f} m"
            region = r.prediction.region_95
            if region is not None and region["with_region"]:
                width = ", ".join(f"{v:.0f}" for v in region["waypoint_half_width_m"]["median"])
                lines[-1] += f"; predicted 95 % region half-width (x, y, z) [{width}] m"
        _equal_3d(axes, np.vstack(points))
        axes.set_title("\n".join(lines), fontsize=8, loc="left")
        axes.set_xlabel("x [m]")
        axes.set_ylabel("y [m]")
        axes.set_zlabel("z [m]")
        axes.legend(loc="lower left", fontsize=7)
    return figure


def plot_sweep(cells: list[dict], title: str = ""):
    """``fglocal sweep --plot``: the 95 % region's coverage, the efficiency (RMS error in units of
    each trial's Cramer-Rao bound) and the mean NEES against SNR, one line per N (and per method and
    trajectory kind when the sweep has several), with their targets (0.95, 1, the unknowns' count)."""
    figure = _new_figure((14.0, 4.4))
    coverage, efficiency, nees = figure.subplots(1, 3)
    groups = sorted({(c["method"], c["kind"], c["n"]) for c in cells})
    several = len({(m, k) for m, k, _ in groups}) > 1
    for index, (method, kind, n) in enumerate(groups):
        rows = sorted((c for c in cells if (c["method"], c["kind"], c["n"]) == (method, kind, n)), key=lambda c: c["snr_db"])
        snr = [c["snr_db"] for c in rows]
        label = f"N = {n}" + (f", {method}, {kind}" if several else "")
        style = dict(color=f"C{index % 10}", marker=AGENT_MARKERS[index % len(AGENT_MARKERS)], ms=5, lw=1.0)

        def values(key, rows=rows):
            return [np.nan if c.get(key) is None else c[key] for c in rows]

        coverage.plot(snr, values("region_coverage"), "-", label=f"{label}: 95 % region", **style)
        coverage.plot(snr, values("gaussian_coverage"), ":", label=f"{label}: Gaussian ellipsoid", **{**style, "ms": 3})
        efficiency.plot(snr, values("efficiency_translation"), "-", label=f"{label}: translation", **style)
        efficiency.plot(snr, values("efficiency_rotation"), "--", label=f"{label}: rotation", **{**style, "ms": 3})
        nees.plot(snr, values("nees_mean"), "-", label=label, **style)
    coverage.axhline(0.95, color="k", lw=0.8, ls="--", label="target 0.95")
    efficiency.axhline(1.0, color="k", lw=0.8, ls="--", label="the bound (1)")
    nees.axhline(6.0, color="k", lw=0.8, ls="--", label="expected: 6 (the pose's 6x6 covariance)")
    for ax, ylabel, name in ((coverage, "share of true waypoints inside", "coverage"),
                             (efficiency, "RMS error / Cramer-Rao bound", "efficiency"), (nees, "mean NEES", "NEES")):
        ax.set_xlabel("SNR [dB]")
        ax.set_ylabel(ylabel)
        ax.set_title(name)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    efficiency.set_yscale("log")  # a few trials far off the bound would flatten the rest
    nees.set_yscale("log")
    if title:
        figure.suptitle(title, fontsize=10)
    return figure


def plot_proposal(problems: dict, proposals: dict):
    """``fglocal plan --propose --plot``: one 3-D panel per agent in the mover's frame (the agent's
    local frame, or the world for ``--move reference``), to scale: the flown track, the proposed
    waypoints and the current velocity held, with the status now and the prediction."""
    figure = _new_figure((7.0 * min(len(proposals), 2), 6.2 * (-(-len(proposals) // 2))))
    for j, (name, p) in enumerate(proposals.items()):
        problem = problems[name]
        axes = figure.add_subplot(-(-len(proposals) // 2), min(len(proposals), 2), j + 1, projection="3d")
        flown = problem.local_position_m if p.frame == "local" else problem.ref_position_m
        axes.plot(flown[:, 0], flown[:, 1], flown[:, 2], "o-", color="k", ms=3, lw=0.8, mfc="none", label="flown")
        for path, style, label in ((p.held_waypoints_m, "s--", "current velocity held"), (p.waypoints_m, "*-", "proposed")):
            joined = np.vstack([flown[-1:], path])
            axes.plot(joined[:, 0], joined[:, 1], joined[:, 2], style, ms=7 if style[0] == "*" else 4, lw=1.2, label=label)
        _equal_3d(axes, np.vstack([flown, p.waypoints_m, p.held_waypoints_m]))
        title = (f"{name}: now {p.status_now.value}; proposal in the {p.frame} frame, predicted {p.predicted.status} (p_ok {p.predicted.p_ok:.2f}; "
                 f"held {p.held.p_ok:.2f})\n" + _wrap(p.resolves, 90, 3))
        axes.set_title(title, fontsize=8, loc="left")
        axes.set_xlabel("x [m]")
        axes.set_ylabel("y [m]")
        axes.set_zlabel("z [m]")
        axes.legend(loc="lower left", fontsize=7)
    return figure
