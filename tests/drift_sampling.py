"""A drifting INS, simulated: the agent's true path, beacons, and a local track whose frame drifts."""

from __future__ import annotations

import numpy as np

from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import rz


def drifting_run(rng: np.random.Generator, duration_s: float = 300.0, rate_hz: float = 4.0, dims: int = 2, heading_drift_deg_s: float = 0.15,
                 walk_m_per_sqrt_s: float = 0.02, sigma_m: float = 0.3, bias_m: float = 0.0, scale: float = 0.0, tilt_deg: float = 0.0,
                 outlier_rows=(), give_yaw: bool = False):
    """A ground robot (``dims`` 2: z = 0, heights known) or a flying agent (3: varying height,
    beacons at several heights) ranging to 4 beacons while its INS frame turns at
    ``heading_drift_deg_s`` plus a random walk and its position walks by ``walk_m_per_sqrt_s``.

    ``tilt_deg``: a slow roll/pitch drift of the frame as well (for the 6-DOF chain). Returns
    (problem, true world positions (N, 3), the INS frame's rigid pose at t = 0 (R, T)).
    """
    n = int(duration_s * rate_hz)
    t = np.arange(n) / rate_hz
    phase = rng.uniform(0, 2 * np.pi, 3)
    radius = rng.uniform(20.0, 30.0)
    omega = 2 * np.pi / rng.uniform(90.0, 150.0)
    world = np.c_[radius * np.cos(omega * t + phase[0]) + 8 * np.sin(3.1 * omega * t + phase[1]),
                  radius * np.sin(omega * t + phase[0]) + 8 * np.cos(2.3 * omega * t + phase[2]), np.zeros(n)]
    beacons = np.array([[-40.0, -35.0, 0.0], [45.0, -30.0, 0.0], [35.0, 40.0, 0.0], [-30.0, 45.0, 0.0]])
    if dims == 3:
        world[:, 2] = 30.0 + 10.0 * np.sin(0.5 * omega * t + phase[1])
        beacons[:, 2] = [0.0, 15.0, 5.0, 25.0]
    # the INS frame: world = R(t) local + T(t); R turns slowly (heading rate plus a walk), T walks
    heading = np.radians(rng.uniform(-180, 180)) + np.radians(heading_drift_deg_s) * t + np.cumsum(rng.normal(scale=2e-4, size=n))
    tilt = np.radians(tilt_deg) * np.c_[np.sin(omega * t), np.cos(0.7 * omega * t)] * t[:, None] / max(duration_s, 1.0)
    step = np.diff(world, axis=0, prepend=world[:1])
    walk = np.cumsum(rng.normal(scale=walk_m_per_sqrt_s / np.sqrt(rate_hz), size=(n, 3)), axis=0)
    if dims == 2:
        walk[:, 2] = 0.0
    local = np.zeros((n, 3))
    frames = []
    for k in range(n):
        rot = rz(heading[k])
        if tilt_deg:
            from fglocal.core.so3 import exp_map

            rot = rot @ exp_map(np.array([[tilt[k, 0], tilt[k, 1], 0.0]]))[0]
        frames.append(rot)
        local[k] = (local[k - 1] if k else np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), world[0, 2]])) + rot.T @ step[k]
    local = local + walk
    if dims == 2:
        local[:, 2] = 0.0
    ref = beacons[np.arange(n) % 4]
    ranges = (1.0 + scale) * np.linalg.norm(world - ref, axis=1) + bias_m + sigma_m * rng.normal(size=n)
    for row in outlier_rows:
        ranges[row] += rng.uniform(5.0, 15.0)
    yaw = None
    if give_yaw:  # the INS's heading in its own frame: the direction of travel there
        d = np.diff(local, axis=0, prepend=local[:1] - [1e-3, 0, 0])
        yaw = np.degrees(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))
    problem = RangeProblem(ref, local, ranges, time_s=t, agent="rover", local_yaw_deg=yaw)
    return problem, world, (frames[0], world[0] - frames[0] @ local[0])
