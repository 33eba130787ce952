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

The check of each trial at SNR_DB (:func:`diagnose`, independent of the solver's own branch
search): the joint LM is started from the truth and, for every ``ambiguous`` or ``inconsistent``
agent, from the reported answer with that agent moved to each of its alternatives
(``fglocal.network.solver.joint_cost_from``). An agent is on a **wrong branch** when its reported
pose is away from the one the truth-started LM reaches; then either a lower joint cost is
reachable from those starts (a **solver defect**: the joint LM stopped in a local minimum) or the
wrong branch's cost is as low or lower (the **data allow it**: no solver can know, and the agent
must be reported ambiguous).

    python scripts/bench_swarm.py                      # 40 trials
    python scripts/bench_swarm.py --quick              # 6 trials: what the tests run
    python scripts/bench_swarm.py --no-branch-search   # the joint LM's first answer (the solver before its branch search)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fglocal.core.so3 import geodesic_angle_rad, wrap_angle, yaw_of
from fglocal.network.simulation import simulate_network
from fglocal.network.solver import NetworkParams, joint_cost_from, solve_network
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
#: A reported pose is on another branch than the truth-started joint LM's when their yaws differ by
#: more than this [rad] or their translations by more than WRONG_BRANCH_M [m] (sigma is ~15 m, the
#: minima of one basin coincide to round-off, other branches lie tens to hundreds of metres away).
WRONG_BRANCH_RAD = 1e-3
WRONG_BRANCH_M = 1.0
#: A joint cost is lower than the reported one when it is below it by more than this fraction.
LOWER_COST_REL = 1e-6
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


def _params(branch_search: bool = True) -> NetworkParams:
    return NetworkParams(workers=1, model=MODEL, region=None, branch_search=branch_search)  # the covariances are what is measured


