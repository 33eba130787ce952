"""The JSON report (a contract other tools read) and the human-readable summary.

Every agent object has the same keys whatever its status, model or options; a value that does not
apply or is not determined is ``null`` (docs/report.md lists them). Non-finite numbers are written
as null (JSON has no NaN).
"""

from __future__ import annotations

import math

import numpy as np

from fglocal.core.problem import StarProblem
from fglocal.core.so3 import yaw_pitch_roll_deg
from fglocal.models import DEFAULT_MODEL, get_model
from fglocal.pipeline.result import AgentResult, StarResult

CONVENTIONS = {
    "transform": "p_world = rotation @ p_local + translation (world_T_local)",
    "rotation": "world_R_local, 3x3, rows",
    "translation": "world_t_local [m]",
    "covariance": "gtsam marginal of world_T_local: 6x6 in the tangent space at the estimate, "
                  "order [rotation rad (x, y, z), translation m (x, y, z)], right perturbation "
                  "world_T_local * Exp(xi), axes of the local frame",
    "world_axes": "translation_sigma_m, rotation_sigma_deg and waypoint sigmas are 1-sigma along world x, y, z",
    "yaw_pitch_roll_deg": "rotation = Rz(yaw) Ry(pitch) Rx(roll)",
    "model_covariance": "covariance of the model's own parameters at world_T_local, in the order of 'parameters' "
                        "(4dof: [yaw rad, t_x, t_y, t_z m in world axes]; planar: [yaw rad, t_x, t_y m])",
    "range_model": "range = (1 + range_scale) * |p_world - p_ref| + range_bias_m + noise",
    "drift": "with --ins-drift: rotation, translation and covariance are the INS frame at the first waypoint; "
             "waypoints are each range's own world position on the drift chain, with its own sigma",
}


def clean(value):
    """numpy -> JSON-ready Python, non-finite -> None."""
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return [clean(v) for v in value.tolist()] if value.ndim else clean(value.item())
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


#: The pose region's samples in the report: at most this many, evenly spaced over all of them.
REPORTED_POSE_SAMPLES = 256


def _waypoints(result: AgentResult, time_s) -> list | None:
    if result.waypoints_world_m is None:
        return None
    sigmas = None if result.world_sigmas is None else result.world_sigmas.waypoint_sigma_m
    regions = None if result.region is None else result.region.waypoint_regions
    return [{"t": None if time_s is None else time_s[k], "world_m": position, "sigma_m": None if sigmas is None else sigmas[k],
             "region_95": None if regions is None else [{"center_m": part["center_m"], "shape_m2": part["shape_m2"]} for part in regions[k]]}
            for k, position in enumerate(result.waypoints_world_m)]


def _region(result: AgentResult) -> dict | None:
    region = result.region
    if region is None:
        return None
    shown = np.unique(np.linspace(0, len(region.samples_stat) - 1, min(REPORTED_POSE_SAMPLES, len(region.samples_stat))).round().astype(int))
    return {
        "method": region.method, "level": region.level, "gaussian_consistent": region.gaussian_consistent, "capped": region.capped,
        "sigma_estimated": region.sigma_estimated,
        "thresholds": {"pose": region.threshold_pose, "waypoint": region.threshold_waypoint},
        "parts": [{"rotation": m["rot"], "translation": m["t"], "range_bias_m": m["bias_m"] if result.estimate_bias else None,
                   "range_scale": m.get("scale") if result.estimate_scale else None, "statistic": m["stat"]}
                  for m in region.minima],
        "translation_box_m": region.translation_box_m(),
        "waypoint_extent_m": region.waypoint_extents_m(),
        "volume_ratio_median": float(np.median(region.volume_ratios())),
        "representation": "samples",
        "num_samples": len(region.samples_stat),
        "samples": {"rotation_vector_rad": region.samples_rotvec[shown], "translation_m": region.samples_t[shown],
                    "statistic": region.samples_stat[shown], "part": region.samples_minimum[shown]},
        "notes": list(region.notes),
        "profiles": region.profiles() if hasattr(region, "profiles") else None,  # a drift chain's walks (fglocal.drift.regions)
    }


def _initialization(result: AgentResult) -> dict:
    sdp = None if result.initial is None else getattr(result.initial, "sdp", None)
    return {
        "method": result.init_method or getattr(result.initial, "method", None),
        "starts": result.num_starts,
        "sdp": None if sdp is None else {"status": sdp.status, "eigenvalue_ratio": sdp.eigenvalue_ratio, "eigenvalues": sdp.eigenvalues,
                                         "objective": sdp.objective, "rotation_singular_values": sdp.rotation_singular_values},
    }


def _observability(result: AgentResult) -> dict | None:
    obs = result.observability
    if obs is None:
        return None
    return {"observable": obs.observable, "fisher_rank": obs.fisher.rank, "fisher_condition": obs.fisher.condition,
            "p_rank": obs.p_rank, "a_rank": obs.a_rank, "num_measurements": obs.num_measurements,
            "min_unique_measurements": obs.min_unique, "reference_shape": obs.ref_shape, "agent_shape": obs.agent_shape,
            "spreads_m": obs.spreads_m, "nearly_coplanar": obs.nearly_coplanar, "reasons": list(obs.reasons)}


