"""Domain samplers: valid rotations and trajectories, never raw floats into geometry."""

from __future__ import annotations

import numpy as np

from fglocal.core.problem import RangeProblem


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform on SO(3) (QR of a Gaussian matrix with the sign fix)."""
    from fglocal.core.so3 import random_rotation_qr

    return random_rotation_qr(rng)


def rotation_near(rng: np.random.Generator, angle_rad: float, axis=None) -> np.ndarray:
    """A rotation by ``angle_rad`` about a random (or given) axis."""
    import gtsam

    axis = rng.normal(size=3) if axis is None else np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return gtsam.Rot3.Expmap(axis * angle_rad).matrix()


def smooth_trajectory(rng: np.random.Generator, n: int, extent_m: float) -> np.ndarray:
    """A smooth random 3-D path about ``extent_m`` across (a sum of random sinusoids)."""
    from fglocal.network.simulation import smooth_path

    return smooth_path(rng, n, extent_m)


def random_problem(rng: np.random.Generator, n: int, sigma_m: float = 0.0, offset_m=(0.0, 0.0, 0.0), give_sigma: bool = True):
    """A random two-agent problem; returns (problem, R, T) with p_world = R p_local + T.

    The agent's INS trajectory lives near its local origin; the reference flies 300-2000 m
    paths with the agent 500-1500 m away; ``offset_m`` moves the whole world frame (the same
    draw with another offset gives the same local data and ranges).
    """
    rot = random_rotation(rng)
    extent = rng.uniform(300.0, 2000.0)
    ref = smooth_trajectory(rng, n, extent)
    local = smooth_trajectory(rng, n, extent)
    separation = rng.normal(size=3)
    separation *= rng.uniform(500.0, 1500.0) / np.linalg.norm(separation)
    trans = separation - rot @ local.mean(axis=0) + ref.mean(axis=0)
    world = local @ rot.T + trans
    true_range = np.linalg.norm(world - ref, axis=1)
    ranges = true_range + sigma_m * rng.normal(size=n)
    offset = np.asarray(offset_m, dtype=float)
    sigma = sigma_m if (give_sigma and sigma_m > 0) else None
    return RangeProblem(ref + offset, local, ranges, sigma_m=sigma), rot, trans + offset



def random_network(rng: np.random.Generator, reference_ranges: dict, links: dict | None = None, **kwargs):
    """A random network (see :func:`fglocal.network.simulation.simulate_network`): (problem, truth)."""
    from fglocal.network.simulation import simulate_network

    return simulate_network(rng, reference_ranges, links, **kwargs)


def near_straight_problem(rng: np.random.Generator, n: int = 25, sigma_m: float = 1.0, jitter_m: float = 1.0):
    """Both trajectories straight (1000 m and 800 m legs in random directions) with ``jitter_m`` of
    jitter, the agent's frame at a random rotation about 600 m up: returns (problem, R, T)."""
    s = np.linspace(0, 1, n)
    d_ref, d_agent = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
    ref = np.outer(1000.0 * s, d_ref) + jitter_m * rng.normal(size=(n, 3))
    local = np.outer(800.0 * s, d_agent) + jitter_m * rng.normal(size=(n, 3))
    rot = random_rotation(rng)
    trans = 500.0 * rng.normal(size=3) + np.array([0.0, 0.0, 600.0])
    ranges = np.linalg.norm(local @ rot.T + trans - ref, axis=1) + sigma_m * rng.normal(size=n)
    return RangeProblem(ref, local, ranges, sigma_m=sigma_m), rot, trans


def coplanar_problem(rng: np.random.Generator, n: int = 20, sigma_m: float = 1.0):
    """Both trajectories exactly in a plane (z = 0 in each frame), the agent's frame at a random
    rotation: reflecting it about the reference's plane keeps every range (a mirror): (problem, R, T)."""
    s = np.linspace(0, 1, n)
    ref = np.c_[500 * np.cos(2 * np.pi * s), 400 * np.sin(4 * np.pi * s), np.zeros(n)]
    local = np.c_[300 * np.sin(2 * np.pi * s), 350 * np.cos(3 * np.pi * s), np.zeros(n)]
    rot = random_rotation(rng)
    trans = np.array([200.0, -300.0, 500.0]) + 100.0 * rng.normal(size=3)
    ranges = np.linalg.norm(local @ rot.T + trans - ref, axis=1) + sigma_m * rng.normal(size=n)
    return RangeProblem(ref, local, ranges, sigma_m=sigma_m), rot, trans
