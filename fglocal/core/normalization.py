"""Centring and scaling of the two frames, so that every stage works on O(1) numbers.

The SDP's right-hand side ``d^2 - |p_x|^2 - |p_y|^2`` (paper eq. short z2) cancels terms of size
|p|^2: at UTM-sized coordinates (1e6 m) that is 1e12 m^2 against ranges of 1e3 m, and the
lifted system is numerically meaningless. Subtracting the centroid of each frame and dividing by
one common scale ``s`` keeps the problem exactly equivalent:

    p_world = R p_local + T   <=>   p'_world = R p'_local + T',
    p' = (p - c) / s,   T' = (R c_local + T - c_world) / s,   d' = d / s,

so R is unchanged and T = s T' + c_world - R c_local.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core.problem import RangeProblem


@dataclasses.dataclass(frozen=True)
class Normalization:
    """A similarity applied to both frames: ``p' = (p - centre) / scale_m``."""

    world_centre_m: np.ndarray
    local_centre_m: np.ndarray
    scale_m: float

    @classmethod
    def for_problem(cls, problem: RangeProblem, shared_vertical: bool = False) -> Normalization:
        """Centroids of each trajectory; scale = the largest of their RMS spreads and the mean range.

        ``shared_vertical``: both frames get the reference's mean height as their vertical centre,
        so that heights keep their meaning across the frames (models with known heights).
        """
        world_centre = problem.ref_position_m.mean(axis=0)
        local_centre = problem.local_position_m.mean(axis=0)
        if shared_vertical:
            local_centre = np.array([local_centre[0], local_centre[1], world_centre[2]])
        spread = max(
            np.sqrt(np.mean(np.sum((problem.ref_position_m - problem.ref_position_m.mean(axis=0)) ** 2, axis=1))),
            np.sqrt(np.mean(np.sum((problem.local_position_m - problem.local_position_m.mean(axis=0)) ** 2, axis=1))),
            float(np.mean(problem.range_m)),
        )
        return cls(world_centre, local_centre, float(spread))

    def world(self, p_world: np.ndarray) -> np.ndarray:
        return (p_world - self.world_centre_m) / self.scale_m

    def local(self, p_local: np.ndarray) -> np.ndarray:
        return (p_local - self.local_centre_m) / self.scale_m

    def translation_to_normalized(self, world_R_local: np.ndarray, world_t_local: np.ndarray) -> np.ndarray:
        """T' = (R c_local + T - c_world) / s."""
        return (world_R_local @ self.local_centre_m + world_t_local - self.world_centre_m) / self.scale_m

    def translation_from_normalized(self, world_R_local: np.ndarray, normalized_t: np.ndarray) -> np.ndarray:
        """T = s T' + c_world - R c_local."""
        return self.scale_m * np.asarray(normalized_t) + self.world_centre_m - world_R_local @ self.local_centre_m

    def apply(self, problem: RangeProblem) -> NormalizedData:
        """The problem's data in these units, with relative weights (sigma_min / sigma_k)^2."""
        weights = np.ones(problem.num_measurements) if problem.sigma_m is None else (problem.sigma_m.min() / problem.sigma_m) ** 2
        return NormalizedData(self.world(problem.ref_position_m), self.local(problem.local_position_m), problem.range_m / self.scale_m, weights)


@dataclasses.dataclass(frozen=True)
class NormalizedData:
    """A problem's reference points, INS points and ranges in normalised units, and relative weights."""

    ref: np.ndarray
    local: np.ndarray
    ranges: np.ndarray
    weights: np.ndarray

    def at_most(self, rows: int) -> NormalizedData:
        """Itself, or ``rows`` measurements evenly spaced over it (bounded work on huge problems)."""
        n = len(self.ranges)
        if n <= rows:
            return self
        keep = np.unique(np.linspace(0, n - 1, rows).round().astype(int))
        return NormalizedData(self.ref[keep], self.local[keep], self.ranges[keep], self.weights[keep])
