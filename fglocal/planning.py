"""Pre-flight planning: how well will a planned pair of trajectories localize?

Input: the measurement CSV without the ``range`` column (``t, agent, ref_x, ref_y, ref_z,
local_x, local_y, local_z[, sigma]``). The ranges the flight would measure are computed from an
assumed transform (``yaw_deg``, ``pitch_deg``, ``roll_deg``, ``translation_m``; the identity by
default), noise-free. At that geometry:

* the predicted covariance is the Cramer-Rao bound sigma^2 (J^T J)^-1 of the model's unknowns
  (6 DOF, 4 DOF, with or without a range bias), computed by gtsam marginals on the noise-free
  graph (residuals are zero, so the marginal is exactly (J^T W J)^-1), reported in the same 6x6
  right-tangent shape as ``solve``;
* the observability verdict is :func:`fglocal.field.field_observability` (for plain 6 DOF,
  :func:`fglocal.observability.assess`);
* each waypoint's contribution: its leverage h_k = j_k^T C j_k (whitened; the leverages sum to
  the number of unknowns, so h_k / dof is its share of the information) and the RMS predicted
  waypoint sigma if it were dropped, by the rank-one downdate
  C_-k = C + C j_k j_k^T C / (1 - h_k) (infinite when h_k = 1: the geometry needs that waypoint).

A planner comparing candidates reads one number first: the RMS over waypoints of the predicted
1-sigma world position error (``rms_waypoint_sigma_m``); several files are ranked by it, and an
unobservable geometry ranks last.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import gtsam
import numpy as np

from fglocal.errors import InputError
from fglocal.factors import range_errors_and_jacobian
from fglocal.field import FieldAgentResult, FieldGraph, FieldParams, field_observability, minimum_measurements
from fglocal.gravity import drz, rz, yaw_errors_and_jacobian
from fglocal.problem import RangeProblem
from fglocal.result import Status
from fglocal.scenario_io import _content_lines, _header_columns, _header_names, _number, _read_text
from fglocal.so3 import rotation_from_yaw_pitch_roll_deg, skew
from fglocal.uncertainty import world_sigmas

PLAN_COLUMNS = ("ref_x", "ref_y", "ref_z", "local_x", "local_y", "local_z")
_HEADER_HINT = "t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z[, sigma]"


@dataclasses.dataclass(frozen=True)
class PlanParams:
    """Attributes:
        sigma_m: range noise standard deviation [m]; None to take the file's sigma column.
        model: "6dof" or "4dof".
        yaw_deg, pitch_deg, roll_deg: assumed world_R_local = Rz(yaw) Ry(pitch) Rx(roll) [deg]
            (4 DOF: pitch and roll must be 0).
        translation_m: assumed world_t_local [m].
        estimate_bias: plan for a jointly estimated range bias (one more unknown).
    """

    sigma_m: float | None = None
    model: str = "6dof"
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    translation_m: tuple = (0.0, 0.0, 0.0)
    estimate_bias: bool = False

    def __post_init__(self) -> None:
        if self.model not in ("6dof", "4dof"):
            raise InputError(f"model must be 6dof or 4dof, got {self.model!r}")
        if self.model == "4dof" and (self.pitch_deg or self.roll_deg):
            raise InputError("--model 4dof assumes gravity-aligned frames: drop --pitch-deg/--roll-deg or use --model 6dof")
        if self.sigma_m is not None and not (np.isfinite(self.sigma_m) and self.sigma_m > 0):
            raise InputError(f"sigma_m must be a positive number of metres, got {self.sigma_m!r}")

    @property
    def world_R_local(self) -> np.ndarray:
        return rotation_from_yaw_pitch_roll_deg(self.yaw_deg, self.pitch_deg, self.roll_deg)


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """One agent's planned trajectory pair: (N, 3) reference and INS positions, optional sigma and t."""

    agent: str
    ref_position_m: np.ndarray
    local_position_m: np.ndarray
    sigma_m: np.ndarray | None
    time_s: np.ndarray | None


