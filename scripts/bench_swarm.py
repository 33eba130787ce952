"""A gravity-aligned (4-DOF) swarm as one network: exact recovery without noise, and the NEES of
the joint covariances at 40 dB.

The swarm: one reference on a smooth path and 20 agents with gravity-aligned frames (a uniform yaw
each, p_world = Rz(psi) l + T), of three kinds:

* ``star``: 4 agents with RANGES_TO_REFERENCE ranges to the reference and no links;
* ``mixed``: 4 agents with ranges to the reference and links;
* ``linked``: 12 agents with links only, each to LINKS_PER_AGENT earlier agents (RANGES_PER_LINK
  ranges each), so that every one is reached round by round.

Per trial (seed = base seed + trial) the same geometry is solved twice: noise-free (the exact-
recovery error: the largest rotation error [rad] and translation error [m] over the agents), and
with Gaussian range noise at SNR_DB (sigma = mean true range / 10^(SNR_DB / 20), given to the
solver). NEES per agent: e^T C^-1 e with e = [yaw error, T error] in the 4-DOF model's parameters
and C the joint marginal of those parameters (``AgentResult.model_covariance``): chi-square with 4
degrees of freedom when the covariance is honest, mean 4. Printed: the mean NEES per kind and
over all agents, each with a 95 % bootstrap interval over trials (agents of one trial share the
geometry and the noise of their links, so trials are the independent units).

    python scripts/bench_swarm.py            # 40 trials
    python scripts/bench_swarm.py --quick    # 6 trials: what the tests run
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fglocal.core.so3 import geodesic_angle_rad, wrap_angle, yaw_of
from fglocal.network.simulation import simulate_network
from fglocal.network.solver import NetworkParams, solve_network
from fglocal.simulation.crlb import nees

MODEL = "4dof"
DOF = 4
SNR_DB = 40.0
KINDS = {"star": 4, "mixed": 4, "linked": 12}
RANGES_TO_REFERENCE = 20
LINKS_PER_AGENT = 2
RANGES_PER_LINK = 12
#: The target band of the mean NEES over the trials, in units of dof (the issue's).
NEES_BAND = (0.7, 1.5)
BOOTSTRAP_RESAMPLES = 2000
#: The agents each NEES line pools, by status: every agent; those with one solution (``ok`` or
#: ``weak``: an ``ambiguous`` agent's covariance is that of the branch it reports, an
#: ``inconsistent`` one's fit is rejected, both said in the report); ``ok`` only.
SUBSETS = {"every agent": None, "one solution (ok, weak)": ("ok", "weak"), "ok": ("ok",)}


def swarm(seed: int) -> tuple[dict, dict, dict]:
    """(reference ranges per agent, links {(a, b): count}, kind per agent) of one seeded swarm."""
    rng = np.random.default_rng(seed)
    names = [f"u{i:02d}" for i in range(sum(KINDS.values()))]
    kinds = {name: kind for name, kind in zip(names, [k for k, n in KINDS.items() for _ in range(n)])}
    reference = {name: RANGES_TO_REFERENCE for name in names if kinds[name] != "linked"}
    links: dict = {}
    for i, name in enumerate(names):
        if kinds[name] == "star":
            continue
        earlier = [n for n in names[:i] if kinds[n] != "star"] or [n for n in names[:i] if kinds[n] == "mixed"]
        if not earlier:
            continue
        for other in rng.choice(earlier, size=min(LINKS_PER_AGENT, len(earlier)), replace=False):
            links[(str(other), name)] = RANGES_PER_LINK
    return reference, links, kinds


def _simulate(seed: int, sigma_m: float):
    reference, links, kinds = swarm(seed)
    problem, truth = simulate_network(np.random.default_rng(seed), reference, links, sigma_m=sigma_m, model=MODEL)
    return problem, truth, kinds


def sigma_at_snr(problem) -> float:
    """sigma [m] at SNR_DB for the swarm's noise-free ranges (the noise is drawn last, so the seed fixes the geometry)."""
    return float(np.mean(problem.range_m)) / 10.0 ** (SNR_DB / 20.0)


def _params() -> NetworkParams:
    return NetworkParams(workers=1, model=MODEL, region=None)  # the covariances are what is measured


