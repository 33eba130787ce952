"""Benchmark of fglocal's pipeline stages and of three ways to write the range factor.

Run:  python scripts/bench_pipeline.py [--quick] [--repeats R] [--problems P] [--seed S]

Table 0, "speed" (issue 14): seeded random problems as scripts/bench_global.py (smooth random
paths 100-2000 m across, agents 500-1500 m apart, uniform random frames, sigma known) per
(N, SNR) cell, each solved three ways in this one process:
    paper    the paper's pipeline: cvxpy + Clarabel SDP (compiled once), Procrustes, one gtsam LM
             (``sdp_initialize`` + ``refine_lm``; no marginals, no search);
    before   ``solve_agent`` with the settings of before issue 14 (:data:`BEFORE`: cvxpy SDP,
             every start screened to 1e-10 in the model's own coordinates, the best four polished;
             no region, which did not exist);
    after    the default ``solve_agent``, its 95 % regions included.
    Printed: median wall time per cell [ms] and the ratios after/paper and before/paper, then
    the medians over every problem per stage (before and after).

Nothing here asserts on time; it prints figures (and ``run()`` returns them as a dict).
All times are wall-clock medians (``time.perf_counter``) on whatever else the machine is doing,
so read ratios rather than absolute numbers, and re-run before trusting a small difference.

Problems (seeded, see :func:`make_problem`): for each N, P random agents. The reference and the
agent each fly a smooth random 3D trajectory (a few random sinusoids per axis plus a drift,
100-2000 m across horizontally, 10-50 % of that vertically), the agent's trajectory centre is
500-1500 m from the reference's, both sit at UTM-sized world coordinates, the agent's
``world_T_local`` has a uniform random rotation, and ranges carry Gaussian noise
(sigma = 1 m, passed to the solver as known).

Tables 1a and 1b, "pipeline stages" (per N, medians over P problems x R repeats): 1a for the
paper's pipeline (one SDP rounding + LM, ``SearchSettings(enabled=False)``), 1b for fglocal's
default (the same SDP, then the multi-hypothesis search and gtsam polish of its best minima):
    compile      ``CompiledSdp(SdpSettings()).compile_s`` of a *fresh* process-level compile:
                 the ``compiled_sdp`` cache is cleared, then ``sdp_initialize`` builds a new
                 ``CompiledSdp`` (building the cvxpy problem and canonicalising it once).
    1st solve    the first Clarabel solve on that fresh instance (cvxpy may still do part of its
                 set-up here, so it is shown apart from the steady-state solve).
    SDP solve    steady-state solve (``timings_s["sdp_solve"]`` of ``solve_agent``; cache warm).
    Procrustes   rank-1 rounding + projection onto SO(3) (``timings_s["procrustes"]``).
    search       multi-hypothesis start generation + vectorised screening (``timings_s["hypotheses"]``,
                 0 for the paper's pipeline).
    LM           gtsam Levenberg-Marquardt refinement (``timings_s["refine"]``; the solver's graph,
                 i.e. one batch factor; in 1b the sum over the polished minima).
    marginals    ``gtsam.Marginals`` covariance (``timings_s["marginals"]``).
    total        ``timings_s["total"]`` of ``solve_agent(problem, SolveParams(init="sdp"))``,
                 which also includes residuals, Fisher information and world sigmas.
    LM it        median LM iterations.
    rot/trans err  median error of the final estimate against the true transform: a sanity check
                 that the problems are solved, not an accuracy study (with N = 7 and short
                 trajectories some geometries are weak, with rotation sigmas of tens of degrees).
    >truth       how many problems ended with a cost above the cost at the true transform, i.e.
                 LM converged from the SDP value to a local, not the global, minimum.
    A separate "cold" line gives the first compile + solve of the process (cvxpy not imported
    yet, as fglocal imports it lazily): ``CompiledSdp.compile_s`` (its timer starts after
    ``import cvxpy``) and the compile time ``sdp_initialize`` reports (the same figure on the
    call that compiled, 0 on cache hits), with the first solve and the call's wall time, which
    also includes the import of cvxpy.

Table 2, "factor variants" (same problems, same initial value = the SDP estimate, centred
coordinates for all: each frame's centroid subtracted, as ``AgentGraph`` does; the same LM
parameters as ``refine_lm``, run to convergence):
    (a) per-range   N ``fglocal.range_factor`` CustomFactors on one Pose3 (the baseline);
    (b) batch       one ``fglocal.batch_range_factor`` CustomFactor (vectorised; what the solver uses);
    (c) C++ eq      N ``gtsam.RangeFactorWithTransform3D(pose, point_k, range, noise,
                    body_T_sensor=Pose3(I, local_k))``; each reference position is a Point3
                    variable pinned by ``gtsam.NonlinearEqualityPoint3`` (hard constraint);
    (c') C++ prior  the same with a tight ``PriorFactorPoint3`` (sigma 1e-6 m) instead.
    Columns: LM = median time of constructing the optimizer + ``optimize()``; iters = LM
    iterations, median (min-max) over problems; linearize / error = median time of one
    ``graph.linearize(values)`` / ``graph.error(values)`` at the initial value (isolates factor
    evaluation from the linear solve); xLM and xlin = speed-up against (a) (>1 = faster);
    cost = sum over the P problems of the final range cost 0.5*sum(((|R l + T - x| - d)/sigma)^2),
    evaluated by one common numpy function on each variant's final pose (so the pin factors of
    (c)/(c') do not enter); max rel = the largest per-problem |cost - cost_a| / cost_a. The
    variants agree when the cost column is the same and max rel is ~1e-12 or below.
    (c) and (c') also carry N Point3 variables, so their LM time includes eliminating 3N extra
    unknowns: compare the linearize column for the pure factor cost.

Table 3, "screening" (issue 10): the same starts (the 6-DOF model's ~70 multi-hypothesis starts)
on the same problems, at the benchmark's sigma and at SNR 20 dB (sigma = mean range / 10), two
ways to find the minima:
    numpy     the pipeline's search: one vectorised numpy LM over every start at once, distinct
              minima clustered, the best ``polish`` (4) refined by gtsam LM;
    gtsam     gtsam LM on the batch factor from every start, one after another, then clustered.
    Columns: median time per problem [ms] of each and their ratio; "best" = problems where the
    method reaches the lowest cost either found (within 1e-9 relative); minima = median number of
    distinct minima found.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import platform
import statistics
import sys
import time

import gtsam
import numpy as np

import fglocal
from fglocal import RangeProblem, SdpSettings, SolveParams, solve_agent
from fglocal.core import compiled
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.initialization import sdp as initialization
from fglocal.initialization.sdp import sdp_initialize
from fglocal.pipeline.lm import RefineSettings, lm_params
from fglocal.pipeline.refine import AgentGraph
from fglocal.pipeline.search import SearchSettings

FULL_SIZES = (7, 10, 30, 100)
SPEED_SIZES, SPEED_SNRS = (7, 10, 30, 100), (10.0, 20.0, 30.0, 40.0, 60.0)
QUICK_SPEED_SIZES, QUICK_SPEED_SNRS = (7, 12), (20.0, 60.0)
#: The default pipeline as it was before issue 14 (the stages it had, with their settings).
BEFORE = SolveParams(sdp=SdpSettings(solver="cvxpy"), region=None,
                     search=SearchSettings(adaptive=False, pivoted=False, nielsen_damping=False, screen_rel_tol=1e-10, basin_rotation_rad=1e-3,
                                           basin_translation_rel=1e-3, polish_margin=None, polish_engine="gtsam"))
SPEED_STAGES = ("sdp_solve", "initialization", "hypotheses", "refine", "marginals", "region", "total")
QUICK_SIZES = (7, 10)
SIGMA_M = 1.0
#: A UTM-like world origin, so that the centring in the solver is exercised.
WORLD_ORIGIN_M = np.array([500_000.0, 6_100_000.0, 100.0])
PRIOR_SIGMA_M = 1e-6
VARIANTS = ("a", "b", "c", "c'")
VARIANT_NAMES = {
    "a": "(a) per-range CustomFactor",
    "b": "(b) batch CustomFactor",
    "c": "(c) C++ RangeFactorWithTransform3D + NonlinearEquality",
    "c'": "(c') C++ RangeFactorWithTransform3D + tight prior",
}


# ----------------------------------------------------------------------------------------------
# Problems
# ----------------------------------------------------------------------------------------------

def _smooth_trajectory(rng: np.random.Generator, t: np.ndarray, extent_m: float) -> np.ndarray:
    """(len(t), 3) smooth curve: 3 random sinusoids per axis plus a drift, horizontally
    ``extent_m`` across (bounding box), vertically 10-50 % of that; centred on 0."""
    curve = np.zeros((len(t), 3))
    for axis in range(3):
        curve[:, axis] = rng.normal() * t
        for _ in range(3):
            freq = rng.uniform(0.2, 1.5)
            curve[:, axis] += rng.normal() * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi))
    curve -= curve.mean(axis=0)
    horizontal = max(np.ptp(curve[:, 0]), np.ptp(curve[:, 1]), 1e-12)
    curve[:, :2] *= extent_m / horizontal
    curve[:, 2] *= rng.uniform(0.1, 0.5) * extent_m / max(np.ptp(curve[:, 2]), 1e-12)
    return curve


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)  # a normalised Gaussian 4-vector is a uniform unit quaternion
    q /= np.linalg.norm(q)
    return gtsam.Rot3.Quaternion(*q).matrix()


def make_problem(n: int, rng: np.random.Generator, sigma_m: float = SIGMA_M) -> tuple[RangeProblem, np.ndarray, np.ndarray]:
    """A random agent with ``n`` ranges; returns (problem, true world_R_local, true world_t_local)."""
    t = np.linspace(0.0, 1.0, n)
    ref = WORLD_ORIGIN_M + _smooth_trajectory(rng, t, rng.uniform(100.0, 2000.0))
    direction = rng.normal(size=3)
    direction[2] *= 0.2  # mostly horizontal separation
    direction /= np.linalg.norm(direction)
    agent_world = WORLD_ORIGIN_M + direction * rng.uniform(500.0, 1500.0) + _smooth_trajectory(rng, t, rng.uniform(100.0, 2000.0))
    rot = _random_rotation(rng)
    trans = agent_world[0] + rng.normal(scale=50.0, size=3)  # INS frame origin near the start
    local = (agent_world - trans) @ rot  # rows: R^T (p_world - T)
    ranges = np.linalg.norm(agent_world - ref, axis=1) + rng.normal(scale=sigma_m, size=n)
    return RangeProblem(ref, local, ranges, sigma_m=sigma_m, agent=f"n{n}"), rot, trans


def range_cost(problem: RangeProblem, world_R_local: np.ndarray, world_t_local: np.ndarray) -> float:
    """0.5 * sum(((|R l + T - x| - d) / sigma)^2), computed in centred coordinates."""
    wc, lc = problem.ref_position_m.mean(axis=0), problem.local_position_m.mean(axis=0)
    t_c = world_R_local @ lc + world_t_local - wc
    diff = (problem.local_position_m - lc) @ world_R_local.T + t_c - (problem.ref_position_m - wc)
    res = (np.linalg.norm(diff, axis=1) - problem.range_m) / problem.sigma_m
    return 0.5 * float(res @ res)


# ----------------------------------------------------------------------------------------------
# Timing helpers
# ----------------------------------------------------------------------------------------------

def _median(values) -> float:
    values = list(values)
    return float(statistics.median(values)) if values else float("nan")


def _per_call_s(fn, target_s: float = 0.01, batches: int = 5) -> float:
    """Median per-call time of ``fn()`` over ``batches`` batches of ~``target_s`` each."""
    start = time.perf_counter()
    fn()
    one = max(time.perf_counter() - start, 1e-7)
    calls = max(1, int(target_s / one))
    samples = []
    for _ in range(batches):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls)
    return _median(samples)


def _default_lm_params() -> gtsam.LevenbergMarquardtParams:
    """The parameters ``refine_lm`` uses."""
    return lm_params(RefineSettings())


# ----------------------------------------------------------------------------------------------
# Stage timings
# ----------------------------------------------------------------------------------------------

def cold_compile(problem: RangeProblem) -> dict:
    """The first compile and solve of this process: clear the cache, run ``sdp_initialize``.

    Reports ``CompiledSdp.compile_s`` (its timer starts after ``import cvxpy``), the compile
    time ``sdp_initialize`` itself reports (``SdpDiagnostics.compile_s``, the same figure), the
    first solve, and the wall time of the whole call (which includes a first ``import cvxpy``).
    """
    cvxpy_was_imported = "cvxpy" in sys.modules
    initialization.compiled_sdp.cache_clear()
    start = time.perf_counter()
    initial = sdp_initialize(problem, SdpSettings())
    wall = time.perf_counter() - start
    return {"compile_s": initialization.compiled_sdp(SdpSettings()).compile_s, "diagnostics_compile_s": initial.sdp.compile_s,
            "first_solve_s": initial.sdp.solve_s, "wall_s": wall, "cvxpy_already_imported": cvxpy_was_imported}


def time_stages(problems, truths, repeats: int, params: SolveParams) -> dict:
    """Fresh compile + first solve, then steady-state ``solve_agent`` stage timings."""
    compile_s, first_solve_s = [], []
    for r in range(repeats):
        problem = problems[r % len(problems)]
        initialization.compiled_sdp.cache_clear()  # a fresh process-level compile
        initial = sdp_initialize(problem, SdpSettings())
        compile_s.append(initialization.compiled_sdp(SdpSettings()).compile_s)
        first_solve_s.append(initial.sdp.solve_s)
    solve_agent(problems[0], params)  # warm-up, discarded
    stages = {k: [] for k in ("sdp_solve", "procrustes", "hypotheses", "refine", "marginals", "total")}
    rot_err, trans_err, statuses, iters, above_truth = [], [], {}, [], 0
    for r in range(repeats):
        for problem, (rot, trans) in zip(problems, truths):
            result = solve_agent(problem, params)
            statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
            for key in stages:
                if key in result.timings_s:
                    stages[key].append(result.timings_s[key])
            if result.world_R_local is not None and r == 0:
                # a final cost above the cost at the true transform: LM ended in a local minimum
                above_truth += result.cost > range_cost(problem, rot, trans) * (1 + 1e-9)
                rot_err.append(np.degrees(geodesic_angle_rad(rot, result.world_R_local)))
                trans_err.append(float(np.linalg.norm(result.world_t_local - trans)))
                iters.append(result.refinement.iterations)
    out = {"sdp_compile": _median(compile_s), "sdp_first_solve": _median(first_solve_s)}
    out.update({k: _median(v) if v else 0.0 for k, v in stages.items()})
    out.update({"rot_err_deg": _median(rot_err), "trans_err_m": _median(trans_err), "lm_iterations": _median(iters),
                "above_truth_cost": int(above_truth), "problems": len(problems), "statuses": statuses, "samples": len(stages["total"])})
    return out


# ----------------------------------------------------------------------------------------------
# Factor variants
# ----------------------------------------------------------------------------------------------

def _paper_pipeline(problem: RangeProblem, settings: SdpSettings) -> None:
    from fglocal.pipeline.refine import refine_lm

    refine_lm(problem, sdp_initialize(problem, settings))


def time_speed(sizes, snrs, problems: int, seed: int) -> dict:
    """Table 0: paper / before / after on the same problems, per (N, SNR) cell."""
    import warnings

    cvxpy = SdpSettings(solver="cvxpy")
    cells, per_stage = {}, {"before": {k: [] for k in SPEED_STAGES}, "after": {k: [] for k in SPEED_STAGES}}
    warm = speed_problem(np.random.default_rng(seed), 10, 30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _paper_pipeline(warm, cvxpy)
        solve_agent(warm, BEFORE)
        solve_agent(warm)
        for n in sizes:
            for snr in snrs:
                rng = np.random.default_rng([seed, n, int(snr)])
                times = {"paper": [], "before": [], "after": []}
                for _ in range(problems):
                    problem = speed_problem(rng, n, snr)
                    t0 = time.perf_counter()
                    _paper_pipeline(problem, cvxpy)
                    times["paper"].append(time.perf_counter() - t0)
                    for name, params in (("before", BEFORE), ("after", SolveParams())):
                        t0 = time.perf_counter()
                        result = solve_agent(problem, params)
                        times[name].append(time.perf_counter() - t0)
                        for k in SPEED_STAGES:
                            per_stage[name][k].append(result.timings_s.get(k, 0.0))
                cells[(n, snr)] = {k: _median(v) for k, v in times.items()}
    return {"cells": cells, "stages": {name: {k: _median(v) for k, v in d.items()} for name, d in per_stage.items()}}


def speed_problem(rng: np.random.Generator, n: int, snr_db: float) -> RangeProblem:
    """A bench_global problem: random paths, random frame, sigma from the SNR (given to the solver)."""
    from fglocal.network.simulation import random_pair

    ref, local, rot, trans = random_pair(rng, n)
    true_range = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    sigma = float(np.mean(true_range)) / 10 ** (snr_db / 20.0)
    return RangeProblem(ref, local, np.abs(true_range + sigma * rng.normal(size=n)), sigma_m=sigma)


def print_speed(speed: dict) -> None:
    print("\nTable 0. Speed: median wall time per problem [ms], the same problems solved three ways in this process")
    print(f"{'N':>4} {'SNR':>4} | {'paper':>7} {'before':>7} {'after':>7} | {'before/paper':>12} {'after/paper':>11}")
    ratios = []
    for (n, snr), c in speed["cells"].items():
        ratios.append(c["after"] / c["paper"])
        print(f"{n:4d} {snr:4.0f} | {1e3 * c['paper']:7.1f} {1e3 * c['before']:7.1f} {1e3 * c['after']:7.1f} | "
              f"{c['before'] / c['paper']:12.2f} {c['after'] / c['paper']:11.2f}")
    print(f"after/paper over the cells: median {np.median(ratios):.2f}, worst {max(ratios):.2f} (target <= 0.5)")
    print("per stage, median over every problem [ms]: " + ", ".join(
        f"{k} {1e3 * speed['stages']['before'][k]:.2f} -> {1e3 * speed['stages']['after'][k]:.2f}" for k in SPEED_STAGES))


def build_variant(variant: str, problem: RangeProblem, agent_graph: AgentGraph, centred_initial: gtsam.Pose3):
    """(graph, initial values, pose key) of one variant, in the centred coordinates of ``agent_graph``."""
    key = agent_graph.key
    ref = problem.ref_position_m - agent_graph.frame.world_centre_m
    local = problem.local_position_m - agent_graph.frame.local_centre_m
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    values.insert(key, centred_initial)
    if variant == "a":
        for k in range(problem.num_measurements):
            graph.add(fglocal.range_factor(key, ref[k], local[k], problem.range_m[k], gtsam.noiseModel.Isotropic.Sigma(1, problem.sigma_m[k])))
    elif variant == "b":
        graph.add(fglocal.batch_range_factor(key, ref, local, problem.range_m, problem.sigma_m))
    else:
        prior_noise = gtsam.noiseModel.Isotropic.Sigma(3, PRIOR_SIGMA_M)
        for k in range(problem.num_measurements):
            point_key = gtsam.symbol("r", k)
            graph.add(gtsam.RangeFactorWithTransform3D(key, point_key, float(problem.range_m[k]),
                                                       gtsam.noiseModel.Isotropic.Sigma(1, problem.sigma_m[k]),
                                                       gtsam.Pose3(gtsam.Rot3(), local[k])))
            values.insert(point_key, ref[k])
            if variant == "c":
                graph.add(gtsam.NonlinearEqualityPoint3(point_key, ref[k]))
            else:
                graph.add(gtsam.PriorFactorPoint3(point_key, ref[k], prior_noise))
    return graph, values, key


def compare_factors(problems, repeats: int) -> dict:
    params = _default_lm_params()
    per_variant = {v: {"lm_s": [], "linearize_s": [], "error_s": [], "iterations": [], "costs": [], "graph_errors": [],
                       "pin_moved_m": []} for v in VARIANTS}
    for index, problem in enumerate(problems):
        agent_graph = AgentGraph(problem, "6dof", problem.sigma_m)
        initial = sdp_initialize(problem, SdpSettings())
        centred_initial = agent_graph.frame.centred_pose(initial.world_R_local, initial.world_t_local)
        built = {v: build_variant(v, problem, agent_graph, centred_initial) for v in VARIANTS}
        order = list(VARIANTS)
        for r in range(repeats):
            rotation = (index + r) % len(order)  # rotate the order so drifting load hits all variants
            for v in order[rotation:] + order[:rotation]:
                graph, values, key = built[v]
                start = time.perf_counter()
                optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
                result = optimizer.optimize()
                per_variant[v]["lm_s"].append(time.perf_counter() - start)
                if r == 0:
                    centred = result.atPose3(key)
                    world = agent_graph.frame.world_pose(centred)
                    per_variant[v]["iterations"].append(optimizer.iterations())
                    per_variant[v]["costs"].append(range_cost(problem, world.rotation().matrix(), world.translation()))
                    per_variant[v]["graph_errors"].append(graph.error(result))
                    if v in ("c", "c'"):
                        ref = problem.ref_position_m - agent_graph.frame.world_centre_m
                        per_variant[v]["pin_moved_m"].append(max(
                            float(np.linalg.norm(result.atPoint3(gtsam.symbol("r", k)) - ref[k])) for k in range(problem.num_measurements)))
        for v in order:
            graph, values, _ = built[v]
            per_variant[v]["linearize_s"].append(_per_call_s(lambda graph=graph, values=values: graph.linearize(values), batches=max(3, repeats)))
            per_variant[v]["error_s"].append(_per_call_s(lambda graph=graph, values=values: graph.error(values), batches=max(3, repeats)))
    base_costs = np.array(per_variant["a"]["costs"])
    out = {}
    for v in VARIANTS:
        d = per_variant[v]
        costs = np.array(d["costs"])
        out[v] = {
            "lm_s": _median(d["lm_s"]),
            "linearize_s": _median(d["linearize_s"]),
            "error_s": _median(d["error_s"]),
            "iterations_median": _median(d["iterations"]),
            "iterations_min": int(min(d["iterations"])),
            "iterations_max": int(max(d["iterations"])),
            "cost_sum": float(costs.sum()),
            "graph_error_sum": float(np.sum(d["graph_errors"])),
            "max_rel_cost_diff_vs_a": float(np.max(np.abs(costs - base_costs) / np.maximum(base_costs, 1e-300))),
            "pin_moved_max_m": float(max(d["pin_moved_m"])) if d["pin_moved_m"] else None,
        }
    for v in VARIANTS:
        out[v]["speedup_lm_vs_a"] = out["a"]["lm_s"] / out[v]["lm_s"]
        out[v]["speedup_linearize_vs_a"] = out["a"]["linearize_s"] / out[v]["linearize_s"]
    return out


def compare_screening(problems, repeats: int) -> dict:
    """Table 3: the numpy screen + gtsam polish against gtsam LM from every start (module docstring)."""
    from fglocal.pipeline.refine import AgentGraph
    from fglocal.pipeline.search import same_minimum, search

    params = SolveParams(init="sdp")
    model = params.model
    rows = {"numpy_s": [], "gtsam_s": [], "numpy_best": 0, "gtsam_best": 0, "numpy_minima": [], "gtsam_minima": [], "starts": []}

    def distinct(refinements, scale):
        kept = []
        for r in sorted(refinements, key=lambda r: r.final_cost):
            if not any(same_minimum(k.world_R_local, k.world_t_local, r.world_R_local, r.world_t_local, scale, params.search) for k in kept):
                kept.append(r)
        return kept

    for problem in problems:
        norm = model.normalization(problem)
        data = norm.apply(problem)
        starts = list(model.initial_starts(problem, norm, data, params).starts)
        graph = AgentGraph(problem, model, problem.sigma_m)
        numpy_times, gtsam_times = [], []
        for _ in range(repeats):
            start = time.perf_counter()
            outcome = search(model, starts, norm, data, params.search, False)
            polished = [graph.optimize(c.world_R_local, c.world_t_local, 0.0, params.refine) for c in outcome.candidates[: params.search.polish]]
            numpy_times.append(time.perf_counter() - start)
            start = time.perf_counter()
            every = [graph.optimize(s.rotation, norm.translation_from_normalized(s.rotation, s.translation_n), 0.0, params.refine) for s in starts]
            gtsam_times.append(time.perf_counter() - start)
        numpy_minima, gtsam_minima = distinct(polished, norm.scale_m), distinct(every, norm.scale_m)
        best = min(numpy_minima[0].final_cost, gtsam_minima[0].final_cost)
        rows["numpy_best"] += int(numpy_minima[0].final_cost <= best * (1 + 1e-9) + 1e-12)
        rows["gtsam_best"] += int(gtsam_minima[0].final_cost <= best * (1 + 1e-9) + 1e-12)
        rows["numpy_s"].append(_median(numpy_times))
        rows["gtsam_s"].append(_median(gtsam_times))
        rows["numpy_minima"].append(len(numpy_minima))
        rows["gtsam_minima"].append(len(gtsam_minima))
        rows["starts"].append(len(starts))
    return {"numpy_s": _median(rows["numpy_s"]), "gtsam_s": _median(rows["gtsam_s"]), "ratio": _median(rows["gtsam_s"]) / _median(rows["numpy_s"]),
            "numpy_best": rows["numpy_best"], "gtsam_best": rows["gtsam_best"], "problems": len(problems),
            "numpy_minima": _median(rows["numpy_minima"]), "gtsam_minima": _median(rows["gtsam_minima"]), "starts": _median(rows["starts"])}


def print_screening(screening: dict) -> None:
    print("\nTable 3. Screening: the same starts, numpy batched LM + gtsam polish of the best 4 vs gtsam LM from every start")
    header = f"  {'N':>4} {'noise':>9} {'starts':>6} {'numpy ms':>9} {'gtsam ms':>9} {'gtsam/numpy':>11} {'numpy best':>10} {'gtsam best':>10} {'minima np/gt':>12}"
    print(header)
    print("  " + "-" * (len(header) - 2))
    for (n, noise), r in screening.items():
        print(f"  {n:>4} {noise:>9} {r['starts']:6.0f} {_ms(r['numpy_s']):>9} {_ms(r['gtsam_s']):>9} {r['ratio']:11.2f} "
              f"{r['numpy_best']:>4}/{r['problems']:<5} {r['gtsam_best']:>4}/{r['problems']:<5} {r['numpy_minima']:5.0f}/{r['gtsam_minima']:<6.0f}")
    print("  best: problems where the method reaches the lower of the two best costs; minima: median distinct minima found.")


# ----------------------------------------------------------------------------------------------
# Printing
# ----------------------------------------------------------------------------------------------

def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:8.3f}"


def _us(seconds: float) -> str:
    return f"{seconds * 1e6:9.1f}"


def print_stages(cold: dict, stages: dict, title: str) -> None:
    print(f"\n{title}: pipeline stages, median [ms] (fresh compile per repeat; other stages from solve_agent().timings_s)")
    print(f"  cold (first compile + solve in this process, {'cvxpy already imported' if cold['cvxpy_already_imported'] else 'cvxpy not yet imported'}): "
          f"CompiledSdp.compile_s {cold['compile_s'] * 1e3:.1f} ms, sdp_initialize's reported compile_s "
          f"{cold['diagnostics_compile_s'] * 1e3:.1f} ms, first solve {cold['first_solve_s'] * 1e3:.1f} ms, "
          f"sdp_initialize wall {cold['wall_s'] * 1e3:.1f} ms")
    header = (f"  {'N':>4} {'compile':>8} {'1st solve':>9} {'SDP solve':>9} {'Procrust':>8} {'search':>8} {'LM':>8} {'marginals':>9} "
              f"{'total':>8} | {'LM it':>5} {'rot err':>8} {'trans err':>9} {'>truth':>6}  samples, statuses")
    print(header)
    print("  " + "-" * (len(header) - 2))
    for n, s in stages.items():
        print(f"  {n:>4} {_ms(s['sdp_compile'])} {_ms(s['sdp_first_solve']):>9} {_ms(s['sdp_solve']):>9} {_ms(s['procrustes'])} {_ms(s['hypotheses'])} "
              f"{_ms(s['refine'])} {_ms(s['marginals']):>9} {_ms(s['total'])} | {s['lm_iterations']:5.0f} "
              f"{s['rot_err_deg']:7.3f}d {s['trans_err_m']:8.2f}m {s['above_truth_cost']:>3}/{s['problems']:<2}  "
              f"{s['samples']}, {s['statuses']}")
    print("  LM it, rot err, trans err: medians over the problems (first repeat); rot/trans err against the true transform.")
    print("  >truth: problems whose final cost exceeds the cost at the true transform (LM ended in a local minimum).")


def print_factors(factors: dict) -> None:
    print("\nTable 2. Factor variants: same problems, same initial value (SDP), centred coordinates, gtsam LM to convergence")
    for v in VARIANTS:
        print(f"  {v:>3} = {VARIANT_NAMES[v]}")
    header = (f"  {'N':>4} {'var':>3} {'LM [ms]':>8} {'xLM':>6} {'iters':>11} {'linearize[us]':>13} {'xlin':>6} "
              f"{'error[us]':>9} {'final range cost (sum)':>24} {'max rel':>8} {'pin moved':>9}")
    print(header)
    print("  " + "-" * (len(header) - 2))
    for n, f in factors.items():
        for v in VARIANTS:
            d = f[v]
            iters = f"{d['iterations_median']:.0f} ({d['iterations_min']}-{d['iterations_max']})"
            moved = "" if d["pin_moved_max_m"] is None else f"{d['pin_moved_max_m']:.1e}"
            print(f"  {n:>4} {v:>3} {_ms(d['lm_s'])} {d['speedup_lm_vs_a']:6.2f} {iters:>11} {_us(d['linearize_s']):>13} "
                  f"{d['speedup_linearize_vs_a']:6.2f} {_us(d['error_s'])} {d['cost_sum']:24.12f} "
                  f"{d['max_rel_cost_diff_vs_a']:8.1e} {moved:>9}")
        print()
    print("  xLM / xlin: speed-up against (a), >1 = faster. pin moved: largest distance [m] a pinned reference point moved.")


# ----------------------------------------------------------------------------------------------
# Entry points
# ----------------------------------------------------------------------------------------------

def run(quick: bool = False, repeats: int | None = None, problems: int | None = None, seed: int = 20261213) -> dict:
    """Run the benchmark, print the tables and return every figure.

    Args:
        quick: N in (7, 10) with few repeats (well under 20 s).
        repeats: timing repetitions per problem (default 2 quick, 5 full).
        problems: random problems per N (default 3 quick, 8 full).
        seed: seed of the problem generator.
    """
    start = time.perf_counter()
    repeats = repeats or (2 if quick else 5)
    num_problems = problems or (3 if quick else 8)
    sizes = QUICK_SIZES if quick else FULL_SIZES
    # first, before anything imports cvxpy (fglocal imports it lazily)
    cold = cold_compile(make_problem(10, np.random.default_rng(seed + 1))[0])
    versions = {name: importlib.metadata.version(name) for name in ("gtsam", "cvxpy", "clarabel", "numpy")}
    print(f"fglocal pipeline benchmark ({'quick' if quick else 'full'}): N = {sizes}, {num_problems} problems per N, "
          f"{repeats} repeats, seed {seed}, sigma = {SIGMA_M} m")
    print(f"  python {platform.python_version()}, " + ", ".join(f"{k} {v}" for k, v in versions.items())
          + f", {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f} at start")

    speed = time_speed(QUICK_SPEED_SIZES if quick else SPEED_SIZES, QUICK_SPEED_SNRS if quick else SPEED_SNRS, 2 if quick else 10, seed)
    print_speed(speed)
    rng = np.random.default_rng(seed)
    stages, paper_stages, factors, screening = {}, {}, {}, {}
    paper = SolveParams(init="sdp", search=SearchSettings(enabled=False))
    for n in sizes:
        generated = [make_problem(n, rng) for _ in range(num_problems)]
        batch = [g[0] for g in generated]
        truths = [(g[1], g[2]) for g in generated]
        paper_stages[n] = time_stages(batch, truths, repeats, paper)
        stages[n] = time_stages(batch, truths, repeats, SolveParams(init="sdp"))
        factors[n] = compare_factors(batch, repeats)
        screening[(n, f"{SIGMA_M:g} m")] = compare_screening(batch, 1)
        noisy = [RangeProblem(p.ref_position_m, p.local_position_m, np.abs(p.range_m + rng.normal(size=n) * np.mean(p.range_m) / 10.0),
                              sigma_m=float(np.mean(p.range_m)) / 10.0) for p in batch]
        screening[(n, "20 dB")] = compare_screening(noisy, 1)
    print_stages(cold, paper_stages, "Table 1a. The paper's pipeline (one SDP rounding + LM)")
    print_stages(cold, stages, "Table 1b. fglocal's default (SDP + multi-hypothesis search + LM polish of the best 4)")
    print_factors(factors)
    print_screening(screening)
    elapsed = time.perf_counter() - start
    print(f"\nbenchmark wall time {elapsed:.1f} s, load average {os.getloadavg()[0]:.2f} at end")
    return {"config": {"quick": quick, "sizes": sizes, "repeats": repeats, "problems": num_problems, "seed": seed,
                       "sigma_m": SIGMA_M, "versions": versions},
            "speed": {"cells": {f"{n}@{snr:g}": c for (n, snr), c in speed["cells"].items()}, "stages": speed["stages"]},
            "cold_compile": cold, "stages": stages, "paper_stages": paper_stages, "factors": factors,
            "screening": {f"{n}@{noise}": r for (n, noise), r in screening.items()}, "wall_s": elapsed}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N in (7, 10), few repeats (< 20 s)")
    parser.add_argument("--repeats", type=int, default=None, help="timing repetitions per problem (default 2 quick / 5 full)")
    parser.add_argument("--problems", type=int, default=None, help="random problems per N (default 3 quick / 8 full)")
    parser.add_argument("--seed", type=int, default=20261213, help="problem generator seed")
    args = parser.parse_args(argv)
    compiled.set_mode(os.environ.setdefault("FGLOCAL_COMPILED", "always"))  # time the compiled steady state (fglocal.core.compiled)
    run(quick=args.quick, repeats=args.repeats, problems=args.problems, seed=args.seed)


if __name__ == "__main__":
    main()
