"""Scaling of the network solver on a star: one reference, n GPS-denied agents, 20 ranges each.

Also printed: the cost of one linearisation per range for each factor fglocal can use, the joint
LM's cost per iteration from perturbed poses, and the star with GPS / INS position variables.

Prints, for n = 10, 100, 1000 (quick mode: 10, 40, serial), the wall time of each stage (SDP
initialization + each agent's own LM, building the joint graph, the joint LM, the marginals, the
total), the time per agent relative to the smallest n (a ratio near 1 means linear cost) and the
mean normalised estimation error squared of the poses against the truth (6 when the reported
covariances are honest).
This process's SDP compilation is paid in a warm-up; worker processes (rounds of >= 200 agents
when there are several cores) start, import and compile inside the timed SDP stage.
Ranges carry 1 m Gaussian noise.

    python scripts/bench_network.py            # full: 10, 100, 1000 agents, serial then on all cores
    python scripts/bench_network.py --quick    # what the tests run
    python scripts/bench_network.py --region-cost 1000   # only the star without and with region_95

The last table solves the same star without and with the per-agent likelihood-ratio regions
(``NetworkParams.region``), one after the other in the same run.
"""

from __future__ import annotations

import argparse
import os
import time

import gtsam
import numpy as np

from fglocal.core import compiled
from fglocal.core.parallel import available_cores
from fglocal.network.simulation import simulate_network
from fglocal.network.solver import NetworkParams, solve_network

RANGES_PER_AGENT = 20
SIGMA_M = 1.0


def _one(num_agents: int, workers: int, seed: int, region: bool = True) -> dict:
    rng = np.random.default_rng(seed)
    problem, truth = simulate_network(rng, {f"agent{i:04d}": RANGES_PER_AGENT for i in range(num_agents)}, sigma_m=SIGMA_M)
    start = time.perf_counter()
    result = solve_network(problem, NetworkParams(workers=workers) if region else NetworkParams(workers=workers, region=None))
    wall = time.perf_counter() - start
    nees = []  # xi^T C^-1 xi with truth = estimate * Exp(xi): 6 on average when the covariances are honest
    for name, agent in result.agents.items():
        xi = agent.world_T_local.localCoordinates(gtsam.Pose3(gtsam.Rot3(truth[name][0]), truth[name][1]))
        nees.append(float(xi @ np.linalg.solve(agent.covariance, xi)))
    ok = sum(a.status.value == "ok" for a in result.agents.values())
    return {"agents": num_agents, "ok": ok, **{k: result.timings_s.get(k, 0.0) for k in ("sdp_init", "graph", "joint_lm", "marginals", "region")},
            "total": wall, "iterations": result.joint.iterations, "nees": float(np.mean(nees))}


def factor_costs(num_agents: int = 50) -> dict:
    """Seconds per range of one linearisation, for each way fglocal can add a reference range:
    known positions (one vectorised Python factor per agent), a GPS variable with gtsam's C++
    RangeFactorWithTransform3D (what fglocal uses), a GPS variable with fglocal's Python
    point-variable factor (the alternative), and an INS variable (Python point-variable factor)."""
    import fglocal

    rng = np.random.default_rng(5)
    problem, truth = simulate_network(rng, {f"agent{i:04d}": RANGES_PER_AGENT for i in range(num_agents)}, sigma_m=SIGMA_M)
    star = problem.star()
    noise = gtsam.noiseModel.Isotropic.Sigma(1, SIGMA_M)
    out = {}
    for label in ("known positions (batch factor)", "GPS variables, RangeFactorWithTransform3D", "GPS variables, Python factor", "INS variables, Python factor"):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for i, (name, agent) in enumerate(star.items()):
            key = gtsam.symbol("x", i)
            pose = gtsam.Pose3(gtsam.Rot3(truth[name][0]), truth[name][1])
            point_keys = [gtsam.symbol("r", i * RANGES_PER_AGENT + k) for k in range(agent.num_measurements)]
            if label.startswith("GPS variables, Python"):
                values.insert(key, pose)
                for k, point_key in enumerate(point_keys):
                    graph.add(gtsam.PriorFactorPoint3(point_key, agent.ref_position_m[k], gtsam.noiseModel.Isotropic.Sigma(3, 2.0)))
                    values.insert(point_key, agent.ref_position_m[k])
                    graph.add(fglocal.range_factor_with_point_variables(noise, agent.range_m[k], a_pose_key=key, a_point=agent.local_position_m[k], b_point_key=point_key))
            else:
                kwargs = {}
                if label.startswith("GPS"):
                    kwargs = {"gps_sigma_m": 2.0, "reference_point_keys": point_keys}
                elif label.startswith("INS"):
                    kwargs = {"ins_sigma_m": 2.0, "local_point_keys": point_keys}
                fglocal.add_reference_ranges(graph, values, key, agent.with_sigma(SIGMA_M), initial=pose, **kwargs)
        graph.linearize(values)  # warm-up
        best = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            graph.linearize(values)
            best = min(best, time.perf_counter() - start)
        out[label] = best / (num_agents * RANGES_PER_AGENT)
    print(f"one linearisation (best of 3), {num_agents} agents x {RANGES_PER_AGENT} ranges (priors included):")
    for label, seconds in out.items():
        print(f"  {label:<45} {1e6 * seconds:8.2f} us per range")
    return out