def read_trajectories_csv(path: str | Path) -> dict[str, Trajectories]:
    """Read a planning CSV (the measurement CSV without ``range``); one-line errors like the solver's."""
    path = Path(path)
    text = _read_text(path)
    lines = _content_lines(text)
    if lines and "range" in _header_names(lines[0][1]):
        raise InputError(f"{path}: line {lines[0][0]}: a planning file has no 'range' column (ranges are predicted); drop it, or run 'fglocal solve'")
    column = _header_columns(path, lines, PLAN_COLUMNS, ("t", "agent", "sigma"), _HEADER_HINT, "waypoints", "planned measurement")
    num_columns = len(column)
    store: dict[str, dict[str, list]] = {}
    for number, line_text in lines[1:]:
        cells = next(csv.reader(io.StringIO(line_text)))
        if len(cells) != num_columns:
            raise InputError(f"{path}: line {number} has {len(cells)} cells but the header has {num_columns}; one value per column")
        agent = cells[column["agent"]].strip() if "agent" in column else "agent"
        if not agent:
            raise InputError(f"{path}: line {number}, column 'agent' is empty; name the agent")
        values = {name: _number(cells[column[name]], path, number, name) for name in PLAN_COLUMNS}
        rows = store.setdefault(agent, {"ref": [], "local": [], "sigma": [], "t": []})
        rows["ref"].append([values["ref_x"], values["ref_y"], values["ref_z"]])
        rows["local"].append([values["local_x"], values["local_y"], values["local_z"]])
        if "sigma" in column:
            sigma = _number(cells[column["sigma"]], path, number, "sigma")
            if sigma <= 0:
                raise InputError(f"{path}: line {number}, column 'sigma': {sigma:g} must be a positive standard deviation [m]")
            rows["sigma"].append(sigma)
        if "t" in column:
            rows["t"].append(_number(cells[column["t"]], path, number, "t"))
    return {agent: Trajectories(agent, np.array(r["ref"]), np.array(r["local"]), np.array(r["sigma"]) if r["sigma"] else None,
                                np.array(r["t"]) if r["t"] else None) for agent, r in store.items()}


def _position_jacobians(model: str, world_R_local: np.ndarray, local_centred: np.ndarray, estimate_bias: bool) -> np.ndarray:
    """(N, 3, d) derivative of each world waypoint wrt the centred unknowns (pose [+ bias])."""
    n = len(local_centred)
    if model == "6dof":
        g = np.zeros((n, 3, 6))
        g[:, :, :3] = -np.einsum("ij,njk->nik", world_R_local, np.stack([skew(p) for p in local_centred]))
        g[:, :, 3:] = world_R_local
    else:
        g = np.zeros((n, 3, 4))
        g[:, :, 0] = local_centred @ drz(np.arctan2(world_R_local[1, 0], world_R_local[0, 0])).T
        g[:, :, 1:] = np.eye(3)
    if estimate_bias:
        g = np.concatenate([g, np.zeros((n, 3, 1))], axis=2)
    return g


def waypoint_information(problem: RangeProblem, model: str, world_R_local: np.ndarray, world_t_local: np.ndarray, estimate_bias: bool):
    """Per waypoint: (leverage (N,), RMS predicted waypoint sigma with it dropped [m] (N,), RMS with all [m])."""
    world_c, local_c = problem.ref_position_m.mean(axis=0), problem.local_position_m.mean(axis=0)
    ref, local = problem.ref_position_m - world_c, problem.local_position_m - local_c
    t_c = world_R_local @ local_c + np.asarray(world_t_local) - world_c
    if model == "6dof":
        _, jac = range_errors_and_jacobian(gtsam.Pose3(gtsam.Rot3(world_R_local), t_c), ref, local, problem.range_m)
    else:
        psi = float(np.arctan2(world_R_local[1, 0], world_R_local[0, 0]))
        _, jac = yaw_errors_and_jacobian(np.concatenate([[psi], t_c]), ref, local, problem.range_m)
    if estimate_bias:
        jac = np.hstack([jac, np.ones((len(jac), 1))])
    jac_w = jac / problem.sigma_m[:, None]
    cov = np.linalg.inv(jac_w.T @ jac_w)
    g = _position_jacobians(model, world_R_local, local, estimate_bias)
    m = np.einsum("nij,nik->jk", g, g)  # sum_j G_j^T G_j: sum of waypoint variances = tr(C M)
    n = len(jac_w)
    total = float(np.trace(cov @ m))
    leverage = np.einsum("ni,ij,nj->n", jac_w, cov, jac_w)
    cj = jac_w @ cov  # rows (C j_k)^T
    increase = np.einsum("ni,ij,nj->n", cj, m, cj) / np.maximum(1.0 - leverage, 0.0)
    increase[leverage >= 1.0 - 1e-9] = np.inf
    return leverage, np.sqrt((total + increase) / n), float(np.sqrt(total / n))


