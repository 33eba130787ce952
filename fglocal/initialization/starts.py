"""Starting values for the search: what every model hands the pipeline, and the 6-DOF model's own.

The SDP relaxation is not always tight (paper Sec. III-A; at N = 7 its eigenvalue ratio is often
~10), and a single rounding followed by LM lands in a local minimum in a few percent of problems.
Nearly coplanar flight adds a *mirror* minimum that fits almost as well. So the 6-DOF model starts
from every value the SDP offers and a few cheap others (all in normalised coordinates,
:class:`fglocal.core.normalization.Normalization`):

  * the SDP's rank-1 rounding, its homogeneous column, its next eigenvectors;
  * each of those rotations with T re-solved given R: |R l + T - x|^2 = d^2 is linear in
    (T, |T|^2), a 4-unknown least squares;
  * the mirror of each: reflect the agent's world trajectory about the reference's best-fit plane
    and its local trajectory about its own (two reflections make a rotation);
  * the sign ambiguities the lifted variables admit: R diag(s) with det = +1;
  * ``random_starts`` rotations drawn from a fixed seed (reproducible), T given R.

The pipeline screens them all at once (:mod:`fglocal.pipeline.search`).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from fglocal.core.findings import Finding
from fglocal.core.normalization import Normalization, NormalizedData
from fglocal.core.so3 import random_rotations


@dataclasses.dataclass(frozen=True)
class Start:
    """A starting value in normalised coordinates: rotation, t' = (R c_l + T - c_w) / s, the
    range bias b' = b / s (0 without a bias) and the range scale error k (dimensionless, 0 without
    one). ``primary``: derived from the data (the SDP's roundings, their mirrors and sign flips);
    the random rotations are not, and the adaptive search screens them only when the primary ones
    leave doubt."""

    name: str
    rotation: np.ndarray
    translation_n: np.ndarray
    bias_n: float = 0.0
    scale: float = 0.0
    primary: bool = True


@dataclasses.dataclass(frozen=True)
class Initialization:
    """What a model's initializer produced.

    Attributes:
        starts: the starting values, in normalised coordinates.
        method: "sdp", "linear", "yaw_search", "consensus", "given" or "search_only".
        estimate: the 6-DOF SDP or linear estimate with its diagnostics (``InitialEstimate``), or None.
        findings: what the initializer found (an SDP status that is not clean, a fallback).
        timings_s: seconds per initializer step ("sdp_compile", "sdp_solve", "procrustes", "yaw_search", ...).
        confident: the initializer's own evidence that the primary starts hold the global minimum
            (the 6-DOF SDP optimal and tight on enough ranges): the adaptive search may then skip
            the others when the primary ones agree.
    """

    starts: tuple[Start, ...]
    method: str
    estimate: object | None = None
    findings: tuple[Finding, ...] = ()
    timings_s: dict = dataclasses.field(default_factory=dict)
    confident: bool = False


def translation_given_rotation(ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, rotation: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """T minimising sum w (|R l + T - x|^2 - d^2)^2 with |T|^2 freed: 2 (R l - x).T + s = d^2 - |R l - x|^2.

    ``rotation`` may be one (3, 3) matrix or a stack (K, 3, 3); the result is (3,) or (K, 3).
    """
    stack = np.asarray(rotation, dtype=float)
    single = stack.ndim == 2
    stack = stack[None] if single else stack
    q = np.matmul(local[None], stack.transpose(0, 2, 1)) - ref[None]  # R l - x, (K, N, 3)
    a = np.concatenate([2.0 * q, np.ones(q.shape[:2] + (1,))], axis=2)
    b = ranges[None] ** 2 - np.sum(q * q, axis=2)
    a_w = a if weights is None else a * weights[None, :, None]
    normal = np.matmul(a_w.transpose(0, 2, 1), a) + 1e-12 * np.eye(4)
    solution = np.linalg.solve(normal, np.matmul(a_w.transpose(0, 2, 1), b[..., None]))[..., 0]
    return solution[0, :3] if single else solution[:, :3]


@functools.lru_cache(maxsize=16)
def seeded_rotations(seed: int, count: int) -> np.ndarray:
    """``random_rotations`` from ``default_rng(seed)``, drawn once per (seed, count) (read-only)."""
    out = random_rotations(np.random.default_rng(seed), count)
    out.flags.writeable = False
    return out


def plane_reflection(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reflection about the best-fit plane through the centroid: p -> H p + h."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[-1]
    householder = np.eye(3) - 2.0 * np.outer(normal, normal)
    return householder, centre - householder @ centre


def mirror_of(rotation: np.ndarray, translation: np.ndarray, world_plane, local_plane) -> tuple[np.ndarray, np.ndarray]:
    """The transform whose world points are H_w (R (G_l l + g) + T) + h: reflections about the
    reference's plane (world) and the agent's own plane (local); det = (-1)(+1)(-1) = +1."""
    (h_w, o_w), (g_l, o_l) = world_plane, local_plane
    return h_w @ rotation @ g_l, h_w @ (rotation @ o_l + translation) + o_w


def mirror_starts(starts, data: NormalizedData, project=None) -> list[Start]:
    """The mirror of each start (``project`` maps the mirrored pose onto the model's poses)."""
    world_plane, local_plane = plane_reflection(data.ref), plane_reflection(data.local)
    out = []
    for start in starts:
        rotation, translation = mirror_of(start.rotation, start.translation_n, world_plane, local_plane)
        if project is not None:
            rotation, translation = project(rotation, translation)
        out.append(Start(start.name + "+mirror", rotation, translation, start.bias_n, start.scale))
    return out


_SIGN_FLIPS = (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]))


