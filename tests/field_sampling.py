"""Samplers for the field-realities tests: gravity-aligned truth, NLOS outliers, range bias."""

from __future__ import annotations

import numpy as np

from fglocal.core.problem import RangeProblem
from fglocal.core.so3 import rz
from tests.sampling import random_rotation, smooth_trajectory


def field_problem(rng: np.random.Generator, n: int, sigma_m: float = 0.0, gravity_aligned: bool = True, bias_m: float = 0.0,
                  outlier_fraction: float = 0.0, outlier_m=(20.0, 300.0), give_sigma: bool = True):
    """A random two-agent problem; returns (problem, R, T, outlier mask).

    Gravity-aligned: world_R_local = Rz(yaw) with a uniform yaw; else a uniform rotation. Ranges are
    |R l + T - x| + bias + noise, and ``outlier_fraction`` of them are lengthened by U(outlier_m).
    """
    rot = rz(rng.uniform(-np.pi, np.pi)) if gravity_aligned else random_rotation(rng)
    extent = rng.uniform(300.0, 2000.0)
    ref = smooth_trajectory(rng, n, extent)
    local = smooth_trajectory(rng, n, extent)
    separation = rng.normal(size=3)
    separation *= rng.uniform(500.0, 1500.0) / np.linalg.norm(separation)
    trans = separation - rot @ local.mean(axis=0) + ref.mean(axis=0)
    true_range = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    ranges = true_range + bias_m + sigma_m * rng.normal(size=n)
    mask = np.zeros(n, bool)
    if outlier_fraction:
        mask[rng.choice(n, int(round(outlier_fraction * n)), replace=False)] = True
        ranges = ranges + mask * rng.uniform(*outlier_m, size=n)
    sigma = sigma_m if (give_sigma and sigma_m > 0) else None
    return RangeProblem(ref, local, ranges, sigma_m=sigma), rot, trans, mask
