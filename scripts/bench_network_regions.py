"""Coverage of the network agents' ``region_95`` (fglocal/network/regions.py) on seeded networks.

Three families, each at two noise levels (range sigma 5 and 20 m), ranges per agent or link
drawn uniformly from 10-20 per network:

* star: 3-5 agents, every range to the reference (the exact single-agent region);
* chain: ref - A - B, B linked to A only (A has reference ranges and the links to B);
* mixed: A and B with reference ranges, C linked to both and to the reference by nothing.

For each network the share of the true waypoints (every range row of every localized agent)
inside their region_95 is one sample; the table prints its mean over the networks with a 95 %
bootstrap interval (resampling networks), the same for the agents with links alone, the share
inside the joint marginal's Gaussian 95 % ellipsoid (the region's floor) for comparison, and the
median region time per agent. The worst cell is named at the end. The project's target is 93-97 %
(none below 92 %).

    python scripts/bench_network_regions.py            # 30 networks per cell
    python scripts/bench_network_regions.py --quick    # what the tests run: 4 star and 4 chain networks at 5 m
    python scripts/bench_network_regions.py --model 4dof --networks 10   # another pose model (frames of its kind)
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from fglocal.network.simulation import simulate_network
from fglocal.network.solver import NetworkParams, solve_network

#: Range sigmas of the two noise levels [m].
SIGMAS_M = (5.0, 20.0)
#: Ranges per agent-to-reference or agent-to-agent pair, drawn uniformly in [lo, hi].
RANGES_PER_PAIR = (10, 20)
#: Star sizes drawn uniformly in [lo, hi].
STAR_AGENTS = (3, 5)
#: Networks per cell (full mode, quick mode).
NETWORKS, QUICK_NETWORKS = 30, 4
#: Bootstrap resamples of the networks for the 95 % interval.
BOOTSTRAP = 2000
FAMILIES = ("star", "chain", "mixed")


def network(rng: np.random.Generator, family: str) -> tuple[dict, dict]:
    """(reference_ranges, links) of one network of ``family`` (see the module docstring)."""
    def count() -> int:
        return int(rng.integers(RANGES_PER_PAIR[0], RANGES_PER_PAIR[1] + 1))

    if family == "star":
        return {f"agent{k}": count() for k in range(int(rng.integers(STAR_AGENTS[0], STAR_AGENTS[1] + 1)))}, {}
    if family == "chain":
        return {"A": count()}, {("A", "B"): count()}
    if family == "mixed":
        return {"A": count(), "B": count()}, {("A", "C"): count(), ("B", "C"): count()}
    raise ValueError(f"unknown family {family!r}; one of {', '.join(FAMILIES)}")


def one(seed: int, family: str, sigma_m: float, model: str = "6dof") -> dict | None:
    """One seeded network: per-agent shares of the true waypoints inside region_95 and inside the
    Gaussian floor, and whether each agent has links; None when no agent got a region."""
    rng = np.random.default_rng(seed)
    refs, links = network(rng, family)
    problem, truth = simulate_network(rng, refs, links, sigma_m=sigma_m, model=model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = solve_network(problem, NetworkParams(workers=1, model=model))
    region_share, gauss_share, linked, seconds = [], [], [], []
    for name, agent in result.agents.items():
        if agent.region is None:
            continue
        i = problem.agents.index(name)
        rows = np.array(result.localization[name].rows)
        rot, trans = truth[name]
        true = problem.local_points_of(i, rows) @ rot.T + trans
        d = true - agent.waypoints_world_m
        shapes = agent.region.gaussian_shapes  # flat for the planar model (heights given): its pseudo-inverse
        inverse = np.linalg.inv(shapes) if agent.region.waypoint_dims == 3 else np.linalg.pinv(shapes, rcond=1e-6, hermitian=True)
        floor = np.einsum("ni,nij,nj->n", d, inverse, d) <= 1.0
        region_share.append(float(np.mean(agent.region.contains_waypoints(true))))
        gauss_share.append(float(np.mean(floor)))
        linked.append(not bool(np.all(problem.is_reference_row[rows])))
        seconds.append(agent.timings_s.get("region", 0.0))
    if not region_share:
        return None
    return {"region": np.array(region_share), "gaussian": np.array(gauss_share), "linked": np.array(linked), "seconds": np.array(seconds)}


def interval(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean of ``values`` (one per network)."""
    if len(values) < 2:
        return float("nan"), float("nan")
    means = rng.choice(values, size=(BOOTSTRAP, len(values)), replace=True).mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def cell(family: str, sigma_m: float, count: int, seed0: int = 0, model: str = "6dof") -> dict:
    """The coverage figures of one family at one sigma over ``count`` seeded networks."""
    runs = [r for r in (one(seed0 + s, family, sigma_m, model) for s in range(count)) if r is not None]
    boot = np.random.default_rng(99)
    per_net = np.array([r["region"].mean() for r in runs])
    gauss = np.array([r["gaussian"].mean() for r in runs])
    linked = np.array([r["region"][r["linked"]].mean() for r in runs if r["linked"].any()])
    seconds = np.concatenate([r["seconds"] for r in runs])
    return {"family": family, "sigma_m": sigma_m, "networks": len(runs), "agents": int(sum(len(r["region"]) for r in runs)),
            "coverage": float(per_net.mean()), "ci": interval(per_net, boot),
            "linked": float(linked.mean()) if len(linked) else None, "linked_ci": interval(linked, boot) if len(linked) else None,
            "gaussian": float(gauss.mean()), "region_ms": 1e3 * float(np.median(seconds))}