def pose6_starts(estimate, random_starts: int, seed: int, norm: Normalization, data: NormalizedData) -> list[Start]:
    """Every 6-DOF start (see the module docstring) from an SDP or linear ``estimate``."""
    ref, local, ranges = data.ref, data.local, data.ranges
    seeds = [("sdp", estimate.world_R_local, estimate.world_t_local)] + list(estimate.alternatives)
    world_plane, local_plane = plane_reflection(ref), plane_reflection(local)
    named: list[tuple[str, np.ndarray, np.ndarray]] = []  # (name, rotation, t') of the starts kept as given
    for name, rotation, translation in seeds:
        named.append((name, rotation, norm.translation_to_normalized(rotation, translation)))
        named.append((name + "+mirror", *mirror_of(rotation, named[-1][2], world_plane, local_plane)))
    base = estimate.world_R_local
    flips = [(f"sign_{side}_{k}", base @ flip if side == "right" else flip @ base) for k, flip in enumerate(_SIGN_FLIPS) for side in ("right", "left")]
    # T given R for every named start, every sign flip and every random rotation, in one batched solve
    randoms = seeded_rotations(seed, random_starts) if random_starts else np.zeros((0, 3, 3))
    resolved = translation_given_rotation(ref, local, ranges, np.concatenate([np.stack([r for _, r, _ in named] + [r for _, r in flips]), randoms]))
    starts: list[Start] = []
    for (name, rotation, t_n), t_given in zip(named, resolved):
        starts += [Start(name, rotation, t_n), Start(name + "+T|R", rotation, t_given)]
    starts += [Start(name + "+T|R", rotation, t_given) for (name, rotation), t_given in zip(flips, resolved[len(named):])]
    first_random = len(named) + len(flips)
    starts += [Start(f"random_{k}", randoms[k], resolved[first_random + k], primary=False) for k in range(len(randoms))]
    return starts



def near_starts(starts: list[Start], limit: float) -> list[Start]:
    """The starts whose t' lies within ``limit`` scene sizes (the cost is flat far away and LM
    stalls there); when the lifted solve put every one far off (a degenerate lifted system: a
    still agent, a reference on a line), each start's rotation with t' = 0 instead (the agent's
    centroid on the reference's), so that the search always has starts to screen."""
    kept = [s for s in starts if np.linalg.norm(s.translation_n) <= limit]
    if kept or not starts:
        return kept
    return [Start(s.name + "+centred", s.rotation, np.zeros(3), s.bias_n, s.scale, s.primary) for s in starts]
