"""Pre-flight planning: how well will a planned pair of trajectories localize?

Input: the measurement CSV without the ``range`` column (``t, agent, ref_x, ref_y, ref_z,
local_x, local_y, local_z[, sigma]``, read by :func:`fglocal.io.csv_files.read_trajectories_csv`).
The ranges the flight would measure are computed from an assumed transform (``yaw_deg``,
``pitch_deg``, ``roll_deg``, ``translation_m``; the identity by default), noise-free. At that
geometry, with the pipeline's own stages:

* the predicted covariance is the Cramer-Rao bound sigma^2 (J^T J)^-1 of the model's unknowns
  (any model, with or without a range bias), computed by gtsam marginals on the noise-free graph
  (:class:`fglocal.pipeline.refine.AgentGraph`; residuals are zero, so the marginal is exactly
  (J^T W J)^-1), reported in the same 6x6 right-tangent shape as ``solve``;
* the observability verdict is :func:`fglocal.pipeline.observability.assess`;
* each waypoint's contribution: its leverage h_k = j_k^T C j_k (whitened; the leverages sum to
  the number of unknowns, so h_k / dof is its share of the information) and the RMS predicted
  waypoint sigma if it were dropped, by the rank-one downdate
  C_-k = C + C j_k j_k^T C / (1 - h_k) (infinite when h_k = 1: the geometry needs that waypoint).

The Gaussian bound understates the uncertainty where the likelihood is not Gaussian (long curved
valleys, a mirror), so the plan also predicts the honest 95 % region by the same method the solve
uses: ``region_trials`` seeded noisy draws of the ranges at the assumed transform, each solved by
the whole pipeline (:func:`fglocal.pipeline.solve.solve_rigid`), give the distribution of the
region's size (median and 90th percentile over draws of the median waypoint half-width per world
axis), the fraction of draws whose region is not Gaussian, and the fraction that come out
ambiguous.

A planner comparing candidates reads one number first: the RMS over waypoints of the predicted
1-sigma world position error (``rms_waypoint_sigma_m``); several files are ranked by it, and an
unobservable geometry ranks last.
"""

from __future__ import annotations

import dataclasses
import functools

import gtsam
import numpy as np

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.checks import as_array, as_flag, as_positive, as_real
from fglocal.core.drift_spec import DriftSpec
from fglocal.core.findings import Code, Finding
from fglocal.core.measurement import range_geometry
from fglocal.core.options import RobustLoss
from fglocal.core.problem import MAX_ABS_COORDINATE_M, RangeProblem, Trajectories
from fglocal.core.so3 import geodesic_angle_rad, rotation_from_yaw_pitch_roll_deg, skew
from fglocal.drift.chain import solve_drift
from fglocal.errors import InputError
from fglocal.models import Model, Pose6, get_model
from fglocal.pipeline.determination import weak_findings
from fglocal.pipeline.observability import assess
from fglocal.pipeline.params import ACCURACY_WHAT, SolveParams
from fglocal.pipeline.refine import AgentGraph
from fglocal.pipeline.result import AgentResult, CalibrationPart, DiagnosticsPart, FitPart, PosePart, Prediction, Status, UncertaintyPart
from fglocal.pipeline.status import decide_status
from fglocal.pipeline.uncertainty import world_sigmas

#: Largest number of noisy draws for the region prediction (each is one full solve).
MAX_REGION_TRIALS = 1000
#: The plan's verdict follows what happens in more than this fraction of its solved draws.
MOST = 0.5
#: Separates the region prediction's random stream from any other use of the seed.
PREDICTION_STREAM = 11