def _other_branch(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> bool:
    return abs(wrap_angle(yaw_of(a[0]) - yaw_of(b[0]))) > WRONG_BRANCH_RAD or float(np.linalg.norm(a[1] - b[1])) > WRONG_BRANCH_M


def diagnose(problem, truth: dict, result, params: NetworkParams) -> dict[str, str]:
    """Per agent: "" (on the truth-started LM's branch), "solver" (on another branch, and a lower
    joint cost is reachable from the truth or from one of a flagged agent's alternatives) or
    "data" (on another branch that fits as well or better than every start reached). Agents not
    localized are left out."""
    reported = {name: (a.world_R_local, np.asarray(a.world_t_local)) for name, a in result.agents.items() if a.world_R_local is not None}
    if not reported or result.joint is None:
        return {}
    cost = result.joint.final_cost
    truth_cost, from_truth = joint_cost_from(problem, {name: truth[name] for name in reported}, params)
    lowest = truth_cost
    for name, agent in result.agents.items():
        if name in reported and agent.status.value in ("ambiguous", "inconsistent"):
            for alt in agent.alternatives:
                lowest = min(lowest, joint_cost_from(problem, {**reported, name: (alt.world_R_local, np.asarray(alt.world_t_local))}, params)[0])
    lower = lowest < cost - LOWER_COST_REL * abs(cost)
    return {name: ("" if not _other_branch(pose, from_truth[name]) else "solver" if lower else "data") for name, pose in reported.items()}


def trial(seed: int, branch_search: bool = True) -> dict:
    """One seeded swarm: the noise-free errors and, at SNR_DB, every agent's NEES by kind and the
    check of its branch (:func:`diagnose`)."""
    clean, truth, kinds = _simulate(seed, 0.0)
    start = time.perf_counter()
    exact = solve_network(clean, _params(branch_search))
    seconds_clean = time.perf_counter() - start
    rot_err = max(geodesic_angle_rad(exact.agents[n].world_R_local, truth[n][0]) for n in truth)
    t_err = max(float(np.linalg.norm(exact.agents[n].world_t_local - truth[n][1])) for n in truth)
    sigma = sigma_at_snr(clean)
    noisy, _, _ = _simulate(seed, sigma)
    start = time.perf_counter()
    result = solve_network(noisy, _params(branch_search))
    seconds = time.perf_counter() - start
    branch = diagnose(noisy, truth, result, _params(branch_search))
    values = []  # (kind, status, NEES, branch check) per agent
    for name, (rot, trans) in truth.items():
        agent = result.agents[name]
        err = np.concatenate([[wrap_angle(yaw_of(agent.world_R_local) - yaw_of(rot))], agent.world_t_local - trans])
        values.append((kinds[name], agent.status.value, nees(err, agent.model_covariance), branch.get(name, "")))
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


def branch_lines(rows: list[dict], rng: np.random.Generator) -> dict:
    """Print the check of the branches (:func:`diagnose`): how many agents sit on another branch than
    the truth-started joint LM's, by cause, and the every-agent mean NEES with and without those
    the data allow (labelled as such: the every-agent figure above keeps them)."""
    wrong = [(r["seed"], k, st, v, cause) for r in rows for k, st, v, cause in r["nees"] if cause]
    causes = {cause: [w for w in wrong if w[4] == cause] for cause in ("solver", "data")}
    print(f" branches (the joint LM started from the truth and from each flagged agent's alternatives): {len(wrong)} agents away from the "
          f"truth-started joint minimum (by > {WRONG_BRANCH_M:g} m or {WRONG_BRANCH_RAD:g} rad)")
    for cause, what in (("solver", "a lower joint cost is reachable (solver defect)"), ("data", "their branch fits as well or better (the data allow it)")):
        found = causes[cause]
        statuses = ", ".join(f"{n} {s}" for s, n in sorted({s: sum(w[2] == s for w in found) for s in {w[2] for w in found}}.items()))
        trials = sorted({w[0] for w in found})
        nees_range = f", NEES {min(w[3] for w in found):.3g}-{max(w[3] for w in found):.3g}" if found else ""
        print(f"  {len(found):4d} where {what}{': ' + statuses if found else ''}{nees_range}{', trials (seeds) ' + ' '.join(map(str, trials)) if trials else ''}")
    per_trial = [[v for _, _, v, cause in r["nees"] if cause != "data"] for r in rows]
    mean, low, high = bootstrap_mean([v for v in per_trial if v], rng)
    count = sum(len(v) for v in per_trial)
    print(f"  every agent but the {len(causes['data'])} the data put on a wrong branch: {count:5d} agents  NEES {mean:9.3f}  [{low:.3f}, {high:.3f}]"
          f"  = {mean / DOF:.3f} x dof (the every-agent mean above is no covariance test for those: no solver can know their branch)")
    return {"solver": len(causes["solver"]), "data": len(causes["data"]), "but data": (mean, low, high), "wrong": wrong}


def run(quick: bool = False, trials: int | None = None, seed: int = 20261222, branch_search: bool = True) -> dict:
    trials = trials if trials is not None else (6 if quick else 40)
    start = time.perf_counter()
    rows = [trial(seed + k, branch_search) for k in range(trials)]
    rng = np.random.default_rng(seed)
    print(f"4-DOF swarm: {sum(KINDS.values())} agents ({', '.join(f'{n} {k}' for k, n in KINDS.items())}), {trials} seeded trials from seed {seed}"
          f"{'' if branch_search else ', the branch search off (NetworkParams(branch_search=False))'}")
    print(f"noise-free: largest rotation error {max(r['rotation_error_rad'] for r in rows):.3g} rad, largest translation error "
          f"{max(r['translation_error_m'] for r in rows):.3g} m, {sum(r['exact_ok'] for r in rows)}/{sum(r['agents'] for r in rows)} ok")
    print(f"at {SNR_DB:g} dB (sigma {np.median([r['sigma_m'] for r in rows]):.3g} m median): {sum(r['ok'] for r in rows)}/"
          f"{sum(r['agents'] for r in rows)} agents ok; mean NEES (chi-square {DOF}: {DOF}), 95 % bootstrap interval over trials")
    summary: dict = {"rows": rows}
    for subset, statuses in SUBSETS.items():
        summary[subset] = {}
        print(f" {subset}:")
        for kind in [*KINDS, "all"]:
            per_trial = [[v for k, st, v, _ in r["nees"] if kind in ("all", k) and (statuses is None or st in statuses)] for r in rows]
            count = sum(len(v) for v in per_trial)
            if not count:
                continue
            mean, low, high = bootstrap_mean([v for v in per_trial if v] , rng)
            summary[subset][kind] = (mean, low, high)
            print(f"  {kind:>6}  {count:5d} agents  NEES {mean:9.3f}  [{low:.3f}, {high:.3f}]  = {mean / DOF:.3f} x dof")
    summary["branches"] = branch_lines(rows, rng)
    for subset in SUBSETS:
        mean = summary[subset]["all"][0] / DOF
        inside = NEES_BAND[0] <= mean <= NEES_BAND[1]
        print(f"target: mean NEES in [{NEES_BAND[0]}, {NEES_BAND[1]}] x dof, {subset}: {'met' if inside else 'NOT met'} ({mean:.3f})")
    mean = summary["branches"]["but data"][0] / DOF
    print(f"target: mean NEES in [{NEES_BAND[0]}, {NEES_BAND[1]}] x dof, every agent but those the data put on a wrong branch: "
          f"{'met' if NEES_BAND[0] <= mean <= NEES_BAND[1] else 'NOT met'} ({mean:.3f}); solver defects: {summary['branches']['solver']}")
    print(f"solve time median {np.median([r['seconds'] for r in rows]):.2f} s per swarm at {SNR_DB:g} dB; {time.perf_counter() - start:.0f} s in all")
    summary["rotation_error_rad"] = max(r["rotation_error_rad"] for r in rows)
    summary["translation_error_m"] = max(r["translation_error_m"] for r in rows)
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="6 trials (what the tests run)")
    parser.add_argument("--trials", type=int, help="number of seeded trials (default 40; 6 with --quick)")
    parser.add_argument("--seed", type=int, default=20261222, help="the first trial's seed")
    parser.add_argument("--no-branch-search", action="store_true", help="keep the joint LM's first answer (NetworkParams(branch_search=False)): the solver before its branch search")
    args = parser.parse_args()
    run(args.quick, args.trials, args.seed, not args.no_branch_search)


if __name__ == "__main__":
    main()
