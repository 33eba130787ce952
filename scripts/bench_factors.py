"""The cost and the serialization of each fglocal factor inside gtsam's own optimizer (docs/library.md).

P poses (agents), each with R ranges to known reference positions, every pose started 0.02 rad and
10 m off its truth; gtsam's ``LevenbergMarquardtOptimizer`` on the whole graph, one graph per
factor family:

- ``range_factor``: one Python ``CustomFactor`` per range;
- ``batch_range_factor``: one Python factor per pose over its R ranges (vectorised);
- ``model_range_factor``: the same through the pose-model layer (6 DOF);
- ``range_factor_to_point``: gtsam's C++ ``RangeFactorWithTransform3D``, each reference a Point3
  variable pinned by a ``PriorFactorPoint3`` (1 cm): the serializable form.

Printed per family and size: LM wall time (best of ``repeats``), its iterations and final error,
one linearisation's time, and whether ``graph.serialize()`` and ``pickle.dumps(graph)`` work.

Run:  python scripts/bench_factors.py [--quick] [--poses P [P ...]] [--ranges R] [--repeats K]
"""

from __future__ import annotations

import argparse
import pickle
import time

import gtsam
import numpy as np

import fglocal

FAMILIES = ("range_factor", "batch_range_factor", "model_range_factor", "range_factor_to_point")
SIGMA_M = 1.0
GPS_SIGMA_M = 0.01


def _scene(poses: int, ranges: int, seed: int):
    """Truth poses, INS points (local), reference points (world) and noisy ranges, per pose."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(poses):
        pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(scale=500.0, size=3))
        local = rng.normal(scale=300.0, size=(ranges, 3))
        ref = np.asarray(pose.translation()) + rng.normal(scale=800.0, size=(ranges, 3))
        world = np.array([pose.transformFrom(p) for p in local])
        measured = np.linalg.norm(world - ref, axis=1) + rng.normal(scale=SIGMA_M, size=ranges)
        start = pose.compose(gtsam.Pose3(gtsam.Rot3.Expmap(np.full(3, 0.02 / np.sqrt(3))), np.full(3, 10.0 / np.sqrt(3))))
        out.append((start, local, ref, measured))
    return out


def build(family: str, scene) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The graph of one factor family over ``scene`` and its initial values."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    noise = gtsam.noiseModel.Isotropic.Sigma(1, SIGMA_M)
    for i, (start, local, ref, measured) in enumerate(scene):
        key = gtsam.symbol("x", i)
        values.insert(key, start)
        if family == "range_factor":
            for k in range(len(measured)):
                graph.add(fglocal.range_factor(key, measured[k], noise, local[k], ref[k]))
        elif family == "batch_range_factor":
            graph.add(fglocal.batch_range_factor(key, measured, SIGMA_M, local, ref))
        elif family == "model_range_factor":
            graph.add(fglocal.model_range_factor("6dof", key, measured, SIGMA_M, local, ref))
        else:
            for k in range(len(measured)):
                point = gtsam.symbol("r", i * len(measured) + k)
                graph.add(gtsam.PriorFactorPoint3(point, ref[k], gtsam.noiseModel.Isotropic.Sigma(3, GPS_SIGMA_M)))
                values.insert(point, ref[k])
                graph.add(fglocal.range_factor_to_point(key, point, measured[k], noise, local[k]))
    return graph, values


def _serializes(graph) -> tuple[bool, bool]:
    try:
        graph.serialize()
        serial = True
    except Exception:  # noqa: BLE001 - gtsam raises RuntimeError or TypeError for a Python callback
        serial = False
    try:
        pickle.dumps(graph)
        pickled = True
    except Exception:  # noqa: BLE001
        pickled = False
    return serial, pickled


def measure(family: str, poses: int, ranges: int, repeats: int, seed: int = 7) -> dict:
    """LM and linearisation timings and the serialization facts of one family at one size."""
    graph, values = build(family, _scene(poses, ranges, seed))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    best, iterations, error = float("inf"), 0, float("nan")
    for _ in range(repeats):
        started = time.perf_counter()
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = optimizer.optimize()
        best = min(best, time.perf_counter() - started)
        iterations, error = optimizer.iterations(), graph.error(result)
    started = time.perf_counter()
    graph.linearize(values)
    linearise = time.perf_counter() - started
    serial, pickled = _serializes(graph)
    return {"family": family, "poses": poses, "ranges": poses * ranges, "lm_s": best, "iterations": iterations,
            "final_error": error, "linearize_s": linearise, "serialize": serial, "pickle": pickled}


def run(quick: bool = False, poses=None, ranges: int = 8, repeats: int | None = None) -> dict:
    """Every family at every size; prints the table and returns {"rows": [...], "config": {...}}."""
    poses = tuple(poses or ((10,) if quick else (100, 800)))
    repeats = repeats or (1 if quick else 3)
    print(f"fglocal factors in gtsam's LM ({'quick' if quick else 'full'}): {ranges} ranges per pose, best of {repeats}")
    print(f"{'family':<24}{'poses':>6}{'ranges':>8}{'LM s':>9}{'iters':>6}{'error':>10}{'linearize ms':>14}  serialize  pickle")
    for family in FAMILIES:  # warm-up: the first call of each compiles its numba kernel
        measure(family, 2, ranges, 1)
    rows = []
    for p in poses:
        for family in FAMILIES:
            row = measure(family, p, ranges, repeats)
            rows.append(row)
            print(f"{family:<24}{p:>6}{row['ranges']:>8}{row['lm_s']:>9.3f}{row['iterations']:>6}{row['final_error']:>10.1f}"
                  f"{1e3 * row['linearize_s']:>14.2f}  {'yes' if row['serialize'] else 'no':<9}  {'yes' if row['pickle'] else 'no'}")
    return {"rows": rows, "config": {"quick": quick, "poses": poses, "ranges": ranges, "repeats": repeats}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 poses, one repeat (a few seconds)")
    parser.add_argument("--poses", type=int, nargs="+", help="graph sizes (default 100 800)")
    parser.add_argument("--ranges", type=int, default=8, help="ranges per pose")
    parser.add_argument("--repeats", type=int, help="LM runs per cell, best kept (default 3)")
    args = parser.parse_args()
    run(args.quick, args.poses, args.ranges, args.repeats)


if __name__ == "__main__":
    main()
