"""fglocal's factors inside a caller's iSAM2 pose-graph pipeline.

A GPS-denied agent's INS frame drifts slowly: its ``world_T_local`` at step k is a Pose3 X_k, and
the pipeline chains X_{k-1} -> X_k with a ``BetweenFactorPose3`` (identity, the drift's sigma per
step). At every step one range to the GPS reference arrives; ``fglocal.add_reference_ranges``
appends it to the caller's graph under the caller's key X_k. The first ``WINDOW`` ranges are
buffered and ``fglocal.initial_pose`` (the paper's SDP + LM, frame taken as constant over the
window) gives the initial value of X_0..X_{WINDOW-1}; from then on each range is one iSAM2 update,
with X_k initialised at the current estimate of X_{k-1}. After every update the script prints the
estimate of the newest frame and its 1-sigma (iSAM2 marginal: right tangent [omega rad, v m] in the
local frame, translation sigma shown along world axes).

    python scripts/example_isam2_pipeline.py           # 300 steps
    python scripts/example_isam2_pipeline.py --quick   # 60 steps (what the tests run)
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

import fglocal
from fglocal.core.so3 import random_rotation_qr, yaw_pitch_roll_deg
from fglocal.network.simulation import smooth_path

WINDOW = 10  #: ranges buffered before the first update (>= 7 for a unique SDP answer)
RANGE_SIGMA_M = 0.5  #: range noise [m]
DRIFT_SIGMA = np.array([2e-4, 2e-4, 2e-4, 0.05, 0.05, 0.05])  #: frame drift per step [rad, rad, rad, m, m, m]


def X(k: int) -> int:
    """The caller's key of the frame at step k (the pipeline's own convention, not fglocal's)."""
    return gtsam.symbol("f", k)


def simulate(rng: np.random.Generator, steps: int):
    """Truth frames (drifting), reference path [world m], INS path [local m], measured ranges [m]."""
    truth = [gtsam.Pose3(gtsam.Rot3(random_rotation_qr(rng)), rng.normal(scale=400.0, size=3))]
    for _ in range(steps - 1):
        truth.append(truth[-1].compose(gtsam.Pose3.Expmap(DRIFT_SIGMA * rng.normal(size=6))))
    ref = smooth_path(rng, steps, 1500.0)
    local = smooth_path(rng, steps, 1500.0)
    ranges = np.array([np.linalg.norm(truth[k].transformFrom(local[k]) - ref[k]) for k in range(steps)])
    return truth, ref, local, ranges + RANGE_SIGMA_M * rng.normal(size=steps)


def _print(k: int, pose: gtsam.Pose3, covariance: np.ndarray, truth: gtsam.Pose3) -> None:
    rot = pose.rotation().matrix()
    sigma_t = np.sqrt(np.diag(rot @ covariance[3:, 3:] @ rot.T))
    error = np.linalg.norm(pose.translation() - truth.translation())
    print(f"step {k:3d}: ypr {_fmt(yaw_pitch_roll_deg(rot), '{:8.3f}')} deg, T {_fmt(pose.translation(), '{:9.2f}')} m, "
          f"1-sigma T {_fmt(sigma_t, '{:6.2f}')} m, rot {_fmt(np.degrees(np.sqrt(np.diag(covariance[:3, :3]))), '{:5.3f}')} deg; "
          f"|T - truth| {error:6.2f} m")


def _fmt(values, fmt: str) -> str:
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def run(quick: bool = True, seed: int = 7) -> dict:
    """Run the pipeline; returns the last step's truth, estimate and covariance (asserts nothing)."""
    steps = 60 if quick else 300
    rng = np.random.default_rng(seed)
    truth, ref, local, ranges = simulate(rng, steps)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-3)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    drift = gtsam.noiseModel.Diagonal.Sigmas(DRIFT_SIGMA)

    def one_range(k: int) -> fglocal.RangeProblem:
        return fglocal.RangeProblem(ref[k:k + 1], local[k:k + 1], ranges[k:k + 1], sigma_m=RANGE_SIGMA_M, agent="agent")

    # First update: the window's ranges, initialised from fglocal's SDP on the buffered window.
    window = fglocal.RangeProblem(ref[:WINDOW], local[:WINDOW], ranges[:WINDOW], sigma_m=RANGE_SIGMA_M, agent="agent")
    start = fglocal.initial_pose(window)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in range(WINDOW):
        fglocal.add_reference_ranges(graph, values, X(k), one_range(k), initial=start)
        if k:
            graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(), drift))
    isam.update(graph, values)
    estimate = isam.calculateEstimatePose3(X(WINDOW - 1))
    _print(WINDOW - 1, estimate, isam.marginalCovariance(X(WINDOW - 1)), truth[WINDOW - 1])
    # Then one update per arriving range.
    for k in range(WINDOW, steps):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(), drift))
        fglocal.add_reference_ranges(graph, values, X(k), one_range(k), initial=estimate)
        isam.update(graph, values)
        estimate = isam.calculateEstimatePose3(X(k))
        _print(k, estimate, isam.marginalCovariance(X(k)), truth[k])
    return {"truth": truth[-1], "estimate": estimate, "covariance": isam.marginalCovariance(X(steps - 1)), "steps": steps}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="60 steps instead of 300")
    run(quick=parser.parse_args().quick)
