"""The summary and JSON report of ``fglocal plan``: the same per-agent objects as ``solve``
(:func:`fglocal.io.report.agent_report`) plus the prediction, and a ranking of several plans."""

from __future__ import annotations

import json

import numpy as np
from scipy import stats

from fglocal.io.csv_files import read_trajectories_csv
from fglocal.io.report import CONVENTIONS, agent_report, clean
from fglocal.planning.plan import Plan, PlanParams, plan_agent, plan_score


def plan_files(paths, params: PlanParams) -> list[Plan]:
    """Read each planning CSV (:func:`fglocal.io.csv_files.read_trajectories_csv`) and plan every agent of it."""
    plans = []
    for path in paths:
        trajectories = read_trajectories_csv(path)
        plans.append(Plan(str(path), trajectories, {name: plan_agent(t, params, str(path)) for name, t in trajectories.items()}))
    return plans

def _vec(values, fmt="{:.2f}") -> str:
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def format_plan(plans: list[Plan]) -> str:
    lines = []
    for plan in plans:
        lines.append(f"{plan.source}: {len(plan.results)} agent(s), predicted (CRLB at the assumed transform, sigma given)")
        for name, r in plan.results.items():
            lines.append(f"agent {name}: {r.status.value}" + (f" ({r.status_reason})" if r.status_reason else ""))
            lines.append(f"  N = {r.num_measurements}, sigma {r.sigma_m:.2f} m, model {r.model}" + (" + range bias" if r.estimate_bias else "")
                         + f", Fisher rank {r.fisher.rank} of {r.dof}, condition {r.fisher.condition:.3g}")
            if r.world_sigmas is None:
                continue
            lines.append(f"  predicted RMS waypoint 1-sigma {r.prediction.rms_waypoint_sigma_m:.2f} m")
            lines.append(f"  predicted 1-sigma translation (world x, y, z) {_vec(r.world_sigmas.translation_sigma_m)} m, rotation {_vec(r.world_sigmas.rotation_sigma_deg)} deg"
                         + (f", yaw {r.yaw_sigma_deg:.3f} deg" if r.yaw_sigma_deg is not None else "")
                         + (f", range bias {r.range_bias_sigma_m:.2f} m" if r.range_bias_sigma_m is not None else ""))
            region = r.prediction.region_95
            if region is not None and region["with_region"]:
                gaussian = np.median(np.sqrt(stats.chi2.ppf(0.95, 3)) * r.world_sigmas.waypoint_sigma_m, axis=0)
                lines.append(f"  predicted 95 % region (pipeline on {region['trials']} noisy draws): waypoint half-width (world x, y, z) median "
                             f"{_vec(region['waypoint_half_width_m']['median'])} m, 90th percentile {_vec(region['waypoint_half_width_m']['p90'])} m "
                             f"(Gaussian 95 %: {_vec(gaussian)} m); not Gaussian in {region['non_gaussian_fraction']:.0%} of draws, "
                             f"ambiguous in {region['ambiguous_fraction']:.0%}, weak in {region['weak_fraction']:.0%}"
                             + ("" if region.get("accuracy_not_met_fraction") is None else
                                f", beyond the accuracy required in {region['accuracy_not_met_fraction']:.0%}")
                             + ("" if region.get("outlier_false_alarm_fraction") is None else
                                f"; the robust solve flags {region['outlier_false_alarm_fraction']:.1%} of clean ranges as outliers"))
            info = r.prediction.waypoint_information
            if r.drift is not None:
                lines.append(f"  drift chain: {r.drift.waypoints} waypoint variables, seeded from window {r.drift.seed_window}; "
                             "the predicted sigmas include the INS random walks")
            top = ", ".join(f"#{k} (share {info[k]['information_share']:.0%}, RMS sigma {info[k]['rms_waypoint_sigma_if_dropped_m']:.2f} m if dropped)"
                            for k in r.prediction.most_informative_waypoints[:3])
            if top:
                lines.append(f"  most informative waypoints (row from 0): {top}")
            for reason in () if r.observability is None else r.observability.reasons:
                lines.append(f"  geometry: {reason}")
    if len(plans) > 1:
        ranked = sorted(plans, key=plan_score)
        lines.append("ranking (worst agent's RMS predicted waypoint 1-sigma, best first): "
                     + "; ".join(f"{p.source} {plan_score(p):.2f} m" if np.isfinite(plan_score(p)) else f"{p.source} unobservable" for p in ranked))
    return "\n".join(lines)


def _plan_document(plan: Plan) -> dict:
    from fglocal import __version__

    agents = {name: agent_report(r, plan.trajectories[name].time_s) for name, r in plan.results.items()}
    conventions = dict(CONVENTIONS, predicted="covariance = CRLB sigma^2 (J^T J)^-1 at the assumed transform; residuals are zero by construction")
    return clean({"fglocal_version": __version__, "source": plan.source, "command": "plan", "conventions": conventions, "agents": agents})


def plan_report_json(plans: list[Plan]) -> str:
    """One input: the shape of ``solve``'s report. Several: {"plans": [...], "ranking": [...]}."""
    if len(plans) == 1:
        return json.dumps(_plan_document(plans[0]), indent=2, allow_nan=False)
    ranked = sorted(plans, key=plan_score)
    document = {"plans": [_plan_document(p) for p in plans],
                "ranking": [{"source": p.source, "rms_waypoint_sigma_m": plan_score(p) if np.isfinite(plan_score(p)) else None} for p in ranked]}
    return json.dumps(document, indent=2, allow_nan=False)


def format_proposals(source: str, proposals: dict) -> str:
    """The summary of ``fglocal plan --propose``: per agent the status now, the waypoints and what they resolve."""
    lines = [f"{source}: {len(proposals)} agent(s), the next waypoints to fly"]
    for name, p in proposals.items():
        lines.append(f"agent {name}: now {p.status_now.value}" + (f" ({p.status_now_reason})" if p.status_now_reason else ""))
        mover = "the agent, in its local (INS) frame" if p.frame == "local" else "the reference, in the world frame"
        lines.append(f"  fly {len(p.time_s)} waypoints ({mover}), t [s] and x, y, z [m]:")
        for t, w in zip(p.time_s, p.waypoints_m):
            lines.append(f"    t {t:9.2f}  {_vec(w, '{:.1f}')}")
        lines.append(f"  this {p.resolves}")
        lines.append(f"  ({p.candidates} continuations scored against {p.hypotheses[0]} minima and {p.hypotheses[1]} region samples in {p.seconds:.2f} s)")
    return "\n".join(lines)


def proposal_report_json(proposals: dict) -> dict:
    """The JSON contract: {"agents": {ID: {"status_now", "proposal": {"frame", "waypoints", "predicted": {...}}}}}."""
    return clean({"agents": {name: p.as_dict() for name, p in proposals.items()}})
