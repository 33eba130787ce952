"""The planar model: world_R_local = Rz(psi), world_t_local = [t_x, t_y, 0], heights known.

A ground robot (or any vehicle whose heights are known in both frames: the z columns as given)
moves in a plane; its INS frame shares the world's vertical and its height, so
p_world = Rz(psi) p_local + [t_x, t_y, 0] and only 3 unknowns remain (psi, t_x, t_y). It is the
model for data that lie in one plane: there the 6-DOF model cannot tell the agent from its mirror
image and the 4-DOF model's height offset has no gradient at all (both say so and point here).

Parameters: a gtsam Vector [psi rad, t_x m, t_y m] (world axes), additive, so the basis is
constant: omega = e_z dpsi, dT = [dt_x, dt_y, 0]. The 6x6 covariance reported has zero roll,
pitch and height rows and columns.

Measurements: 3 ranges generically fix the 3 unknowns up to finitely many solutions; 4 give a
unique one (each further range is one more condition on the single psi), one more per range
calibration unknown.

Starts (:mod:`fglocal.initialization.yaw_search`): every minimum of the exact lifted yaw search
with T_z = 0 (and the range bias and scale inside it when estimated), rows weighted by 1 / d^2
(the first-order conversion of a squared-range residual to a range residual, which puts the
scale's -u d^2 column on the scale of the others), and a ring of ``yaw_ring`` yaws with T given
yaw. Every yaw is searched, so there is no mirror to add: with the heights known the reflection
about the plane is not a solution.
"""

from __future__ import annotations

import dataclasses
import time
from typing import ClassVar

import numpy as np

from fglocal.core.measurement import unit_directions
from fglocal.core.normalization import Normalization
from fglocal.core.so3 import E_Z, rz, rz_batch, wrap_angle, yaw_of
from fglocal.initialization.starts import Initialization, Start, near_starts
from fglocal.initialization.yaw_search import lifted_given_yaw, yaw_minima
from fglocal.models.base import Model

#: Lifted minima kept as starts (best first).
LIFTED_MINIMA = 6
#: A start whose lifted T lies more than this many scene sizes away is dropped (as for 4 DOF).
MAX_START_DISTANCE = 10.0


@dataclasses.dataclass(frozen=True)
class Planar(Model):
    """Rotations about the vertical and horizontal translations, heights known: 3 unknowns (yaw, t_x, t_y).

    Attributes:
        yaw_ring: yaws spread evenly over the circle (T given each) started besides the lifted minima.
    """

    yaw_ring: int = 16

    name: ClassVar[str] = "planar"
    factor_columns: ClassVar[tuple[int, ...]] = (2, 6, 7)  # [l x R^T u, R^T u, u] -> jacobian
    title: ClassVar[str] = "planar"
    dof: ClassVar[int] = 3
    parameter_names: ClassVar[tuple[str, ...]] = ("yaw", "t_x", "t_y")
    unknowns: ClassVar[str] = "yaw, t_x and t_y"
    min_solvable: ClassVar[int] = 3
    min_unique: ClassVar[int] = 4
    lm_method: ClassVar[str] = "lm_planar"
    consensus_subsets: ClassVar[int] = 80
    consensus_subset_cap: ClassVar[int | None] = None
    heights_known: ClassVar[bool] = True
    #: Dimensions of a waypoint's position the model estimates (x, y; the height is given).
    waypoint_dims: ClassVar[int] = 2

    def basis(self, rotation):
        rotation = np.asarray(rotation)
        out = np.zeros(rotation.shape[:-2] + (6, 3))
        out[..., :3, 0] = E_Z
        out[..., 3, 1] = 1.0
        out[..., 4, 2] = 1.0
        return out

    def project(self, rotation, translation):
        yaw = yaw_of(rotation)
        flat = np.array(translation, dtype=float)
        flat[..., 2] = 0.0
        return rz_batch(np.atleast_1d(yaw)).reshape(np.shape(rotation)), flat

    def retract(self, rotation, translation, delta):
        step = np.zeros((len(delta), 3))
        step[:, :2] = delta[:, 1:3]
        return np.matmul(rotation, rz_batch(delta[:, 0])), translation + step

    def jacobian(self, rotation, local, diff, dist):
        """[(l x R^T u)_z, u_x, u_y]: the full Jacobian times the constant basis written out."""
        unit, unit_local = unit_directions(rotation, diff, dist)
        lz = local[..., 0] * unit_local[..., 1] - local[..., 1] * unit_local[..., 0]  # (l x R^T u)_z
        return np.concatenate([lz[..., None], unit[..., :2]], axis=-1)

    def normalization(self, problem) -> Normalization:
        """Centroids with one shared vertical centre (the reference's mean height), so that
        T_z = 0 holds in normalised coordinates as in the world's."""
        return Normalization.for_problem(problem, shared_vertical=True)

    def to_value(self, rotation, translation):
        translation = np.asarray(translation, dtype=float)
        return np.array([yaw_of(rotation), translation[0], translation[1]])

    def from_values(self, values, key):
        v = values.atVector(key)
        return rz(wrap_angle(v[0])), np.array([v[1], v[2], 0.0])

    def parameter_values(self, rotation, translation) -> np.ndarray:
        return np.array([yaw_of(rotation), translation[0], translation[1]], dtype=float)

    def _weights(self, problem, data):
        base = np.ones(len(data.ranges)) if problem.sigma_m is None else data.weights
        return base / np.maximum(data.ranges, 1e-12) ** 2

    def initial_starts(self, problem, norm, data, params) -> Initialization:
        start_time = time.perf_counter()
        calibration = params.calibration
        weights = self._weights(problem, data)
        minima = yaw_minima(data.ref, data.local, data.ranges, weights, calibration, dims=2)[:LIFTED_MINIMA]
        starts = [Start(f"lifted_{k}", rz(m.psi), m.translation, m.bias, m.scale) for k, m in enumerate(minima)]
        ring = np.linspace(-np.pi, np.pi, self.yaw_ring, endpoint=False)
        t_ring, b_ring, k_ring, _ = lifted_given_yaw(data.ref, data.local, data.ranges, ring, weights, calibration, dims=2)
        starts += [Start(f"yaw_ring_{k}", rz(p), t, b, s) for k, (p, t, b, s) in enumerate(zip(ring, t_ring, b_ring, k_ring))]
        starts = near_starts(starts, MAX_START_DISTANCE)
        return Initialization(tuple(starts), "yaw_search", None, (), {"yaw_search": time.perf_counter() - start_time})

    def subset_solutions(self, ref, local, ranges, settings, with_bias):
        """The exact lifted yaw search of each subset; its two best minima per subset."""
        from fglocal.core.calibration import RangeCalibration

        rotations, translations = [], []
        for j in range(len(ranges)):
            for m in yaw_minima(ref[j], local[j], ranges[j], 1.0 / ranges[j] ** 2, RangeCalibration(bias=with_bias), dims=2, grid=360)[:2]:
                rotations.append(rz(m.psi))
                translations.append(m.translation)
        return np.array(rotations), np.array(translations)