def _partial(result: AgentResult) -> dict | None:
    p = result.partial
    if p is None:
        return None
    return {"determined": list(p.parameters), "undetermined": list(p.undetermined), "values": dict(zip(p.parameters, p.values)),
            "sigmas": dict(zip(p.parameters, p.sigmas.tolist())), "covariance": {"parameters": list(p.parameters), "matrix": p.covariance}}


def _drift(result: AgentResult) -> dict | None:
    d = result.drift
    return None if d is None else d.as_dict()


def _prediction(result: AgentResult) -> dict:
    p = result.prediction
    if p is None:
        return {}
    return {"predicted": True,
            "assumed_transform": {"rotation": p.assumed_R_local, "translation": p.assumed_t_local, "yaw_pitch_roll_deg": list(p.assumed_yaw_pitch_roll_deg)},
            "rms_waypoint_sigma_m": p.rms_waypoint_sigma_m, "waypoint_information": list(p.waypoint_information),
            "most_informative_waypoints": list(p.most_informative_waypoints), "predicted_region_95": p.region_95}


def agent_report(result: AgentResult, time_s=None) -> dict:
    """The JSON object for one agent (every key present; see docs/report.md)."""
    determined = result.world_R_local is not None
    sigmas = result.world_sigmas
    ref = result.refinement
    model = get_model(result.model)
    out = {
        "status": result.status.value,
        "status_reason": result.status_reason,
        "model": result.model,
        "dof": result.dof,
        "rotation": result.world_R_local,
        "translation": result.world_t_local,
        "covariance": result.covariance,
        "yaw_pitch_roll_deg": None if result.world_R_local is None else list(yaw_pitch_roll_deg(result.world_R_local)),
        "translation_sigma_m": None if sigmas is None else sigmas.translation_sigma_m,
        "rotation_sigma_deg": None if sigmas is None else sigmas.rotation_sigma_deg,
        "residual_rms_m": result.residual_rms_m,
        "residuals_m": result.residuals_m if determined else None,
        "sigma_m": result.sigma_m,
        "sigma_estimated": result.sigma_estimated,
        "num_measurements": result.num_measurements,
        "cost": result.cost,
        "waypoints": _waypoints(result, time_s),
        "region_95": _region(result),
        "model_covariance": None if result.model_covariance is None else {"parameters": list(model.parameter_names), "matrix": result.model_covariance},
        "yaw_sigma_deg": result.yaw_sigma_deg,
        "yaw_covariance": result.model_covariance if "yaw" in model.parameter_names else None,
        "range_bias_m": result.range_bias_m,
        "range_bias_sigma_m": result.range_bias_sigma_m,
        "range_scale": result.range_scale,
        "range_scale_sigma": result.range_scale_sigma,
        "partial": _partial(result),
        "drift": _drift(result),
        "robust": None if result.robust is None else {"estimator": result.robust, "k_sigma": result.robust_k_sigma},
        "outliers": None if result.outliers is None else list(result.outliers),
        "num_outliers": result.num_outliers,
        "fit": None if result.fit is None else {"statistic": result.fit.statistic, "dof": result.fit.dof, "p_value": result.fit.p_value,
                                                "rejected": result.fit.rejected, "suggested_sigma_m": result.fit.suggested_sigma_m,
                                                "side": result.fit.side or None},
        "fisher": None if result.fisher is None else {"rank": result.fisher.rank, "condition": result.fisher.condition,
                                                       "singular_values": result.fisher.singular_values},
        "initialization": _initialization(result),
        "search": {"starts": result.num_starts, "distinct_minima": result.num_minima},
        "refinement": None if ref is None else {"method": ref.method, "iterations": ref.iterations, "initial_cost": ref.initial_cost,
                                                "final_cost": ref.final_cost, "converged": ref.converged, "stop_reason": ref.stop_reason},
        "alternatives": [
            {"rotation": alt.world_R_local, "translation": alt.world_t_local, "residual_rms_m": alt.residual_rms_m,
             "cost": alt.cost, "p_value": alt.p_value, "mean_altitude_m": alt.mean_altitude_m,
             "yaw_pitch_roll_deg": list(yaw_pitch_roll_deg(alt.world_R_local)), "range_bias_m": alt.range_bias_m,
             "range_scale": alt.range_scale, "note": alt.note}
            for alt in result.alternatives],
        "observability": _observability(result),
        "findings": [f.as_dict() for f in result.findings],
        "warnings": list(result.warnings),
        "timings_s": dict(result.timings_s),
    }
    out.update(_prediction(result))
    return out


def report_dict(result: StarResult, star: StarProblem | None = None, extra: dict | None = None) -> dict:
    """The JSON-ready report of a star solve (``extra``: further top-level fields)."""
    from fglocal import __version__

    agents = {}
    for name, agent in result.agents.items():
        time_s = None if star is None else star.agents[name].time_s
        agents[name] = agent_report(agent, time_s)
    document = {"fglocal_version": __version__, "source": result.source, "conventions": CONVENTIONS, **(extra or {}), "agents": agents}
    return clean(document)


