"""How to solve each agent: one parameter set for every model and option of the one pipeline."""

from __future__ import annotations

import dataclasses

from fglocal.core.calibration import RangeCalibration
from fglocal.core.checks import as_flag, as_positive, require
from fglocal.core.drift_spec import DriftSpec
from fglocal.core.options import Initializer, PolishEngine, Refiner, RobustLoss
from fglocal.errors import InputError
from fglocal.initialization.sdp import SdpSettings
from fglocal.models import Model, Pose6, get_model
from fglocal.pipeline.consensus import ConsensusSettings
from fglocal.pipeline.lm import RefineSettings
from fglocal.pipeline.regions import RegionSettings
from fglocal.pipeline.search import SearchSettings

#: What ``accuracy_m`` must be (SolveParams, PlanParams).
ACCURACY_WHAT = "a positive number of metres (the 95 % waypoint half-width needed)"


@dataclasses.dataclass(frozen=True)
class SolveParams:
    """How to solve each agent.

    Attributes:
        model: the pose model, a :class:`fglocal.models.Model` or its name ("6dof", "4dof", "planar").
        robust: None (least squares) or the m-estimator "huber", "cauchy", "tukey".
        robust_k: the m-estimator's scale in units of sigma (None: the 95 %-efficiency constant).
        estimate_bias: estimate one constant range offset b [m] per agent jointly.
        estimate_scale: estimate one range scale error k [-] per agent jointly
            (d = (1 + k) |p - x| + b; with ``estimate_bias`` both).
        ins_drift: None (one rigid transform per agent), or a :class:`fglocal.drift.DriftSpec`:
            the agent's trajectory becomes a chain of waypoint variables tied by its INS
            displacements (:mod:`fglocal.drift`); needs the ranges' times.
        outlier_sigma: a range whose residual exceeds this many sigma is an outlier (robust).
        one_sided: NLOS only lengthens a range, so only ranges *longer* than the fit by more than
            ``outlier_sigma`` are outliers (a short range is noise or a wrong fit, and is kept).
            Measured by ``scripts/bench_outliers.py`` against the two-sided test; False for two-sided.
        refit_inliers: after the robust fit, refit by least squares on the ranges not flagged
            (hard rejection, iterated; the reported estimate and covariance are that fit's).
        consensus: settings of the robust consensus initializer.
        init: 6 DOF: "sdp" (paper III-A/B), "linear" (unconstrained lifted least squares,
            N >= 16), or "auto" (SDP, falling back to linear when the SDP fails and N >= 16).
        refiner: "lm" (gtsam Levenberg-Marquardt) or "gradient_flow" (the paper's, for
            comparison; 6 DOF least squares only).
        sdp: relaxation settings.
        search: multi-start search settings (``enabled=False`` gives the paper's single SDP
            rounding + refinement).
        refine: Levenberg-Marquardt settings.
        region: settings of the likelihood-ratio 95 % regions (:mod:`fglocal.pipeline.regions`),
            or None for the Gaussian covariance alone.
        accuracy_m: the 95 % waypoint half-width the mission needs [m] (every waypoint, every world
            axis), or None: a solution beyond it is ``weak``, not ``ok``
            (:mod:`fglocal.pipeline.determination`).
    """

    model: Model = Pose6()  # or its name: normalised to the Model
    robust: RobustLoss | str | None = None  # a name is stored as the member
    robust_k: float | None = None
    estimate_bias: bool = False
    estimate_scale: bool = False
    ins_drift: DriftSpec | None = None
    outlier_sigma: float = 3.0
    one_sided: bool = True
    refit_inliers: bool = True
    consensus: ConsensusSettings = ConsensusSettings()
    init: Initializer | str = Initializer.AUTO  # a name is stored as the member
    refiner: Refiner | str = Refiner.LM
    sdp: SdpSettings = SdpSettings()
    search: SearchSettings = SearchSettings()
    refine: RefineSettings = RefineSettings()
    region: RegionSettings | None = RegionSettings()
    accuracy_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "model", get_model(self.model))
        for name in ("estimate_bias", "estimate_scale", "one_sided", "refit_inliers"):  # 'yes' and 'False' are not flags
            object.__setattr__(self, name, as_flag(getattr(self, name), name))
        for name, kind in (("consensus", ConsensusSettings), ("sdp", SdpSettings), ("search", SearchSettings), ("refine", RefineSettings)):
            require(getattr(self, name), kind, name, f"a fglocal {kind.__name__}")
        if self.region is not None:
            require(self.region, RegionSettings, "region", "a fglocal RegionSettings or None")
            level = self.region.level
            if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0.0 < level < 1.0:
                raise InputError(f"region.level must be a coverage strictly between 0 and 1 (0.95 for the 95 % region), got {level!r}")
        object.__setattr__(self, "outlier_sigma", as_positive(self.outlier_sigma, "outlier_sigma", "a positive number of sigmas"))
        if self.accuracy_m is not None:
            object.__setattr__(self, "accuracy_m", as_positive(self.accuracy_m, "accuracy_m", ACCURACY_WHAT))
        if self.robust_k is not None:
            object.__setattr__(self, "robust_k", as_positive(self.robust_k, "robust_k", "a positive number of sigmas"))
        object.__setattr__(self, "init", Initializer.parse(self.init, "init"))
        object.__setattr__(self, "refiner", Refiner.parse(self.refiner, "refiner"))
        PolishEngine.parse(self.search.polish_engine, "search.polish_engine")
        if self.robust is not None:
            object.__setattr__(self, "robust", RobustLoss.parse(self.robust, "robust", " (or None)"))
        if self.ins_drift is not None and not isinstance(self.ins_drift, DriftSpec):
            raise InputError(f"ins_drift must be None or a fglocal.DriftSpec (parse a spec with fglocal.DriftSpec.parse), got {type(self.ins_drift).__name__}")
        if self.refiner == "gradient_flow" and (not isinstance(self.model, Pose6) or self.robust is not None or self.calibration
                                                or self.ins_drift is not None):
            raise InputError("the gradient-flow refiner is the paper's 6-DOF least-squares comparison; "
                             "drop --refiner gradient_flow, or drop --model/--robust/--estimate-bias/--estimate-scale/--ins-drift")

    @property
    def calibration(self) -> RangeCalibration:
        """The range calibration unknowns estimated with the pose (bias, scale)."""
        return RangeCalibration(bias=self.estimate_bias, scale=self.estimate_scale)

    @property
    def dof(self) -> int:
        """Unknowns per agent: the model's, plus one for each calibration unknown (bias, scale)."""
        return self.model.dof + self.calibration.count

    @property
    def min_solvable(self) -> int:
        return self.model.min_solvable + self.calibration.count

    @property
    def min_unique(self) -> int:
        return self.model.min_unique + self.calibration.count

    @property
    def robust_k_sigma(self) -> float | None:
        from fglocal.pipeline.robust import ESTIMATOR_K

        return None if self.robust is None else (self.robust_k or ESTIMATOR_K[self.robust])