def plan_agent(traj: Trajectories, params: PlanParams, source: str = "") -> FieldAgentResult:
    """Predicted uncertainty and observability of one planned trajectory pair."""
    sigma = traj.sigma_m if params.sigma_m is None else np.full(len(traj.ref_position_m), params.sigma_m)
    if sigma is None:
        raise InputError(f"{source}: agent {traj.agent!r}: no range noise given; pass --sigma M or add a sigma column")
    rot = params.world_R_local if params.model == "6dof" else rz(np.radians(params.yaw_deg))
    trans = np.asarray(params.translation_m, dtype=float)
    world = traj.local_position_m @ rot.T + trans
    ranges = np.linalg.norm(world - traj.ref_position_m, axis=1)
    if (ranges <= 1e-9 * max(1.0, float(ranges.max()))).any():
        k = int(np.argmin(ranges))
        raise InputError(f"{source}: agent {traj.agent!r}: under the assumed transform the agent sits on the reference at row {k + 1} (range 0); "
                         "give the assumed transform with --yaw-deg and --translation")
    problem = RangeProblem(traj.ref_position_m, traj.local_position_m, ranges, sigma_m=sigma, time_s=traj.time_s, agent=traj.agent)
    field = FieldParams(model=params.model, estimate_bias=params.estimate_bias)
    n = problem.num_measurements
    solvable, unique = minimum_measurements(field)
    observability = field_observability(problem, field, rot, trans)
    status, reason = Status.OK, ""
    covariance = model_cov = bias_var = None
    extra: dict = {"predicted": True, "estimate_bias": params.estimate_bias,
                   "assumed_transform": {"rotation": rot, "translation": trans, "yaw_pitch_roll_deg": [params.yaw_deg, params.pitch_deg, params.roll_deg]}}
    if n < solvable or not observability.observable:
        status = Status.UNOBSERVABLE
        reason = "; ".join(([f"{n} waypoints cannot determine the {field.dof} unknowns; plan at least {unique}"] if n < solvable else [])
                           + list(observability.reasons)) or "the geometry does not determine the pose"
    else:
        if n < unique:
            status, reason = Status.AMBIGUOUS, f"only {n} waypoints: finitely many transforms fit; plan at least {unique}"
        graph = FieldGraph(problem, params.model, sigma, estimate_bias=params.estimate_bias)
        try:
            covariance, model_cov, bias_var = graph.covariances(rot, trans, 0.0)
        except RuntimeError as exc:
            detail = (str(exc).strip().splitlines() or ["gtsam: indeterminant linear system"])[0]
            status, reason = Status.UNOBSERVABLE, f"the information matrix is numerically singular ({detail})"
    determined = status != Status.UNOBSERVABLE
    pose = gtsam.Pose3(gtsam.Rot3(rot), trans)
    sigmas = world_sigmas(pose, covariance, problem.local_position_m) if covariance is not None else None
    if determined and covariance is not None:
        leverage, drop_rms, rms = waypoint_information(problem, params.model, rot, trans, params.estimate_bias)
        order = np.argsort(-leverage)
        extra["rms_waypoint_sigma_m"] = rms
        extra["waypoint_information"] = [
            {"index": int(k), "t": None if traj.time_s is None else float(traj.time_s[k]), "leverage": float(leverage[k]),
             "information_share": float(leverage[k] / field.dof), "rms_waypoint_sigma_if_dropped_m": float(drop_rms[k])}
            for k in range(n)]
        extra["most_informative_waypoints"] = [int(k) for k in order[:5]]
    else:
        extra["rms_waypoint_sigma_m"] = None
    yaw_sigma = float(np.degrees(np.sqrt(max(model_cov[0, 0], 0.0)))) if (params.model == "4dof" and model_cov is not None) else None
    return FieldAgentResult(
        agent=traj.agent, status=status, status_reason=reason, world_R_local=rot if determined else None,
        world_t_local=trans if determined else None, covariance=covariance if determined else None,
        sigma_m=float(np.mean(sigma)), sigma_estimated=False, residuals_m=np.zeros(n), residual_rms_m=0.0, cost=0.0,
        num_measurements=n, world_sigmas=sigmas if determined else None, waypoints_world_m=world if determined else None,
        fisher=observability.fisher, initial=None, refinement=None, timings_s={}, observability=observability,
        model=params.model, yaw_sigma_deg=yaw_sigma, model_covariance=model_cov if params.model == "4dof" else None,
        range_bias_m=0.0 if params.estimate_bias and determined else None,
        range_bias_sigma_m=float(np.sqrt(bias_var)) if bias_var is not None and determined else None, extra=extra,
    )


