"""The :class:`Model` interface: what the one pipeline needs to know about a pose model.

A model is the set of transforms ``p_world = R p_local + T`` an agent's frame may take (every
rotation for 6 DOF; rotations about the vertical for the gravity-aligned 4-DOF model) and a
parameterisation of it by ``dof`` numbers. Everything generic is written once here, in terms of
the model's *basis*: the 6 x dof matrix B(R) that maps a step delta of the model's own parameters
to the full perturbation (omega, dt)

    R' = R Exp(B_omega delta),   T' = T + B_t delta      (omega in the local frame, dt in world axes).

The same step is the tangent of the model's gtsam variable (``Pose3`` for 6 DOF, whose
retraction is T + R v, so B_t = [0 R]; a Vector [psi, T] for 4 DOF, additive), so one formula
gives the factors' Jacobians, the batched screening's steps, the Fisher information and the map
of a covariance to gtsam's 6x6 right-tangent shape.

Range k with p_k = R l_k + T and unit direction u_k = (p_k - x_k) / |p_k - x_k| has the full
Jacobian row [ (l_k x (R^T u_k))^T, u_k^T ] in (omega, dt) (paper Sec. III-C: d|p - x| = u^T dp,
dp = R (omega x l) + dt), and the model's row is that row times B(R).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from fglocal.core.measurement import full_jacobian
from fglocal.core.normalization import Normalization, NormalizedData
from fglocal.core.so3 import skew

if TYPE_CHECKING:
    import gtsam

    from fglocal.core.findings import Finding
    from fglocal.core.problem import RangeProblem
    from fglocal.initialization.starts import Initialization

@dataclasses.dataclass(frozen=True)
class Model(abc.ABC):
    """A pose model. Subclasses set the class attributes and implement the abstract methods.

    Class attributes:
        name: the model's name on the command line and in reports ("6dof", "4dof").
        title: what it is in two words ("full pose", "gravity-aligned").
        dof: number of pose parameters.
        parameter_names: names of the parameters, in the order of the basis columns.
        unknowns: the unknowns in words, for messages ("R and T").
        min_solvable: fewest ranges that can be solved at all (finitely many solutions).
        min_unique: fewest ranges that generically determine the pose uniquely.
        waypoint_dims: the free dimensions of a waypoint's world position (3; 2 when heights are
            known): the degrees of freedom of its profile likelihood-ratio region.
        lm_method: the refinement record's method name for gtsam LM on this model.
        consensus_subsets: random subsets the robust consensus draws by default.
        consensus_subset_cap: None: subsets of the minimal size; else N // 3 ranges clamped to
            [min_unique, cap] (:class:`fglocal.pipeline.consensus.ConsensusSettings`).
        heights_known: the model takes the heights as given (world z = local z): no mirror about
            a plane exists and planar data need no warning.
        ins_attitude: the INS attitude the model's drift chain takes from the CSV: "quaternion"
            (local_qw..local_qz, a full rotation) or "yaw" (local_yaw_deg, the yaw models).
        factor_columns: the columns of :func:`fglocal.factors.range_kernel.range_terms`
            ([l x R^T u, R^T u, u] per range) that make :meth:`jacobian` (the compiled factor's).
    """

    name: ClassVar[str]
    title: ClassVar[str]
    dof: ClassVar[int]
    parameter_names: ClassVar[tuple[str, ...]]
    unknowns: ClassVar[str]
    min_solvable: ClassVar[int]
    min_unique: ClassVar[int]
    waypoint_dims: ClassVar[int] = 3
    lm_method: ClassVar[str] = "lm"
    consensus_subsets: ClassVar[int] = 300
    consensus_subset_cap: ClassVar[int | None] = None
    heights_known: ClassVar[bool] = False
    ins_attitude: ClassVar[str] = "yaw"
    factor_columns: ClassVar[tuple[int, ...]]

    # --- the parameterisation ---------------------------------------------------------------------

    @abc.abstractmethod
    def basis(self, rotation: np.ndarray) -> np.ndarray:
        """(6, dof), or (K, 6, dof) for (K, 3, 3) rotations: a parameter step -> (omega local, dt world)."""

    @abc.abstractmethod
    def project(self, rotation: np.ndarray, translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's pose nearest (rotation, translation) (identity for 6 DOF); batched like :meth:`basis`."""

    def retract(self, rotation: np.ndarray, translation: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R Exp(B_omega delta), T + B_t delta) for a batch (K, 3, 3), (K, 3), (K, dof)."""
        from fglocal.core.so3 import exp_map

        basis = self.basis(rotation)
        step = np.einsum("kij,kj->ki", basis, delta)
        return np.matmul(rotation, exp_map(step[:, :3])), translation + step[:, 3:]

    def jacobian(self, rotation: np.ndarray, local: np.ndarray, diff: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """(.., N, dof) Jacobian of the ranges with respect to the model's parameters: the full
        Jacobian times the basis (models override it with the product written out, which is the
        same numbers without the batched matmul; ``tests/test_models.py`` checks both)."""
        return np.matmul(full_jacobian(rotation, local, diff, dist), self.basis(rotation))

    def parameter_values(self, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray | None:
        """The estimate's coordinates in the model's parameters, where they are absolute ([yaw, T]
        for the yaw models); None when the parameters are only tangent steps (6 DOF)."""
        return None

    def normalization(self, problem: RangeProblem) -> Normalization:
        """The centring and scaling the pipeline uses for this model's problem."""
        return Normalization.for_problem(problem)

    # --- covariances --------------------------------------------------------------------------------

    def world_parameter_map(self, rotation: np.ndarray, local_centre: np.ndarray) -> np.ndarray:
        """(dof, dof) M with delta_world = M delta_centred: the same step of the pose held in
        centred coordinates (T' = R c_local + T - c_world) expressed at world_T_local.

        T = T' - R c_local + c_world, so a rotation step omega moves T by R (c_local x omega).
        """
        basis = self.basis(rotation)
        b_omega, b_t = basis[:3], basis[3:]
        shift = rotation @ skew(local_centre) @ b_omega  # R [c_l]x B_omega
        return np.eye(self.dof) + np.linalg.pinv(b_t) @ shift

    def pose_covariance(self, rotation: np.ndarray, covariance: np.ndarray) -> np.ndarray:
        """gtsam's 6x6 right-tangent covariance of world_T_local ([omega rad, v m], local axes)
        from the covariance of the model's parameters at world_T_local: G C G^T, G = [B_omega; R^T B_t]."""
        basis = self.basis(rotation)
        g = np.vstack([basis[:3], rotation.T @ basis[3:]])
        return g @ covariance @ g.T

    # --- gtsam --------------------------------------------------------------------------------------

    @abc.abstractmethod
    def to_value(self, rotation: np.ndarray, translation: np.ndarray):
        """The gtsam value (Pose3, or a numpy vector) holding this pose."""

    @abc.abstractmethod
    def from_values(self, values: gtsam.Values, key: int) -> tuple[np.ndarray, np.ndarray]:
        """(rotation, translation) of the model's variable at ``key``."""

    # --- starting values and geometry ---------------------------------------------------------------

    @abc.abstractmethod
    def initial_starts(self, problem: RangeProblem, norm: Normalization, data: NormalizedData, params) -> Initialization:
        """The model's own starting values for the search (normalised coordinates), with diagnostics;
        ``data`` is the problem in ``norm``'s units (an evenly spaced subset of it on huge problems)."""

    def subset_solutions(self, ref: np.ndarray, local: np.ndarray, ranges: np.ndarray, settings, with_bias: bool) -> tuple[np.ndarray, np.ndarray] | None:
        """The robust consensus's exact solve of K subsets (normalised data (K, n, 3), (K, n, 3), (K, n)),
        where the model has one (the yaw models: the lifted yaw search); rotations (M, 3, 3) and
        translations (M, 3). None: the consensus screens random starts instead
        (:func:`fglocal.pipeline.consensus.screened_subset_solutions`)."""
        return None

    def line_findings(self, problem: RangeProblem, rotation: np.ndarray, shapes, fisher_full_rank: bool) -> list[Finding]:
        """Findings about straight-line trajectories (exact lines), worded for the model."""
        return []

    @property
    def uses_lifted_system(self) -> bool:
        """True when the model starts from the paper's 16-unknown lifted system (its rank is a finding)."""
        return False

    def describe(self) -> str:
        return f"{self.name} ({self.title}): {self.unknowns}, {self.dof} unknowns"
