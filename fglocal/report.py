"""The JSON report (a contract other tools read) and the human-readable summary.

Report shape (documented in the README)::

    {"fglocal_version": ..., "source": ..., "conventions": {...},
     "agents": {"<agent>": {"status", "status_reason", "rotation", "translation", "covariance",
                            "residual_rms_m", "sigma_m", "sigma_estimated", ...}}}

Non-finite numbers are written as null (JSON has no NaN).
"""

from __future__ import annotations

import json
import math

import numpy as np

from fglocal.problem import StarProblem
from fglocal.result import AgentResult, StarResult
from fglocal.so3 import yaw_pitch_roll_deg

CONVENTIONS = {
    "transform": "p_world = rotation @ p_local + translation (world_T_local)",
    "rotation": "world_R_local, 3x3, rows",
    "translation": "world_t_local [m]",
    "covariance": "gtsam marginal of world_T_local: 6x6 in the tangent space at the estimate, "
                  "order [rotation rad (x, y, z), translation m (x, y, z)], right perturbation "
                  "world_T_local * Exp(xi), axes of the local frame",
    "world_axes": "translation_sigma_m, rotation_sigma_deg and waypoint sigmas are 1-sigma along world x, y, z",
    "yaw_pitch_roll_deg": "rotation = Rz(yaw) Ry(pitch) Rx(roll)",
}


def _clean(value):
    """numpy -> JSON-ready Python, non-finite -> None."""
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return [_clean(v) for v in value.tolist()] if value.ndim else _clean(value.item())
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def agent_report(result: AgentResult, time_s=None) -> dict:
    """The JSON object for one agent."""
    out = {
        "status": result.status.value,
        "status_reason": result.status_reason,
        "rotation": result.world_R_local,
        "translation": result.world_t_local,
        "covariance": result.covariance,
        "residual_rms_m": result.residual_rms_m,
        "sigma_m": result.sigma_m,
        "sigma_estimated": result.sigma_estimated,
        "num_measurements": result.num_measurements,
        "cost": result.cost,
        "warnings": list(result.warnings),
        "timings_s": dict(result.timings_s),
    }
    if result.world_R_local is not None:
        out["yaw_pitch_roll_deg"] = list(yaw_pitch_roll_deg(result.world_R_local))
        out["residuals_m"] = result.residuals_m
        waypoints = []
        for k, position in enumerate(result.waypoints_world_m):
            point = {"world_m": position}
            if time_s is not None:
                point["t"] = time_s[k]
            if result.world_sigmas is not None:
                point["sigma_m"] = result.world_sigmas.waypoint_sigma_m[k]
            waypoints.append(point)
        out["waypoints"] = waypoints
    if result.world_sigmas is not None:
        out["translation_sigma_m"] = result.world_sigmas.translation_sigma_m
        out["rotation_sigma_deg"] = result.world_sigmas.rotation_sigma_deg
    if result.fisher is not None:
        out["fisher"] = {"rank": result.fisher.rank, "condition": result.fisher.condition,
                         "singular_values": result.fisher.singular_values}
    out["alternatives"] = [
        {"rotation": alt.world_R_local, "translation": alt.world_t_local, "residual_rms_m": alt.residual_rms_m,
         "cost": alt.cost, "p_value": alt.p_value, "mean_altitude_m": alt.mean_altitude_m,
         "yaw_pitch_roll_deg": list(yaw_pitch_roll_deg(alt.world_R_local)), "note": alt.note}
        for alt in result.alternatives]
    if result.observability is not None:
        obs = result.observability
        out["observability"] = {
            "observable": obs.observable, "fisher_rank": obs.fisher.rank, "fisher_condition": obs.fisher.condition,
            "p_rank": obs.p_rank, "a_rank": obs.a_rank, "num_measurements": obs.num_measurements,
            "min_unique_measurements": obs.min_unique, "reference_shape": obs.ref_shape, "agent_shape": obs.agent_shape,
            "spreads_m": obs.spreads_m, "nearly_coplanar": obs.nearly_coplanar, "reasons": list(obs.reasons)}
    out["search"] = {"starts": result.num_starts, "distinct_minima": result.num_minima}
    if result.initial is not None:
        out["initialization"] = {"method": result.initial.method}
        if result.initial.sdp is not None:
            sdp = result.initial.sdp
            out["initialization"]["sdp"] = {
                "status": sdp.status, "eigenvalue_ratio": sdp.eigenvalue_ratio, "eigenvalues": sdp.eigenvalues,
                "objective": sdp.objective, "rotation_singular_values": sdp.rotation_singular_values}
    if result.refinement is not None:
        ref = result.refinement
        out["refinement"] = {"method": ref.method, "iterations": ref.iterations, "initial_cost": ref.initial_cost,
                             "final_cost": ref.final_cost, "converged": ref.converged, "stop_reason": ref.stop_reason}
    extra = getattr(result, "report_fields", None)  # field options (fglocal.field): model, bias, outliers, ...
    if extra is not None:
        out.update(extra())
    return out