@dataclasses.dataclass(frozen=True)
class PlanParams:
    """Attributes:
        sigma_m: range noise standard deviation [m]; None to take the file's sigma column.
        model: the pose model to plan for (a :class:`fglocal.models.Model` or its name).
        yaw_deg, pitch_deg, roll_deg: assumed world_R_local = Rz(yaw) Ry(pitch) Rx(roll) [deg]
            (the model must be able to take it: 4 DOF needs pitch and roll 0).
        translation_m: assumed world_t_local [m].
        estimate_bias: plan for a jointly estimated range bias b (one more unknown).
        estimate_scale: plan for a jointly estimated range scale error k (one more unknown;
            d = (1 + k) |p - x| + b, planned at k = 0).
        region_trials: noisy draws solved to predict the 95 % region (0: the Gaussian bound only).
        seed: of those draws.
        accuracy_m: the 95 % waypoint half-width the mission needs [m], or None: a plan predicted
            beyond it is ``weak`` (as ``SolveParams.accuracy_m``).
        robust: None, or the m-estimator the flight's ranges will be solved with: the noisy draws
            are solved by the robust pipeline (consensus, m-estimator, rejection, least-squares
            refit on the inliers), so the region predicted is the robust solve's, and the share of
            Gaussian ranges its outlier test flags (its false alarms) is reported. The Gaussian
            bound is unchanged: the refit on the inliers is least squares.
        ins_drift: None (one rigid frame), or the :class:`fglocal.core.drift_spec.DriftSpec` the flight
            will be solved with: the prediction is the drift chain's (:func:`plan_drift`).
    """

    sigma_m: float | None = None
    model: Model = Pose6()  # or its name: normalised to the Model
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    translation_m: tuple = (0.0, 0.0, 0.0)
    estimate_bias: bool = False
    estimate_scale: bool = False
    region_trials: int = 20
    seed: int = 0
    accuracy_m: float | None = None
    robust: RobustLoss | str | None = None
    ins_drift: DriftSpec | None = None

    def __post_init__(self) -> None:
        if self.ins_drift is not None and not isinstance(self.ins_drift, DriftSpec):
            raise InputError(f"ins_drift must be None or a fglocal.DriftSpec (parse a spec with fglocal.DriftSpec.parse), got {type(self.ins_drift).__name__}")
        model = get_model(self.model)
        if self.robust is not None:
            object.__setattr__(self, "robust", RobustLoss.parse(self.robust, "robust", " (or None)"))
        object.__setattr__(self, "model", model)
        for name in ("yaw_deg", "pitch_deg", "roll_deg"):
            object.__setattr__(self, name, as_real(getattr(self, name), name, "an angle in degrees"))
        translation = as_array(self.translation_m, "translation_m", (3,), "metres (x, y, z)")
        if np.max(np.abs(translation)) > MAX_ABS_COORDINATE_M:
            raise InputError(f"--translation {','.join(f'{v:g}' for v in translation)}: beyond {MAX_ABS_COORDINATE_M:.0e} m; "
                             "give the assumed world_t_local in metres in a local or UTM frame")
        object.__setattr__(self, "translation_m", tuple(float(v) for v in translation))
        object.__setattr__(self, "estimate_bias", as_flag(self.estimate_bias, "estimate_bias"))
        if self.accuracy_m is not None:
            object.__setattr__(self, "accuracy_m", as_positive(self.accuracy_m, "accuracy_m", ACCURACY_WHAT))
        projected, _ = model.project(self.world_R_local, np.asarray(self.translation_m, dtype=float))
        if geodesic_angle_rad(projected, self.world_R_local) > 1e-9:
            raise InputError(f"--model {model.name} ({model.title}: {model.unknowns}) cannot take the assumed rotation (pitch {self.pitch_deg:g}, roll {self.roll_deg:g} deg): "
                             "drop --pitch-deg/--roll-deg or use --model 6dof")
        if self.sigma_m is not None and not (np.isfinite(self.sigma_m) and self.sigma_m > 0):
            raise InputError(f"sigma_m must be a positive number of metres, got {self.sigma_m!r}")
        if not isinstance(self.region_trials, int) or isinstance(self.region_trials, bool) or not 0 <= self.region_trials <= MAX_REGION_TRIALS:
            raise InputError(f"region_trials must be a whole number from 0 (off) to {MAX_REGION_TRIALS}, got {self.region_trials!r}")

    @property
    def world_R_local(self) -> np.ndarray:
        return rotation_from_yaw_pitch_roll_deg(self.yaw_deg, self.pitch_deg, self.roll_deg)

    @property
    def solve_params(self) -> SolveParams:
        """The pipeline's settings for this plan's model and range calibration."""
        return SolveParams(model=self.model, estimate_bias=self.estimate_bias, estimate_scale=self.estimate_scale, accuracy_m=self.accuracy_m,
                           robust=self.robust, ins_drift=self.ins_drift)


