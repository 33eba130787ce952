"""The Cramer-Rao lower bound of (R, T) for a given geometry and noise, and NEES.

Parametrisation: gtsam's right tangent of ``world_T_local``, ``world_T_local * Exp(xi)`` with
``xi = [omega rad, v m]`` in the local frame (the same space as ``AgentResult.covariance``).
For range k with p_k = R l_k + T and u_k = (p_k - x_k) / |p_k - x_k| the Jacobian row is

    d r_k / d xi = [ (l_k x (R^T u_k))^T ,  (R^T u_k)^T ],

the Fisher information of Gaussian ranges is I = J^T diag(1 / sigma_k^2) J, and the CRLB of any
unbiased estimator of xi is I^-1 (= sigma^2 (J^T J)^-1 for a common sigma).

Derived bounds, all to first order:
    translation:   T_hat = T + R v, so Cov(T_hat) >= R C_vv R^T (world axes); RMS bound
                   sqrt(trace C_vv) [m].
    rotation:      the error angle is |omega|, so E|omega|^2 >= trace C_ww; RMS bound [rad].
    direction of T (the paper's eq. relativ error angle, arccos(T_hat . T / |T_hat||T|)):
                   delta method, angle = |P dT| / |T| with P = I - t t^T, t = T / |T|, so
                   E angle^2 >= trace(P C_T P) / |T|^2.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core.checks import as_array, require_problem
from fglocal.core.measurement import pose3_rows, range_geometry, unit_vectors
from fglocal.core.problem import RangeProblem
from fglocal.errors import InputError

#: Fisher information whose smallest eigenvalue is below this fraction of its largest is
#: treated as singular (the bound is then infinite).
SINGULAR_RELATIVE_TOL = 1e-14
#: Fixed standard-normal draws for the expected mean direction error under the bound.
_MEAN_DIRECTION_SAMPLES = np.random.default_rng(20260101).standard_normal((4096, 2))


def range_jacobian(world_R_local: np.ndarray, world_t_local: np.ndarray, ref_position_m: np.ndarray, local_position_m: np.ndarray) -> np.ndarray:
    """(N, 6) Jacobian of the true ranges wrt the right-tangent xi = [omega, v] of world_T_local."""
    rot = np.asarray(world_R_local, dtype=float)
    local = np.asarray(local_position_m, dtype=float)
    diff, dist = range_geometry(rot, np.asarray(world_t_local, dtype=float), np.asarray(ref_position_m, dtype=float), local)
    return pose3_rows(rot, local, unit_vectors(diff, dist))  # the measurement model's row


def fisher_information_m(world_R_local, world_t_local, ref_position_m, local_position_m, sigma_m) -> np.ndarray:
    """6x6 Fisher information of xi = [omega rad, v m] for ranges with noise ``sigma_m`` [m]
    (scalar or one per range)."""
    jac = range_jacobian(world_R_local, world_t_local, ref_position_m, local_position_m)
    sigma = np.broadcast_to(np.asarray(sigma_m, dtype=float), (len(jac),))
    if not np.all(sigma > 0):
        raise InputError("sigma_m must be positive [m] for a Cramer-Rao bound; noiseless ranges have no bound")
    weighted = jac / sigma[:, None]
    return weighted.T @ weighted


@dataclasses.dataclass(frozen=True)
class CramerRaoBound:
    """Lower bounds on the error of any unbiased estimate of ``world_T_local``.

    Attributes:
        covariance: 6x6 bound I^-1 on xi = [omega rad, v m] (right tangent, local axes); all
            inf when the Fisher information is singular.
        translation_covariance_world_m2: 3x3 bound R C_vv R^T on T in world axes [m^2].
        translation_rms_m: sqrt(trace C_vv), bound on the RMS translation error [m].
        rotation_rms_rad: sqrt(trace C_ww), bound on the RMS rotation angle [rad].
        direction_rms_rad: bound on the RMS direction error of T [rad] (delta method).
        direction_mean_rad: mean of that direction error if the estimate were Gaussian with the
            bound as covariance [rad] (what the paper's mean curves compare against).
        singular: True when the geometry leaves some direction of xi undetermined.
    """

    covariance: np.ndarray
    translation_covariance_world_m2: np.ndarray
    translation_rms_m: float
    rotation_rms_rad: float
    direction_rms_rad: float
    direction_mean_rad: float
    singular: bool

    @property
    def rotation_rms_deg(self) -> float:
        return float(np.degrees(self.rotation_rms_rad))

    @property
    def direction_rms_deg(self) -> float:
        return float(np.degrees(self.direction_rms_rad))


def cramer_rao_bound(world_R_local, world_t_local, ref_position_m, local_position_m, sigma_m) -> CramerRaoBound:
    """The CRLB of (R, T) at the true transform for this geometry and noise (see module doc).

    Args:
        world_R_local: (3, 3) rotation; world_t_local: (3,) translation [m].
        ref_position_m, local_position_m: (N, 3) positions [m]; sigma_m: one positive range sigma [m] or (N,).

    Raises:
        InputError: an argument of the wrong type or shape (named).
    """
    rot = as_array(world_R_local, "world_R_local", (3, 3), "a rotation matrix")
    t = as_array(world_t_local, "world_t_local", (3,), "a translation [m]")
    ref_position_m = as_array(ref_position_m, "ref_position_m", (None, 3), "positions [m]")
    local_position_m = as_array(local_position_m, "local_position_m", (len(ref_position_m), 3), "positions [m], one per reference position")
    sigma = as_array(sigma_m, "sigma_m", (None,) if np.ndim(sigma_m) else (), "range sigmas [m]")
    if np.any(sigma <= 0) or (sigma.ndim == 1 and sigma.shape != (len(ref_position_m),)):
        raise InputError(f"sigma_m must be one positive range sigma [m] or one per range ({len(ref_position_m)}), got {sigma_m!r}"[:200])
    sigma_m = sigma
    info = fisher_information_m(rot, t, ref_position_m, local_position_m, sigma_m)
    # Scale rotation and translation to comparable units before judging singularity: lever arms
    # of 1e3 m make the raw blocks differ by 1e6.
    d = 1.0 / np.sqrt(np.maximum(np.diagonal(info), 1e-300))
    scaled = info * d[:, None] * d[None, :]
    eig = np.linalg.eigvalsh(scaled)
    if eig[0] <= SINGULAR_RELATIVE_TOL * eig[-1]:
        return singular_bound()
    cov = d[:, None] * np.linalg.inv(scaled) * d[None, :]
    return bound_from_covariance(rot, t, cov)


def singular_bound() -> CramerRaoBound:
    """The bound of a geometry that leaves some direction undetermined: infinite."""
    inf = np.full((6, 6), np.inf)
    return CramerRaoBound(inf, np.full((3, 3), np.inf), np.inf, np.inf, np.inf, np.inf, True)


def bound_from_covariance(world_R_local, world_t_local, covariance) -> CramerRaoBound:
    """The derived bounds (see the module docstring) of a 6x6 bound ``covariance`` on xi = [omega, v]
    at the true transform; a model with fewer unknowns gives a singular 6x6 (its pose covariance in
    gtsam's shape, :meth:`fglocal.models.base.Model.pose_covariance`), which is fine here."""
    rot, t = np.asarray(world_R_local, dtype=float), np.asarray(world_t_local, dtype=float)
    cov = np.asarray(covariance, dtype=float)
    cov = (cov + cov.T) / 2.0
    cov_t = rot @ cov[3:, 3:] @ rot.T
    norm_t = float(np.linalg.norm(t))
    if norm_t > 0:
        unit = t / norm_t
        proj = np.eye(3) - np.outer(unit, unit)
        cov_dir = proj @ cov_t @ proj / norm_t**2
        direction_rms = float(np.sqrt(max(np.trace(cov_dir), 0.0)))
        # The perpendicular error lives in a plane: two eigenvalues of cov_dir (the third is 0).
        top = np.clip(np.linalg.eigvalsh(cov_dir)[1:], 0.0, None)
        direction_mean = float(np.mean(np.sqrt(_MEAN_DIRECTION_SAMPLES**2 @ top)))
    else:
        direction_rms = direction_mean = np.inf
    return CramerRaoBound(
        covariance=cov, translation_covariance_world_m2=cov_t,
        translation_rms_m=float(np.sqrt(np.trace(cov[3:, 3:]))), rotation_rms_rad=float(np.sqrt(np.trace(cov[:3, :3]))),
        direction_rms_rad=direction_rms, direction_mean_rad=direction_mean, singular=False,
    )


def model_crlb(problem: RangeProblem, world_R_local, world_t_local, model, calibration, bias_m: float = 0.0, scale: float = 0.0) -> CramerRaoBound:
    """The bound for ``model``'s unknowns and the free ``calibration`` (the range bias / scale, at
    their true values): sigma^2 (J^T J)^-1 of the measurement model by gtsam marginals on the
    noise-free graph (as planning predicts), its pose block in gtsam's 6x6 shape."""
    from fglocal.pipeline.refine import AgentGraph

    if problem.sigma_m is None:
        raise InputError(f"agent {problem.agent!r}: the Cramer-Rao bound needs the range noise; set sigma_m")
    try:
        pose = AgentGraph(problem, model, problem.sigma_m, calibration=calibration).covariances(world_R_local, world_t_local, bias_m, scale=scale).pose
    except RuntimeError:  # gtsam: an indeterminant system, the geometry leaves a direction free
        return singular_bound()
    return bound_from_covariance(world_R_local, world_t_local, pose)


def problem_crlb(problem: RangeProblem, world_R_local, world_t_local) -> CramerRaoBound:
    """:func:`cramer_rao_bound` for a problem's geometry and its ``sigma_m``."""
    require_problem(problem, "problem_crlb")
    if problem.sigma_m is None:
        raise InputError(f"agent {problem.agent!r}: the Cramer-Rao bound needs the range noise; set sigma_m")
    return cramer_rao_bound(world_R_local, world_t_local, problem.ref_position_m, problem.local_position_m, problem.sigma_m)


def pose_error_xi(true_R, true_t, estimate_R, estimate_t) -> np.ndarray:
    """xi = Logmap(truth^-1 * estimate): the estimate's error in the right tangent at the truth."""
    import gtsam

    truth = gtsam.Pose3(gtsam.Rot3(np.asarray(true_R, dtype=float)), np.asarray(true_t, dtype=float))
    estimate = gtsam.Pose3(gtsam.Rot3(np.asarray(estimate_R, dtype=float)), np.asarray(estimate_t, dtype=float))
    return np.asarray(gtsam.Pose3.Logmap(truth.between(estimate)))


def nees(err_xi: np.ndarray, covariance: np.ndarray) -> float:
    """Normalised estimation error squared err^T C^-1 err (chi-square with d dof when C is honest).

    Args:
        err_xi: (d,) error in the right tangent [rad, m] (d = 6), or in a model's own parameters
            ([yaw, T] of the 4-DOF model: d = 4); covariance: (d, d), same order.
    """
    err = as_array(err_xi, "err_xi", (None,), "an error vector (the 6-DOF tangent [omega rad, v m], or a model's parameters)")
    cov = as_array(covariance, "covariance", (len(err), len(err)), "a covariance in the same coordinates")
    # Solve in scaled units (see cramer_rao_bound): rotation [rad] and translation [m] blocks differ by 1e6.
    d = 1.0 / np.sqrt(np.maximum(np.diagonal(cov), 1e-300))
    scaled_err = err * d
    return float(scaled_err @ np.linalg.solve(cov * d[:, None] * d[None, :], scaled_err))


def direction_error_rad(true_t, estimate_t) -> float:
    """The paper's direction error arccos(T_hat . T / (|T_hat| |T|)) [rad] (eq. relativ error angle)."""
    a = np.asarray(true_t, dtype=float)
    b = np.asarray(estimate_t, dtype=float)
    # atan2(|a x b|, a . b) equals the arccos but keeps its precision for small angles.
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b))