def joint_lm_costs(sizes) -> list[tuple[int, int, float]]:
    """The joint LM with work to do: every pose of a star perturbed (0.02 rad, 10 m), then
    fglocal's Python-driven LM; seconds per iteration should grow linearly with the agents."""
    from fglocal.pipeline.integration import add_reference_ranges
    from fglocal.pipeline.lm import optimize_lm

    rows = []
    print("joint LM from perturbed poses (star, 20 ranges per agent):")
    for n in sizes:
        problem, truth = simulate_network(np.random.default_rng(100 + n), {f"agent{i:04d}": RANGES_PER_AGENT for i in range(n)}, sigma_m=SIGMA_M)
        rng = np.random.default_rng(0)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for i, (name, agent) in enumerate(problem.star().items()):
            pose = gtsam.Pose3(gtsam.Rot3(truth[name][0]), truth[name][1]).compose(
                gtsam.Pose3.Expmap(np.r_[rng.normal(scale=0.02, size=3), rng.normal(scale=10.0, size=3)]))
            add_reference_ranges(graph, values, gtsam.symbol("x", i), agent, initial=pose)
        start = time.perf_counter()
        out = optimize_lm(graph, values)
        seconds = time.perf_counter() - start
        rows.append((n, out.iterations, seconds))
        print(f"  {n:>5} agents: {seconds:7.2f} s, {out.iterations:3d} iterations, {1e3 * seconds / max(out.iterations, 1) / n:6.3f} ms per agent-iteration")
    return rows


def noise_table(sizes, workers: int) -> list[dict]:
    """The star with GPS or INS position variables (2 m per axis): graph size and stage times."""
    print(f"position noise modelled (2 m per axis), {workers} worker process(es):")
    print(f"{'agents':>7} {'option':>6} {'variables':>9} {'factors':>8} {'SDP init s':>10} {'joint LM s':>10} {'LM it':>5} {'marginals s':>11} {'total s':>8}")
    rows = []
    for n in sizes:
        problem, _ = simulate_network(np.random.default_rng(100 + n), {f"agent{i:04d}": RANGES_PER_AGENT for i in range(n)}, sigma_m=SIGMA_M)
        for option in ("gps", "ins"):
            start = time.perf_counter()
            result = solve_network(problem.with_position_noise(**{f"{option}_sigma_m": 2.0}), NetworkParams(workers=workers))
            wall = time.perf_counter() - start
            size = result.graph_size
            t = result.timings_s
            print(f"{n:>7} {option:>6} {size['poses'] + size['reference_points'] + size['ins_points']:>9} {size['factors']:>8} "
                  f"{t['sdp_init']:>10.2f} {t['joint_lm']:>10.2f} {result.joint.iterations:>5} {t['marginals']:>11.2f} {wall:>8.2f}")
            rows.append({"agents": n, "option": option, "total": wall, **size})
    return rows


