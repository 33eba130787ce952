"""The gravity-aligned 4-DOF model: world_R_local = Rz(psi), unknowns psi and T.

An INS frame's roll and pitch are observable from gravity, so the agent's local frame shares the
world's vertical: p_world = Rz(psi) p_local + T.

Parameters: a gtsam Vector [psi rad, T m (world axes)], additive, so the basis is constant:
omega = e_z dpsi (Rz(psi + dpsi) = Rz(psi) Exp(e_z dpsi)) and dT = dT. It is exactly 4-DOF, not a
Pose3 pinned by a tight roll/pitch prior (measured: such a prior stays 6-DOF, makes the
information matrix ill-conditioned by the prior's weight and leaks roll/pitch into the estimate).
The 6x6 covariance reported has zero roll and pitch rows and columns.

Measurements: 4 ranges generically fix the 4 unknowns up to finitely many solutions; 5 give a
unique one (for each psi, 4 of the ranges fix T up to finitely many choices, and each further
range is one more condition on the single psi).

Starts (:mod:`fglocal.initialization.yaw_search`): every minimum of the exact lifted yaw search,
the small 9x9 SDP (not with a bias), a ring of ``yaw_ring`` yaws with T given yaw, the mirror
of each lifted minimum projected onto a yaw, and, when both trajectories are level, each lifted
yaw with T_z from |T|^2 above and below the reference's plane (the lifted T_z column vanishes there).
"""

from __future__ import annotations

import dataclasses
import time
from typing import ClassVar

import numpy as np

from fglocal.core.findings import Code, Finding
from fglocal.core.measurement import unit_directions
from fglocal.core.so3 import E_Z, rz, rz_batch, wrap_angle, yaw_of
from fglocal.initialization.starts import Initialization, Start, mirror_starts, near_starts
from fglocal.initialization.yaw_search import level_starts, lifted_given_yaw, lifted_yaw_minima, sdp_yaw, translation_given_yaw, yaw_minima
from fglocal.models.base import Model

#: Lifted minima kept as starts (best first).
LIFTED_MINIMA = 6
#: A start whose lifted T lies more than this many scene sizes away is dropped: the cost is flat
#: there and LM stalls (the real flight went from 21 starts / 14 "minima" to 7 / 4).
MAX_START_DISTANCE = 10.0


#: Both trajectories count as level when their centred heights spread less than this (normalised
#: units, scene size 1): the lifted T_z column is then too weak to fix T_z, and level starts are added.
LEVEL_SPREAD = 0.02


def _level(data) -> bool:
    return bool(np.std(data.ref[:, 2]) < LEVEL_SPREAD and np.std(data.local[:, 2]) < LEVEL_SPREAD)