def _vec(values, fmt="{:.1f}") -> str:
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def agent_summary(name: str, agent: AgentResult) -> list[str]:
    """A few readable lines for one agent."""
    lines = [f"agent {name}: {agent.status.value}" + (f" ({agent.status_reason})" if agent.status_reason else "")]
    if agent.partial is not None:
        lines.append("  determined: " + ", ".join(_partial_value(n, v, s) for n, v, s in zip(agent.partial.parameters, agent.partial.values, agent.partial.sigmas))
                     + "; not determined: " + ", ".join(agent.partial.undetermined))
    if agent.world_R_local is None:
        return lines
    yaw, pitch, roll = yaw_pitch_roll_deg(agent.world_R_local)
    how = ("1.4826 MAD of the drift chain's residuals" if agent.drift is not None else f"estimated from residuals, N - {agent.dof} dof")
    sigma = (f"sigma {agent.sigma_m:.2f} m (" + (how if agent.sigma_estimated else "given") + ")" if agent.sigma_m is not None else "sigma unknown")
    lines.append(f"  N = {agent.num_measurements}, residual RMS {agent.residual_rms_m:.2f} m, {sigma}")
    lines.append(f"  rotation yaw/pitch/roll {yaw:.2f} / {pitch:.2f} / {roll:.2f} deg")
    lines.append(f"  translation {_vec(agent.world_t_local)} m")
    if agent.world_sigmas is not None:
        lines.append(f"  1-sigma translation (world x, y, z) {_vec(agent.world_sigmas.translation_sigma_m)} m, "
                     f"rotation {_vec(agent.world_sigmas.rotation_sigma_deg, '{:.2f}')} deg")
    if agent.region is not None:
        region = agent.region
        parts = len(region.minima)
        extent = np.median(region.waypoint_extents_m(), axis=0)
        gaussian = np.median(np.sqrt(np.diagonal(region.gaussian_shapes, axis1=1, axis2=2)), axis=0)
        lines.append(f"  95 % region ({region.method}" + (f", {parts} parts" if parts > 1 else "") + f"): waypoint half-width (world x, y, z) median "
                     f"{_vec(extent)} m, Gaussian 95 % {_vec(gaussian)} m" + ("" if region.gaussian_consistent else "; not Gaussian: quote region_95"))
    method = agent.refinement.method if agent.refinement is not None else "-"
    sdp = getattr(agent.initial, "sdp", None)
    if sdp is not None:
        lines.append(f"  SDP {sdp.status}, eigenvalue ratio {sdp.eigenvalue_ratio:.3g}; "
                     f"{agent.num_starts} starts screened, {agent.num_minima} distinct minima refined by {method}")
    else:
        lines.append(f"  initialization {agent.init_method}: {agent.num_starts} starts, {agent.num_minima} distinct minima refined by {method}")
    if agent.model != DEFAULT_MODEL or agent.robust:
        lines.append(f"  model {agent.model}" + (f", yaw 1-sigma {agent.yaw_sigma_deg:.2f} deg" if agent.yaw_sigma_deg is not None else "")
                     + (f", robust {agent.robust} (k = {agent.robust_k_sigma:g} sigma)" if agent.robust else ""))
    if agent.outliers is not None:
        flagged = [k for k, o in enumerate(agent.outliers) if o]
        lines.append(f"  outliers: {len(flagged)} of {len(agent.outliers)} ranges" + (f" (rows {', '.join(map(str, flagged))})" if flagged else ""))
    if agent.range_bias_m is not None:
        sigma_b = f" +- {agent.range_bias_sigma_m:.2f}" if agent.range_bias_sigma_m is not None else ""
        lines.append(f"  range bias {agent.range_bias_m:.2f}{sigma_b} m")
    if agent.range_scale is not None:
        sigma_k = f" +- {agent.range_scale_sigma:.4f}" if agent.range_scale_sigma is not None else ""
        lines.append(f"  range scale error {agent.range_scale:.4f}{sigma_k} (range = (1 + k) distance)")
    if agent.drift is not None:
        lines.extend(f"  {line}" for line in agent.drift.summary_lines())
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
    return lines


def _partial_value(name: str, value, sigma: float) -> str:
    if name == "yaw":
        return (f"yaw {np.degrees(value):.2f}" if value is not None else "yaw") + f" +- {np.degrees(sigma):.2f} deg"
    if name == "scale":
        return (f"scale error {value:.4f}" if value is not None else "scale error") + f" +- {sigma:.4f}"
    unit = " rad" if name.startswith("omega") else " m"
    return (f"{name} {value:.3f}" if value is not None else name) + f" +- {sigma:.3f}{unit}"


def format_summary(result: StarResult) -> str:
    """A few readable lines per agent."""
    return "\n".join(line for name, agent in result.agents.items() for line in agent_summary(name, agent))