def predict_region(problem: RangeProblem, params: PlanParams) -> dict:
    """The 95 % region's predicted size: ``params.region_trials`` noisy draws of the noise-free
    ``problem``'s ranges (its sigma), each solved by the whole pipeline (see the module docstring)."""
    from fglocal.errors import ProblemError, SolverError
    from fglocal.pipeline.solve import solve_rigid

    rng = np.random.default_rng([params.seed, PREDICTION_STREAM])
    solve_params = params.solve_params
    sigma = np.asarray(problem.sigma_m, dtype=float)  # a plan always has one
    widths, largest, non_gaussian, ambiguous, weak, short, solved, flagged = [], [], 0, 0, 0, 0, 0, []
    for _ in range(params.region_trials):
        noisy = np.abs(problem.range_m + sigma * rng.standard_normal(problem.num_measurements))
        try:
            drawn = dataclasses.replace(problem, range_m=noisy)
            result = solve_rigid(drawn, solve_params) if params.ins_drift is None else solve_drift(drawn, solve_params)
        except (ProblemError, SolverError):
            continue
        solved += 1
        if result.outliers is not None:
            flagged.append(float(np.mean(result.outliers)))
        ambiguous += result.status == Status.AMBIGUOUS
        weak += any(f.code == Code.WEAK_REGION for f in result.findings)
        short += any(f.code == Code.ACCURACY_NOT_MET for f in result.findings)
        if result.region is not None:
            extents = result.region.waypoint_extents_m()
            widths.append(np.median(extents, axis=0))
            largest.append(float(extents[:, :params.model.waypoint_dims].max()))
            non_gaussian += not result.region.gaussian_consistent
    spread = np.array(widths) if widths else np.full((1, 3), np.nan)
    return {"trials": params.region_trials, "solved": solved, "with_region": len(widths),
            "waypoint_half_width_m": {"median": np.median(spread, axis=0), "p90": np.percentile(spread, 90, axis=0)},
            "largest_waypoint_half_width_m": {"median": float(np.median(largest)) if largest else None},
            "non_gaussian_fraction": non_gaussian / len(widths) if widths else None,
            "ambiguous_fraction": ambiguous / solved if solved else None,
            "weak_fraction": weak / solved if solved else None,
            "accuracy_not_met_fraction": short / solved if solved and params.accuracy_m is not None else None,
            "outlier_false_alarm_fraction": float(np.mean(flagged)) if flagged else None}


def draw_findings(region: dict, params: PlanParams) -> list[Finding]:
    """The plan's verdict from its noisy draws: ambiguous in most draws -> ambiguous; weak in most
    -> weak; beyond the accuracy required in most -> weak ("most": more than half of the solved)."""
    out: list[Finding] = []
    solved = region["solved"]
    if not solved:
        return out
    trials = f"{solved} noisy draw(s) solved by the pipeline"
    if region["ambiguous_fraction"] > MOST:
        out.append(Finding(Code.OTHER_MINIMA, f"ambiguous in {region['ambiguous_fraction']:.0%} of {trials}: another solution fits as well; "
                           "vary the altitude of either agent, or fly a longer, less symmetric path"))
    median = region["waypoint_half_width_m"]["median"]
    if region["weak_fraction"] > MOST:
        out.append(Finding(Code.WEAK_REGION, f"weak in {region['weak_fraction']:.0%} of {trials}: the 95 % region is too large to act on "
                           f"(median waypoint half-width x, y, z {', '.join(f'{v:.3g}' for v in median)} m); fly more ranges over a longer, "
                           "more three-dimensional path"))
    fraction = region["accuracy_not_met_fraction"]
    if fraction is not None and fraction > MOST:
        out.append(Finding(Code.ACCURACY_NOT_MET, f"the {params.accuracy_m:g} m accuracy required is missed in {fraction:.0%} of {trials} (median "
                           f"largest waypoint half-width {region['largest_waypoint_half_width_m']['median']:.3g} m)"))
    return out


def waypoint_information(problem: RangeProblem, model: Model, world_R_local: np.ndarray, world_t_local: np.ndarray,
                         calibration: RangeCalibration | bool = False):
    """Per waypoint: (leverage (N,), RMS predicted waypoint sigma with it dropped [m] (N,), RMS with all [m]);
    ``calibration``: the range calibration estimated (a bool: the bias alone), planned at b = k = 0."""
    calibration = RangeCalibration.of(calibration)
    norm = model.normalization(problem)
    ref, local = problem.ref_position_m - norm.world_centre_m, problem.local_position_m - norm.local_centre_m
    t_c = world_R_local @ norm.local_centre_m + np.asarray(world_t_local) - norm.world_centre_m
    diff, dist = range_geometry(world_R_local, t_c, ref, local)
    jac = measurement.jacobian(model.jacobian(world_R_local, local, diff, dist), dist, 0.0, calibration)
    basis = model.basis(world_R_local)
    # Each world waypoint p = R l + T moves by dp = -R [l]x B_omega delta + B_t delta (centred l); not with b or k.
    g = -np.einsum("ij,njk->nik", world_R_local, skew(local)) @ basis[:3] + basis[3:]
    g = np.concatenate([g, np.zeros((len(g), 3, calibration.count))], axis=2)
    sigma = np.ones(len(jac)) if problem.sigma_m is None else problem.sigma_m
    jac_w = jac / sigma[:, None]
    cov = np.linalg.inv(jac_w.T @ jac_w)
    m = np.einsum("nij,nik->jk", g, g)  # sum_j G_j^T G_j: sum of waypoint variances = tr(C M)
    n = len(jac_w)
    total = float(np.trace(cov @ m))
    leverage = np.einsum("ni,ij,nj->n", jac_w, cov, jac_w)
    cj = jac_w @ cov  # rows (C j_k)^T
    increase = np.einsum("ni,ij,nj->n", cj, m, cj) / np.maximum(1.0 - leverage, 0.0)
    increase[leverage >= 1.0 - 1e-9] = np.inf
    return leverage, np.sqrt((total + increase) / n), float(np.sqrt(total / n))