@dataclasses.dataclass(frozen=True)
class Plan:
    """One planning file: its trajectories and the predicted result per agent."""

    source: str
    trajectories: dict
    results: dict


def plan_files(paths, params: PlanParams) -> list[Plan]:
    plans = []
    for path in paths:
        trajectories = read_trajectories_csv(path)
        plans.append(Plan(str(path), trajectories, {name: plan_agent(t, params, str(path)) for name, t in trajectories.items()}))
    return plans


def _score(plan: Plan) -> float:
    """Worst agent's RMS predicted waypoint sigma [m]; inf when any agent is unobservable."""
    values = [r.extra.get("rms_waypoint_sigma_m") for r in plan.results.values()]
    return float("inf") if any(v is None for v in values) else max(values)


def _vec(values, fmt="{:.2f}") -> str:
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def format_plan(plans: list[Plan]) -> str:
    lines = []
    for plan in plans:
        lines.append(f"{plan.source}: {len(plan.results)} agent(s), predicted (CRLB at the assumed transform, sigma given)")
        for name, r in plan.results.items():
            lines.append(f"agent {name}: {r.status.value}" + (f" ({r.status_reason})" if r.status_reason else ""))
            lines.append(f"  N = {r.num_measurements}, sigma {r.sigma_m:.2f} m, model {r.model}" + (" + range bias" if r.extra.get("estimate_bias") else "")
                         + f", Fisher rank {r.fisher.rank} of {r.dof}, condition {r.fisher.condition:.3g}")
            if r.world_sigmas is None:
                continue
            lines.append(f"  predicted RMS waypoint 1-sigma {r.extra['rms_waypoint_sigma_m']:.2f} m")
            lines.append(f"  predicted 1-sigma translation (world x, y, z) {_vec(r.world_sigmas.translation_sigma_m)} m, rotation {_vec(r.world_sigmas.rotation_sigma_deg)} deg"
                         + (f", yaw {r.yaw_sigma_deg:.3f} deg" if r.yaw_sigma_deg is not None else "")
                         + (f", range bias {r.range_bias_sigma_m:.2f} m" if r.range_bias_sigma_m is not None else ""))
            info = r.extra["waypoint_information"]
            top = ", ".join(f"#{k} (share {info[k]['information_share']:.0%}, RMS sigma {info[k]['rms_waypoint_sigma_if_dropped_m']:.2f} m if dropped)"
                            for k in r.extra["most_informative_waypoints"][:3])
            lines.append(f"  most informative waypoints (row from 0): {top}")
            for reason in r.observability.reasons:
                lines.append(f"  geometry: {reason}")
    if len(plans) > 1:
        ranked = sorted(plans, key=_score)
        lines.append("ranking (worst agent's RMS predicted waypoint 1-sigma, best first): "
                     + "; ".join(f"{p.source} {_score(p):.2f} m" if np.isfinite(_score(p)) else f"{p.source} unobservable" for p in ranked))
    return "\n".join(lines)


