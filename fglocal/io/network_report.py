"""The JSON report and summary of a network: the same per-agent objects as the single-agent
report (:func:`fglocal.io.report.agent_report`, so other tools keep working), plus a ``network``
object per agent and one for the whole network."""

from __future__ import annotations

from fglocal.io.report import CONVENTIONS, agent_report, clean, format_summary
from fglocal.network.problem import NetworkProblem
from fglocal.network.solver import NetworkResult

NETWORK_CONVENTIONS = {
    **CONVENTIONS,
    "network": "agents[name].network: round (0 = from the reference alone, null = never localized), via (whose positions "
               "its initialization used), range counts; covariances are marginals of the joint graph and include "
               "GPS / INS position error when those are modelled (network.position_noise); region_95 is the joint graph's "
               "likelihood-ratio region (exact single-agent region for an agent ranging only to the reference, the joint "
               "profile for a linked one; null with position noise modelled or --no-region)",
}


def network_report_dict(result: NetworkResult, problem: NetworkProblem) -> dict:
    """The JSON-ready report of a network solve."""
    from fglocal import __version__

    agents = {}
    for name, agent in result.agents.items():
        where = result.localization[name]
        time_s = None if problem.time_s is None or not where.rows else problem.time_s[list(where.rows)]
        out = agent_report(agent, time_s)
        out["network"] = {"round": where.round, "via": list(where.via), "num_reference_ranges": where.num_reference_ranges,
                          "num_link_ranges": where.num_link_ranges, "num_ranges_used": where.num_ranges_used}
        agents[name] = out
    joint = result.joint
    network = {
        "reference": result.reference, "num_agents": len(result.agents), "num_ranges": problem.num_ranges,
        "num_localized": sum(agent.world_R_local is not None for agent in result.agents.values()),
        "rounds": result.rounds, "sigma_m": result.sigma_m, "sigma_estimated": result.sigma_estimated,
        "position_noise": {"gps": bool((problem.a_sigma_m[problem.is_reference_row] > 0).any()),
                           "ins": bool((problem.a_sigma_m[~problem.is_reference_row] > 0).any() or (problem.b_sigma_m > 0).any())},
        "joint_refinement": None if joint is None else {
            "method": joint.method, "iterations": joint.iterations, "initial_cost": joint.initial_cost,
            "final_cost": joint.final_cost, "converged": joint.converged, "stop_reason": joint.stop_reason},
        "graph_size": dict(result.graph_size), "timings_s": dict(result.timings_s), "warnings": list(result.warnings),
    }
    return clean({"fglocal_version": __version__, "source": result.source, "conventions": NETWORK_CONVENTIONS,
                   "network": network, "agents": agents})


def format_network_summary(result: NetworkResult) -> str:
    """A header for the network, the per-agent summary, and how each agent was reached."""
    localized = [n for n, agent in result.agents.items() if agent.world_R_local is not None]
    lines = [f"reference {result.reference!r}: {len(result.agents)} agent(s), {len(localized)} localized in {result.rounds} round(s)"
             + ("" if result.joint is None else f"; joint LM {result.joint.iterations} iterations")]
    lines.append(format_summary(result.star_result()))
    for name, where in result.localization.items():
        if where.round:
            lines.append(f"agent {name}: localized in round {where.round} via {', '.join(where.via)} "
                         f"({where.num_reference_ranges} ranges to the reference, {where.num_link_ranges} to other agents)")
    for warning in result.warnings:
        lines.append(f"warning: {warning}")
    return "\n".join(lines)