def plan_agent(traj: Trajectories, params: PlanParams, source: str = "") -> AgentResult:
    """Predicted uncertainty and observability of one planned trajectory pair."""
    model = params.model
    sigma = traj.sigma_m if params.sigma_m is None else np.full(len(traj.ref_position_m), params.sigma_m)
    if sigma is None:
        raise InputError(f"{source}: agent {traj.agent!r}: no range noise given; pass --sigma M or add a sigma column")
    rot = params.world_R_local
    trans = np.asarray(params.translation_m, dtype=float)
    world = traj.local_position_m @ rot.T + trans
    ranges = np.linalg.norm(world - traj.ref_position_m, axis=1)
    if (ranges <= 1e-9 * max(1.0, float(ranges.max()))).any():
        k = int(np.argmin(ranges))
        raise InputError(f"{source}: agent {traj.agent!r}: under the assumed transform the agent sits on the reference at row {k + 1} (range 0); "
                         "give the assumed transform with --yaw-deg and --translation")
    problem = RangeProblem(traj.ref_position_m, traj.local_position_m, ranges, sigma_m=sigma, time_s=traj.time_s, agent=traj.agent)
    if params.ins_drift is not None:
        return plan_drift(traj, params, problem)
    solve_params = params.solve_params
    calibration = solve_params.calibration
    n, dof = problem.num_measurements, solve_params.dof
    observability = assess(problem, rot, trans, model, calibration)
    findings = list(observability.findings)
    if n < solve_params.min_solvable:
        findings.insert(0, Finding(Code.RANK_DEFICIENT, f"{n} waypoints cannot determine the {dof} unknowns; plan at least {solve_params.min_unique}"))
    covariances = None
    status, _ = decide_status(findings)
    if status != Status.UNOBSERVABLE:
        try:
            covariances = AgentGraph(problem, model, sigma, calibration=calibration).covariances(rot, trans, 0.0)
        except RuntimeError as exc:
            detail = (str(exc).strip().splitlines() or ["gtsam: indeterminant linear system"])[0]
            findings.append(Finding(Code.SINGULAR_INFORMATION, f"the information matrix is numerically singular ({detail})"))
    status, reason = decide_status(findings)
    pose = gtsam.Pose3(gtsam.Rot3(rot), trans)
    prediction = Prediction(rot, trans, (params.yaw_deg, params.pitch_deg, params.roll_deg))
    # a plan's ranges are its predictions: zero residuals, the sigma it assumes
    fit = FitPart(np.zeros(n), sigma, float(np.mean(sigma)), False)
    compose = functools.partial(AgentResult.compose, traj.agent, num_measurements=n, model=model.name, dof=dof, fit=fit)
    if status == Status.UNOBSERVABLE or covariances is None:
        return compose(status, reason, calibration=CalibrationPart(params.estimate_bias, estimate_scale=params.estimate_scale), prediction=prediction,
                       diagnostics=DiagnosticsPart(tuple(findings), fisher=observability.fisher, observability=observability))
    predicted_sigmas = world_sigmas(pose, covariances.pose, problem.local_position_m)
    region = predict_region(problem, params) if params.region_trials else None
    # the verdict: from the draws when there are any (the pipeline's own statuses), else from the Gaussian bound
    findings += draw_findings(region, params) if region is not None else \
        weak_findings(None, predicted_sigmas, problem, model.waypoint_dims, model.heights_known, params.accuracy_m)
    status, reason = decide_status(findings)
    leverage, drop_rms, rms = waypoint_information(problem, model, rot, trans, calibration)
    information = tuple({"index": int(k), "t": None if traj.time_s is None else float(traj.time_s[k]), "leverage": float(leverage[k]),
                         "information_share": float(leverage[k] / dof), "rms_waypoint_sigma_if_dropped_m": float(drop_rms[k])} for k in range(n))
    prediction = dataclasses.replace(prediction, rms_waypoint_sigma_m=rms, waypoint_information=information,
                                     most_informative_waypoints=tuple(int(k) for k in np.argsort(-leverage)[:5]),
                                     region_95=region)
    return compose(status, reason, pose=PosePart(rot, trans, traj.local_position_m), prediction=prediction,
                   calibration=CalibrationPart(params.estimate_bias, 0.0, covariances.bias_var_m2, params.estimate_scale, 0.0, covariances.scale_var),
                   uncertainty=UncertaintyPart(covariances.pose, covariances.model, predicted_sigmas),
                   diagnostics=DiagnosticsPart(tuple(findings), fisher=observability.fisher, observability=observability))