def report_dict(result: StarResult, star: StarProblem | None = None) -> dict:
    from fglocal import __version__

    agents = {}
    for name, agent in result.agents.items():
        time_s = None if star is None else star.agents[name].time_s
        agents[name] = agent_report(agent, time_s)
    return _clean({"fglocal_version": __version__, "source": result.source, "conventions": CONVENTIONS, "agents": agents})


def report_json(result: StarResult, star: StarProblem | None = None) -> str:
    return json.dumps(report_dict(result, star), indent=2, allow_nan=False)


def _vec(values, fmt="{:.1f}") -> str:
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def format_summary(result: StarResult) -> str:
    """A few readable lines per agent."""
    lines = []
    for name, agent in result.agents.items():
        lines.append(f"agent {name}: {agent.status.value}" + (f" ({agent.status_reason})" if agent.status_reason else ""))
        if agent.world_R_local is None:
            continue
        yaw, pitch, roll = yaw_pitch_roll_deg(agent.world_R_local)
        lines.append(f"  N = {agent.num_measurements}, residual RMS {agent.residual_rms_m:.2f} m, "
                     + (f"sigma {agent.sigma_m:.2f} m (" + (f"estimated from residuals, N - {getattr(agent, 'dof', 6)} dof" if agent.sigma_estimated else "given") + ")"
                        if agent.sigma_m is not None else "sigma unknown"))
        lines.append(f"  rotation yaw/pitch/roll {yaw:.2f} / {pitch:.2f} / {roll:.2f} deg")
        lines.append(f"  translation {_vec(agent.world_t_local)} m")
        if agent.world_sigmas is not None:
            lines.append(f"  1-sigma translation (world x, y, z) {_vec(agent.world_sigmas.translation_sigma_m)} m, "
                         f"rotation {_vec(agent.world_sigmas.rotation_sigma_deg, '{:.2f}')} deg")
        if agent.initial is not None and agent.initial.sdp is not None:
            lines.append(f"  SDP {agent.initial.sdp.status}, eigenvalue ratio {agent.initial.sdp.eigenvalue_ratio:.3g}; "
                         f"{agent.num_starts} starts screened, {agent.num_minima} distinct minima refined by {agent.refinement.method}")
        lines.extend(getattr(agent, "summary_lines", lambda: [])())
        for k, alt in enumerate(agent.alternatives, start=1):
            yaw_a, pitch_a, roll_a = yaw_pitch_roll_deg(alt.world_R_local)
            lines.append(f"  alternative {k} (p = {alt.p_value:.2f}): {alt.note}")
            lines.append(f"    yaw/pitch/roll {yaw_a:.2f} / {pitch_a:.2f} / {roll_a:.2f} deg, translation {_vec(alt.world_t_local)} m")
        if agent.observability is not None:
            for reason in agent.observability.reasons:
                if reason not in agent.status_reason:
                    lines.append(f"  geometry: {reason}")
        for warning in agent.warnings:
            lines.append(f"  warning: {warning}")
    return "\n".join(lines)