def run(quick: bool = True, model: str = "6dof", networks: int | None = None) -> list[dict]:
    """Every cell (quick: star and chain at the lower sigma, 4 networks each); prints the table and the worst cell."""
    cells = [(f, SIGMAS_M[0]) for f in ("star", "chain")] if quick else [(f, s) for f in FAMILIES for s in SIGMAS_M]
    count = networks if networks is not None else (QUICK_NETWORKS if quick else NETWORKS)
    print(f"coverage of the true waypoints by region_95, model {model}, {count} seeded networks per cell, 95 % bootstrap interval over networks")
    print(f"{'family':>7} {'sigma m':>7} {'nets':>5} {'agents':>6} {'region %':>9} {'95 % interval':>15} "
          f"{'linked %':>9} {'95 % interval':>15} {'Gaussian %':>10} {'ms/agent':>8}")
    rows = []
    start = time.perf_counter()
    for family, sigma in cells:
        r = cell(family, sigma, count, model=model)
        rows.append(r)
        linked = "" if r["linked"] is None else f"{100 * r['linked']:9.1f} {100 * r['linked_ci'][0]:7.1f}-{100 * r['linked_ci'][1]:5.1f}"
        print(f"{family:>7} {sigma:7.1f} {r['networks']:5d} {r['agents']:6d} {100 * r['coverage']:9.1f} "
              f"{100 * r['ci'][0]:9.1f}-{100 * r['ci'][1]:5.1f} {linked:>25} {100 * r['gaussian']:10.1f} {r['region_ms']:8.1f}", flush=True)
    worst = min(rows, key=lambda r: r["coverage"])
    print(f"worst cell: {worst['family']} at sigma {worst['sigma_m']:g} m, {100 * worst['coverage']:.1f} % "
          f"({100 * worst['ci'][0]:.1f}-{100 * worst['ci'][1]:.1f}); {time.perf_counter() - start:.0f} s")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 star and 4 chain networks at 5 m (what the tests run)")
    parser.add_argument("--model", default="6dof", choices=("6dof", "4dof", "planar"), help="every agent's pose model (default 6dof)")
    parser.add_argument("--networks", type=int, help=f"networks per cell (default {NETWORKS}; {QUICK_NETWORKS} with --quick)")
    args = parser.parse_args()
    run(quick=args.quick, model=args.model, networks=args.networks)


if __name__ == "__main__":
    main()