def plan_drift(traj: Trajectories, params: PlanParams, problem: RangeProblem) -> AgentResult:
    """The plan of a flight solved with a drifting INS (``params.ins_drift``): the drift chain
    (:func:`fglocal.drift.chain.solve_drift`) on the noise-free ranges at the assumed transform,
    started there (the frame is known, so no window is searched for a seed).
    Its residuals are zero, so its estimate is the truth and its marginals are the chain's
    Cramer-Rao bound (J^T W J)^-1 over every waypoint variable, the between-factors' random walks
    included: the predicted covariance of the frame at the first waypoint and of every waypoint.
    The draws, when asked for, are solved by the drift chain too. The leverages of the rigid plan
    (one rigid frame's rank-one downdates) do not apply and are not reported."""
    chain = solve_drift(problem, dataclasses.replace(params.solve_params, region=None), (params.world_R_local, np.asarray(params.translation_m, dtype=float)))
    n, dof = problem.num_measurements, params.solve_params.dof
    prediction = Prediction(params.world_R_local, np.asarray(params.translation_m, dtype=float), (params.yaw_deg, params.pitch_deg, params.roll_deg))
    sigma = np.asarray(problem.sigma_m, dtype=float)  # a plan always has one
    fit = FitPart(np.zeros(n), sigma, float(np.mean(sigma)), False)
    # the flight's geometry as one rigid frame (its Fisher rank and shape findings), beside the chain's own findings
    observability = assess(problem, params.world_R_local, np.asarray(params.translation_m, dtype=float), params.model, params.solve_params.calibration)
    diagnostics = DiagnosticsPart(tuple(observability.findings) + tuple(chain.findings), fisher=observability.fisher, observability=observability)
    compose = functools.partial(AgentResult.compose, traj.agent, num_measurements=n, model=params.model.name, dof=dof, fit=fit,
                                drift=chain.drift)
    calibration = CalibrationPart(params.estimate_bias, estimate_scale=params.estimate_scale)
    if chain.world_sigmas is None or chain.world_R_local is None or chain.world_t_local is None:
        return compose(chain.status, chain.status_reason, calibration=calibration, prediction=prediction, diagnostics=diagnostics)
    findings = list(diagnostics.findings)
    region = predict_region(problem, params) if params.region_trials else None
    if region is not None:  # the chain's own verdict was judged on its marginals: the draws decide instead
        findings = [f for f in findings if f.code not in (Code.WEAK_REGION, Code.ACCURACY_NOT_MET)] + draw_findings(region, params)
    status, reason = decide_status(findings)
    variances = np.sum(chain.world_sigmas.waypoint_sigma_m**2, axis=1)
    prediction = dataclasses.replace(prediction, rms_waypoint_sigma_m=float(np.sqrt(np.mean(variances))), region_95=region)
    calibration = CalibrationPart(params.estimate_bias, 0.0, None if chain.range_bias_sigma_m is None else chain.range_bias_sigma_m**2,
                                  params.estimate_scale, 0.0, None if chain.range_scale_sigma is None else chain.range_scale_sigma**2)
    return compose(status, reason, pose=PosePart(chain.world_R_local, chain.world_t_local, problem.local_position_m, chain.waypoints_world_m),
                   prediction=prediction, calibration=calibration,
                   uncertainty=UncertaintyPart(chain.covariance, chain.model_covariance, chain.world_sigmas),
                   diagnostics=dataclasses.replace(diagnostics, findings=tuple(findings)))


@dataclasses.dataclass(frozen=True)
class Plan:
    """One planning file: its trajectories and the predicted result per agent."""

    source: str
    trajectories: dict
    results: dict


def plan_score(plan: Plan) -> float:
    """Worst agent's RMS predicted waypoint sigma [m]; inf when any agent is unobservable."""
    values = [None if r.prediction is None else r.prediction.rms_waypoint_sigma_m for r in plan.results.values()]
    known = [v for v in values if v is not None]
    return float("inf") if len(known) < len(values) else max(known)