def _plan_document(plan: Plan) -> dict:
    from fglocal import __version__
    from fglocal.report import CONVENTIONS, _clean, agent_report

    agents = {name: agent_report(r, plan.trajectories[name].time_s) for name, r in plan.results.items()}
    conventions = dict(CONVENTIONS, predicted="covariance = CRLB sigma^2 (J^T J)^-1 at the assumed transform; residuals are zero by construction")
    return _clean({"fglocal_version": __version__, "source": plan.source, "command": "plan", "conventions": conventions, "agents": agents})


def plan_report_json(plans: list[Plan], params: PlanParams) -> str:
    """One input: the shape of ``solve``'s report. Several: {"plans": [...], "ranking": [...]}."""
    if len(plans) == 1:
        return json.dumps(_plan_document(plans[0]), indent=2, allow_nan=False)
    ranked = sorted(plans, key=_score)
    document = {"plans": [_plan_document(p) for p in plans],
                "ranking": [{"source": p.source, "rms_waypoint_sigma_m": _score(p) if np.isfinite(_score(p)) else None} for p in ranked]}
    return json.dumps(document, indent=2, allow_nan=False)


def plot_plans(plans: list[Plan]):
    """Predicted 1-sigma ellipsoids along each planned trajectory, one panel per file (a Figure)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from fglocal.plotting import _ellipsoid_wire

    figure = Figure(figsize=(7 * len(plans), 6.5))
    for j, plan in enumerate(plans, start=1):
        axes = figure.add_subplot(1, len(plans), j, projection="3d")
        title = plan.source
        for name, r in plan.results.items():
            ref = plan.trajectories[name].ref_position_m
            axes.plot(ref[:, 0], ref[:, 1], ref[:, 2], "o-", color="tab:blue", ms=3, lw=0.8, mfc="none", label="reference (planned)" if name == next(iter(plan.results)) else None)
            if r.waypoints_world_m is None:  # draw the planned path anyway, without ellipsoids
                assumed = r.extra["assumed_transform"]
                way = plan.trajectories[name].local_position_m @ np.asarray(assumed["rotation"]).T + assumed["translation"]
                axes.plot(way[:, 0], way[:, 1], way[:, 2], "^--", color="tab:gray", ms=4, lw=0.8, label=f"{name} (assumed transform, no covariance)")
                title += f"\n{name}: {r.status.value}"
                continue
            way = r.waypoints_world_m
            axes.plot(way[:, 0], way[:, 1], way[:, 2], "^--", color="tab:red", ms=4, lw=0.8, label=f"{name} (assumed transform)")
            covs = r.world_sigmas.waypoint_covariance_m2
            extent = float(np.ptp(np.vstack([ref, way]), axis=0).max())
            largest = float(np.sqrt(max(np.linalg.eigvalsh(c).max() for c in covs)))
            magnify = max(1.0, 10 ** np.floor(np.log10(max(0.05 * extent / max(largest, 1e-12), 1.0))))
            for centre, cov in zip(way, covs):
                x, y, z = _ellipsoid_wire(centre, cov, magnify)
                axes.plot_wireframe(x, y, z, color="tab:red", alpha=0.2, lw=0.5)
            title += f"\n{name}: {r.status.value}, RMS 1-sigma {r.extra['rms_waypoint_sigma_m']:.1f} m (ellipsoids x{magnify:g})"
        axes.set_title(title, fontsize=9)
        axes.set_xlabel("x [m]")
        axes.set_ylabel("y [m]")
        axes.set_zlabel("z [m]")
        axes.legend(loc="upper left", fontsize=7)
    return figure