def region_cost(sizes, workers: int) -> list[dict]:
    """The same star solved without and with the per-agent regions (``NetworkParams.region``), one
    after the other in this run: total wall time of each and the regions' own time."""
    print(f"region_95 cost: star, {RANGES_PER_AGENT} ranges per agent, sigma {SIGMA_M} m, {workers} worker process(es) for the SDPs")
    print(f"{'agents':>7} {'no region s':>11} {'region s':>9} {'regions alone s':>15} {'ms/agent':>8} {'ratio':>6}")
    rows = []
    for n in sizes:
        off, on = _one(n, workers, seed=100 + n, region=False), _one(n, workers, seed=100 + n)
        print(f"{n:>7} {off['total']:>11.2f} {on['total']:>9.2f} {on['region']:>15.2f} {1e3 * on['region'] / n:>8.1f} {on['total'] / off['total']:>6.2f}")
        rows.append({"agents": n, "off": off["total"], "on": on["total"], "region": on["region"]})
    return rows


def _table(sizes, workers: int) -> list[dict]:
    rows = [_one(n, workers, seed=100 + n) for n in sizes]
    print(f"star network, {RANGES_PER_AGENT} ranges per agent, sigma {SIGMA_M} m, {workers} worker process(es) for the SDPs")
    print(f"{'agents':>7} {'ok':>5} {'SDP init s':>10} {'graph s':>8} {'joint LM s':>10} {'LM it':>5} {'marginals s':>11} {'total s':>8} "
          f"{'ms/agent':>8} {'ratio':>6} {'graph+LM+marg ms/agent':>22} {'mean NEES':>9}")
    base = rows[0]["total"] / rows[0]["agents"]
    for r in rows:
        per = r["total"] / r["agents"]
        joint = (r["graph"] + r["joint_lm"] + r["marginals"]) / r["agents"]
        print(f"{r['agents']:>7} {r['ok']:>5} {r['sdp_init']:>10.2f} {r['graph']:>8.2f} {r['joint_lm']:>10.2f} {r['iterations']:>5} "
              f"{r['marginals']:>11.2f} {r['total']:>8.2f} {1e3 * per:>8.1f} {per / base:>6.2f} {1e3 * joint:>22.2f} {r['nees']:>9.2f}")
    return rows


def run(quick: bool = True, workers: int | None = None) -> list[dict]:
    """Run the benchmark and print its table(s); returns the rows.

    Quick: 10 and 40 agents, serial. Full: 10, 100, 1000 agents serially (the linearity) and,
    when there are several cores, again on all of them (the parallel initialization).
    """
    _one(3, 1, seed=1)  # warm-up: imports and the SDP compilation of this process, not timed
    if quick:
        rows = _table((10, 40), 1 if workers is None else workers)
        print()
        factor_costs(10)
        print()
        joint_lm_costs((10, 40))
        print()
        noise_table((5,), 1)
        print()
        region_cost((40,), 1)
        return rows
    factor_costs()
    print()
    rows = _table((10, 100, 1000), 1)
    workers = available_cores() if workers is None else workers
    if workers > 1:
        print()
        rows += _table((10, 100, 1000), workers)
    print()
    joint_lm_costs((100, 1000))
    print()
    noise_table((100, 1000), workers)
    print()
    region_cost((1000,), workers)
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, serial (what the tests run)")
    parser.add_argument("--workers", type=int, default=None, help="SDP worker processes (default: all cores; quick: 1)")
    parser.add_argument("--region-cost", type=int, metavar="N", help="only the region_95 cost at N agents (without, then with)")
    args = parser.parse_args()
    compiled.set_mode(os.environ.setdefault("FGLOCAL_COMPILED", "always"))  # time the compiled steady state (fglocal.core.compiled)
    if args.region_cost:
        _one(3, 1, seed=1)  # warm-up, as in run()
        region_cost((args.region_cost,), available_cores() if args.workers is None else args.workers)
    else:
        run(quick=args.quick, workers=args.workers)
