"""The between-factors of an INS drift chain, for any pose model.

A waypoint variable holds the model's variable (:meth:`fglocal.models.base.Model.to_value`) for
the agent's INS frame *re-centred at the waypoint*: rotation R_i = world_R_local at the waypoint's
time and translation t_i = R_i s(l_i) + T_i, where s(l) is the part of the INS point l the frame's
translation can absorb (all of it for 4 and 6 DOF; the horizontal part for the planar model, whose
heights are given). So t_i is the agent's world position at the waypoint (its horizontal position
for the planar model), the ranges tied to the waypoint are the model's own range factors with
lever arms o_k = l_k - s(l_i) (:func:`fglocal.factors.model.model_range_factor`), and a rigid frame
has R_j = R_i and t_j = t_i + R_i dl with dl = s(l_j) - s(l_i) the INS displacement. The
between-factor measures exactly that departure,

    e = [ rotation of R_i^T R_j ;  R_i^T (t_j - t_i) - dl ]      (rotation first, translation in local axes),

so a drift of the frame's heading at waypoint i rotates every later INS displacement about the
agent's position there, which is how a heading error of an INS propagates.

* 6 DOF: ``gtsam.BetweenFactorPose3`` with the measurement Pose3(I, dl) (its error is the above to
  first order, in the tangent [omega, v]).
* yaw models (4 DOF, planar; variables [psi, t]): :func:`yaw_between_factor`, a ``CustomFactor``
  with e = [wrap(psi_j - psi_i), Rz(psi_i)^T (t_j - t_i) - dl] and analytic Jacobians.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np


def yaw_between_factor(key_i: int, key_j: int, displacement: np.ndarray, noise) -> gtsam.CustomFactor:
    """Between two waypoints [psi, t] (t of 2 or 3 dimensions): e = [wrap(psi_j - psi_i), Rz(psi_i)^T (t_j - t_i) - dl].

    Jacobians: de/dpsi_i = [-1; dRz^T/dpsi (t_j - t_i)], de/dt_i = -Rz^T, de/dpsi_j = [1; 0], de/dt_j = Rz^T
    (Rz^T acting on the horizontal components; a vertical one passes unchanged).
    """
    dl = np.asarray(displacement, dtype=float)
    dims = len(dl)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        vi, vj = values.atVector(key_i), values.atVector(key_j)
        c, s = math.cos(vi[0]), math.sin(vi[0])  # scalars: math, a third of numpy's call cost per factor
        rt = np.eye(dims)
        rt[:2, :2] = [[c, s], [-s, c]]  # Rz(psi_i)^T on the horizontal part
        delta = vj[1:] - vi[1:]
        if jacobians is not None:
            jac_i = np.zeros((1 + dims, 1 + dims))
            jac_i[0, 0] = -1.0
            jac_i[1:3, 0] = np.array([[-s, c], [-c, -s]]) @ delta[:2]
            jac_i[1:, 1:] = -rt
            jac_j = np.zeros((1 + dims, 1 + dims))
            jac_j[0, 0] = 1.0
            jac_j[1:, 1:] = rt
            jacobians[0], jacobians[1] = jac_i, jac_j
        turn = vj[0] - vi[0]
        return np.concatenate([[math.atan2(math.sin(turn), math.cos(turn))], rt @ delta - dl])  # wrap_angle, on a scalar

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def pose3_between_factor(key_i: int, key_j: int, displacement: np.ndarray, noise) -> gtsam.BetweenFactorPose3:
    """Between two 6-DOF waypoints: gtsam's BetweenFactorPose3 measuring Pose3(I, dl)."""
    return gtsam.BetweenFactorPose3(key_i, key_j, gtsam.Pose3(gtsam.Rot3(), np.asarray(displacement, dtype=float)), noise)


def between_noise(rotation_sigma_rad: float, rotation_dims: int, translation_sigma_m: float, translation_dims: int, lateral: float = 1.0,
                  body_axes: np.ndarray | None = None) -> gtsam.noiseModel.Base:
    """The between-factor's Gaussian noise over [rotation (rotation_dims), translation (translation_dims)].

    Translation: ``translation_sigma_m`` on every axis; with ``body_axes`` (local_R_body, 3x3, of the
    waypoint) and ``lateral`` != 1 the along-track (body x) sigma stays and the other axes get
    ``lateral`` times it: C = A diag(s^2, (lateral s)^2, ...) A^T in local axes (A restricted to the
    translation's dimensions, the horizontal plane for the planar model).
    """
    if body_axes is None or lateral == 1.0:
        return gtsam.noiseModel.Diagonal.Sigmas(np.array([rotation_sigma_rad] * rotation_dims + [translation_sigma_m] * translation_dims))
    axes = np.asarray(body_axes, dtype=float)[:translation_dims, :translation_dims]
    variances = np.full(translation_dims, (lateral * translation_sigma_m) ** 2)
    variances[0] = translation_sigma_m**2
    covariance = np.zeros((rotation_dims + translation_dims,) * 2)
    covariance[:rotation_dims, :rotation_dims] = np.eye(rotation_dims) * rotation_sigma_rad**2
    covariance[rotation_dims:, rotation_dims:] = axes @ np.diag(variances) @ axes.T
    return gtsam.noiseModel.Gaussian.Covariance(covariance)
