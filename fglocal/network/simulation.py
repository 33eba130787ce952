"""Simulated networks (for tests, benchmarks and examples): one reference flying a smooth path,
GPS-denied agents with random frames of the chosen pose model (uniformly random ``world_R_local``
for 6 DOF; a uniform yaw about the shared vertical for 4 DOF; for the planar model a uniform yaw,
T_z = 0 and ground robots at local height 0, so that world z = local z), ranges at random common
time steps."""

from __future__ import annotations

import numpy as np

from fglocal.core.measurement import predicted
from fglocal.core.so3 import random_rotation_qr, rz
from fglocal.errors import InputError
from fglocal.models import get_model
from fglocal.network.problem import DEFAULT_REFERENCE, NetworkProblem


def random_pair(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The benchmarks' two-agent geometry: (ref (n, 3), local (n, 3), R, T) with smooth paths
    100-2000 m across, the agent 500-1500 m from the reference, a uniform random frame."""
    rot = random_rotation_qr(rng, negate=True)
    ref = smooth_path(rng, n, rng.uniform(100.0, 2000.0), jitter=0.01)
    local = smooth_path(rng, n, rng.uniform(100.0, 2000.0), jitter=0.01)
    gap = rng.normal(size=3)
    gap *= rng.uniform(500.0, 1500.0) / np.linalg.norm(gap)
    return ref, local, rot, ref.mean(axis=0) + gap - rot @ local.mean(axis=0)


def smooth_path(rng: np.random.Generator, steps: int, extent_m: float, jitter: float = 0.02) -> np.ndarray:
    """(steps, 3) a smooth random 3-D path about ``extent_m`` across (sum of random sinusoids
    plus Gaussian jitter of ``jitter`` x extent) [m]."""
    s = np.linspace(0.0, 1.0, steps)[:, None, None]
    freq = rng.uniform(0.3, 1.5, size=(1, 3, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, 3, 3))
    amp = rng.uniform(0.2, 1.0, size=(1, 3, 3)) * extent_m / 2
    return np.sum(amp * np.sin(2 * np.pi * freq * s + phase), axis=2) + rng.normal(scale=jitter * extent_m, size=(steps, 3))


def _agent_frame(rng: np.random.Generator, model: str, steps: int, extent: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(world_R_local, separation of the agent's centre from the reference's [m], INS path) of one agent of ``model``."""
    rot = random_rotation_qr(rng) if model == "6dof" else rz(rng.uniform(-np.pi, np.pi))  # (the draws' order is the seeded tests')
    local = smooth_path(rng, steps, extent)
    separation = rng.normal(size=3)
    if model == "planar":  # a ground robot: height 0 in both frames, horizontal separation
        local[:, 2] = 0.0
        separation[2] = 0.0
    separation *= rng.uniform(500.0, 1500.0) / np.linalg.norm(separation)
    return rot, separation, local


def _calibrated(true_range: np.ndarray, a: list, b: list, radios: dict) -> np.ndarray:
    """The ranges the radios report: the model's prediction with b and k the sums over both ends' radios."""
    bias = np.array([radios.get(x, (0.0, 0.0))[0] + radios.get(y, (0.0, 0.0))[0] for x, y in zip(a, b)])
    scale = np.array([radios.get(x, (0.0, 0.0))[1] + radios.get(y, (0.0, 0.0))[1] for x, y in zip(a, b)])
    return predicted(true_range, bias, scale)


def simulate_network(rng: np.random.Generator, reference_ranges: dict, links: dict | None = None, sigma_m: float = 0.0,
                     steps: int = 60, offset_m=(0.0, 0.0, 0.0), give_sigma: bool = True,
                     reference: str = DEFAULT_REFERENCE, model: str = "6dof", radios: dict | None = None) -> tuple[NetworkProblem, dict]:
    """A random network and its truth.

    Args:
        reference_ranges: ``{agent: count}`` ranges of each agent to the reference.
        links: ``{(a, b): count}`` ranges between agents a and b.
        sigma_m: Gaussian range noise [m]; given to the problem when ``give_sigma``.
        steps: common time steps of all trajectories (each agent's ranges use distinct steps).
        offset_m: shift of the world frame (UTM-sized offsets; horizontal for the planar model).
        model: the agents' frames: "6dof", "4dof" (gravity-aligned) or "planar" (module docstring).
        radios: ``{agent: (bias [m], scale [-])}`` of the agents' radios (others exact): a reference
            range of a is (1 + k_a) |.| + b_a, a link (1 + k_a + k_b) |.| + b_a + b_b
            (docs/networks.md, "Range calibration").

    Returns:
        (problem, truth) with ``truth[name] = (world_R_local, world_t_local)``.
    """
    links = links or {}
    model = get_model(model).name
    if model == "planar" and offset_m[2] != 0.0:
        raise InputError(f"offset_m: a planar network keeps heights (T_z = 0), so the world shift must be horizontal; got z = {offset_m[2]}")
    names = list(dict.fromkeys([*reference_ranges, *(n for pair in links for n in pair)]))
    extent = rng.uniform(300.0, 1500.0)
    ref_path = smooth_path(rng, steps, extent)
    truth, local_paths, world = {}, {}, {}
    for name in names:
        rot, separation, local = _agent_frame(rng, model, steps, extent)
        trans = separation - rot @ local.mean(axis=0) + ref_path.mean(axis=0)
        if model == "planar":
            trans[2] = 0.0
        truth[name] = (rot, trans)
        local_paths[name], world[name] = local, local @ rot.T + truth[name][1]
    t, a, b, a_point, b_point, true_range = [], [], [], [], [], []
    for name, count in reference_ranges.items():
        k = rng.choice(steps, size=count, replace=False)
        t.append(k)
        a.extend([reference] * count)
        b.extend([name] * count)
        a_point.append(ref_path[k])
        b_point.append(local_paths[name][k])
        true_range.append(np.linalg.norm(world[name][k] - ref_path[k], axis=1))
    for (first, second), count in links.items():
        k = rng.choice(steps, size=count, replace=False)
        t.append(k)
        a.extend([first] * count)
        b.extend([second] * count)
        a_point.append(local_paths[first][k])
        b_point.append(local_paths[second][k])
        true_range.append(np.linalg.norm(world[first][k] - world[second][k], axis=1))
    offset = np.asarray(offset_m, dtype=float)
    a_points = np.vstack(a_point) + np.where(np.array(a)[:, None] == reference, offset, 0.0)
    ranges = _calibrated(np.concatenate(true_range), a, b, radios or {})
    ranges = ranges + sigma_m * rng.normal(size=len(ranges))
    problem = NetworkProblem(a=a, b=b, a_point_m=a_points, b_point_m=np.vstack(b_point), range_m=ranges,
                             sigma_m=np.full(len(ranges), sigma_m) if (give_sigma and sigma_m > 0) else None, time_s=np.concatenate(t).astype(float),
                             reference=reference, source="simulated network")
    return problem, {n: (rot, trans + offset) for n, (rot, trans) in truth.items()}