@dataclasses.dataclass(frozen=True)
class GravityAligned(Model):
    """Rotations about the vertical only: 4 unknowns (yaw, T).

    Attributes:
        yaw_ring: yaws spread evenly over the circle (T given each) started besides the lifted
            minima and the small SDP.
    """

    yaw_ring: int = 16

    name: ClassVar[str] = "4dof"
    factor_columns: ClassVar[tuple[int, ...]] = (2, 6, 7, 8)  # [l x R^T u, R^T u, u] -> jacobian
    title: ClassVar[str] = "gravity-aligned"
    dof: ClassVar[int] = 4
    parameter_names: ClassVar[tuple[str, ...]] = ("yaw", "t_x", "t_y", "t_z")
    unknowns: ClassVar[str] = "yaw and T"
    min_solvable: ClassVar[int] = 4
    min_unique: ClassVar[int] = 5
    lm_method: ClassVar[str] = "lm_4dof"
    consensus_subsets: ClassVar[int] = 80
    consensus_subset_cap: ClassVar[int | None] = None

    def basis(self, rotation):
        rotation = np.asarray(rotation)
        out = np.zeros(rotation.shape[:-2] + (6, 4))
        out[..., :3, 0] = E_Z
        out[..., 3:, 1:] = np.eye(3)
        return out

    def project(self, rotation, translation):
        yaw = yaw_of(rotation)
        return (rz_batch(np.atleast_1d(yaw)).reshape(np.shape(rotation))), translation

    def retract(self, rotation, translation, delta):
        return np.matmul(rotation, rz_batch(delta[:, 0])), translation + delta[:, 1:]

    def jacobian(self, rotation, local, diff, dist):
        """[(l x R^T u)_z, u^T]: the full Jacobian times the constant basis written out."""
        unit, unit_local = unit_directions(rotation, diff, dist)
        lz = local[..., 0] * unit_local[..., 1] - local[..., 1] * unit_local[..., 0]  # (l x R^T u)_z
        return np.concatenate([lz[..., None], unit], axis=-1)

    def to_value(self, rotation, translation):
        return np.concatenate([[yaw_of(rotation)], np.asarray(translation, dtype=float)])

    def parameter_values(self, rotation, translation) -> np.ndarray:
        return self.to_value(rotation, translation)

    def from_values(self, values, key):
        v = values.atVector(key)
        return rz(wrap_angle(v[0])), np.asarray(v[1:4])

    def initial_starts(self, problem, norm, data, params) -> Initialization:
        start_time = time.perf_counter()
        weights = None if problem.sigma_m is None else data.weights
        calibration = params.calibration
        if calibration.scale:  # the scale column -u d^2 (rows weighted by 1 / d^2 as for the planar model)
            weights = (np.ones(len(data.ranges)) if weights is None else weights) / np.maximum(data.ranges, 1e-12) ** 2
            found = yaw_minima(data.ref, data.local, data.ranges, weights, calibration)[:LIFTED_MINIMA]
            minima = [(m.psi, m.translation, m.bias, m.scale) for m in found]
        else:
            minima = [(psi, t_n, b, 0.0) for psi, t_n, b, _ in lifted_yaw_minima(data.ref, data.local, data.ranges, weights, calibration.bias)]
            minima = minima[:LIFTED_MINIMA]
        lifted = [Start(f"lifted_{k}", rz(psi), t_n, b, scale) for k, (psi, t_n, b, scale) in enumerate(minima)]
        starts = list(lifted)
        if not calibration:  # the small SDP keeps S = |T|^2: a further, often better start
            psi_sdp, _ = sdp_yaw(data.ref, data.local, data.ranges, weights)
            if psi_sdp is not None:
                t_sdp, _, _ = translation_given_yaw(data.ref, data.local, data.ranges, np.array([psi_sdp]), weights)
                starts.append(Start("sdp", rz(psi_sdp), t_sdp[0]))
        ring = np.linspace(-np.pi, np.pi, self.yaw_ring, endpoint=False)
        t_ring, b_ring, k_ring, _ = lifted_given_yaw(data.ref, data.local, data.ranges, ring, weights, calibration)
        starts += [Start(f"yaw_ring_{k}", rz(p), t, b, scale) for k, (p, t, b, scale) in enumerate(zip(ring, t_ring, b_ring, k_ring))]
        starts += mirror_starts(lifted, data, self.project)
        if _level(data):  # T_z from |T|^2, above and below the reference's plane
            t_lvl, b_lvl, k_lvl, psi_lvl = level_starts(data.ref, data.local, data.ranges, np.array([psi for psi, *_ in minima] or ring),
                                                        weights, calibration)
            starts += [Start(f"level_{k}", rz(p), t, b, s) for k, (p, t, b, s) in enumerate(zip(psi_lvl, t_lvl, b_lvl, k_lvl))]
        starts = near_starts(starts, MAX_START_DISTANCE)
        return Initialization(tuple(starts), "yaw_search", None, (), {"yaw_search": time.perf_counter() - start_time})

    def subset_solutions(self, ref, local, ranges, settings, with_bias):
        """The exact lifted yaw search of each subset; its two best minima per subset."""
        rotations, translations = [], []
        for j in range(len(ranges)):
            for psi, t_n, _, _ in lifted_yaw_minima(ref[j], local[j], ranges[j], with_bias=with_bias, grid=360)[:2]:
                rotations.append(rz(psi))
                translations.append(t_n)
        return np.array(rotations), np.array(translations)

    def line_findings(self, problem, rotation, shapes, fisher_full_rank):
        # The 6-DOF sentences about lines speak of rotations a gravity-aligned frame cannot make.
        if fisher_full_rank or "line" not in (shapes.ref_exact, shapes.agent_exact):
            return []
        code = Code.BOTH_LINES if shapes.ref_exact == shapes.agent_exact == "line" else (Code.AGENT_LINE if shapes.agent_exact == "line" else Code.REFERENCE_LINE)
        return [Finding(code, "the trajectories are straight lines: the ranges see only the lines' relative placement, which leaves "
                              "the offset across them undetermined even with roll and pitch known; fly a turn or change altitude")]