def trial(seed: int) -> dict:
    """One seeded swarm: the noise-free errors and, at SNR_DB, every agent's NEES by kind."""
    clean, truth, kinds = _simulate(seed, 0.0)
    start = time.perf_counter()
    exact = solve_network(clean, _params())
    seconds_clean = time.perf_counter() - start
    rot_err = max(geodesic_angle_rad(exact.agents[n].world_R_local, truth[n][0]) for n in truth)
    t_err = max(float(np.linalg.norm(exact.agents[n].world_t_local - truth[n][1])) for n in truth)
    sigma = sigma_at_snr(clean)
    noisy, _, _ = _simulate(seed, sigma)
    start = time.perf_counter()
    result = solve_network(noisy, _params())
    seconds = time.perf_counter() - start
    values = []  # (kind, status, NEES) per agent
    for name, (rot, trans) in truth.items():
        agent = result.agents[name]
        err = np.concatenate([[wrap_angle(yaw_of(agent.world_R_local) - yaw_of(rot))], agent.world_t_local - trans])
        values.append((kinds[name], agent.status.value, nees(err, agent.model_covariance)))
    statuses = [a.status.value for a in result.agents.values()]
    return {"seed": seed, "rotation_error_rad": rot_err, "translation_error_m": t_err, "sigma_m": sigma, "nees": values,
            "ok": statuses.count("ok"), "agents": len(statuses), "seconds_clean": seconds_clean, "seconds": seconds,
            "exact_ok": sum(a.status.value == "ok" for a in exact.agents.values())}


def bootstrap_mean(per_trial: list[list[float]], rng: np.random.Generator) -> tuple[float, float, float]:
    """The pooled mean of the values and its 95 % bootstrap interval, resampling trials."""
    sums = np.array([np.sum(v) for v in per_trial])
    counts = np.array([len(v) for v in per_trial])
    picks = rng.integers(0, len(per_trial), size=(BOOTSTRAP_RESAMPLES, len(per_trial)))
    means = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    return float(sums.sum() / counts.sum()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def run(quick: bool = False, trials: int | None = None, seed: int = 20261222) -> dict:
    trials = trials if trials is not None else (6 if quick else 40)
    start = time.perf_counter()
    rows = [trial(seed + k) for k in range(trials)]
    rng = np.random.default_rng(seed)
    print(f"4-DOF swarm: {sum(KINDS.values())} agents ({', '.join(f'{n} {k}' for k, n in KINDS.items())}), {trials} seeded trials from seed {seed}")
    print(f"noise-free: largest rotation error {max(r['rotation_error_rad'] for r in rows):.3g} rad, largest translation error "
          f"{max(r['translation_error_m'] for r in rows):.3g} m, {sum(r['exact_ok'] for r in rows)}/{sum(r['agents'] for r in rows)} ok")
    print(f"at {SNR_DB:g} dB (sigma {np.median([r['sigma_m'] for r in rows]):.3g} m median): {sum(r['ok'] for r in rows)}/"
          f"{sum(r['agents'] for r in rows)} agents ok; mean NEES (chi-square {DOF}: {DOF}), 95 % bootstrap interval over trials")
    summary: dict = {"rows": rows}
    for subset, statuses in SUBSETS.items():
        summary[subset] = {}
        print(f" {subset}:")
        for kind in [*KINDS, "all"]:
            per_trial = [[v for k, st, v in r["nees"] if kind in ("all", k) and (statuses is None or st in statuses)] for r in rows]
            count = sum(len(v) for v in per_trial)
            if not count:
                continue
            mean, low, high = bootstrap_mean([v for v in per_trial if v] , rng)
            summary[subset][kind] = (mean, low, high)
            print(f"  {kind:>6}  {count:5d} agents  NEES {mean:9.3f}  [{low:.3f}, {high:.3f}]  = {mean / DOF:.3f} x dof")
    for subset in SUBSETS:
        mean = summary[subset]["all"][0] / DOF
        inside = NEES_BAND[0] <= mean <= NEES_BAND[1]
        print(f"target: mean NEES in [{NEES_BAND[0]}, {NEES_BAND[1]}] x dof, {subset}: {'met' if inside else 'NOT met'} ({mean:.3f})")
    print(f"solve time median {np.median([r['seconds'] for r in rows]):.2f} s per swarm at {SNR_DB:g} dB; {time.perf_counter() - start:.0f} s in all")
    summary["rotation_error_rad"] = max(r["rotation_error_rad"] for r in rows)
    summary["translation_error_m"] = max(r["translation_error_m"] for r in rows)
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="6 trials (what the tests run)")
    parser.add_argument("--trials", type=int, help="number of seeded trials (default 40; 6 with --quick)")
    parser.add_argument("--seed", type=int, default=20261222, help="the first trial's seed")
    args = parser.parse_args()
    run(args.quick, args.trials, args.seed)


if __name__ == "__main__":
    main()
