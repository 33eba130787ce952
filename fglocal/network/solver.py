"""Localizing a network: recursive initialization in the order of the counting conditions, then one
joint gtsam graph over every localized agent, then marginals per agent.

1. **Order** (paper Sec. II-B): two globally rigid frameworks joined by 7 or more bars form one
   globally rigid framework. The reference plus every agent already localized is one such
   framework, so an agent can be localized once it has >= 7 ranges in total to the reference
   and/or to agents already localized. Round 0 holds the agents with >= 7 ranges to the
   reference (the paper's Remark, Sec. III: a star is a collection of two-agent problems); round
   r + 1 those that rounds 0..r make reachable. Agents never reached are ``unobservable``.
2. **Initialization** of each agent of a round, in parallel (:mod:`fglocal.core.parallel`): the paper's
   SDP against the reference positions and the neighbours' world points R_n l_n + T_n treated as
   reference positions, then LM on the same ranges (so the next round builds on refined
   neighbours).
3. **Joint refinement**: one Levenberg-Marquardt (:mod:`fglocal.pipeline.lm`, gtsam's
   iteration driven from Python so that its cost stays linear) over all localized poses with every range
   (reference ranges, inter-agent ranges, optional GPS / INS position variables), in centred
   coordinates: world points minus the mean reference position, each agent's INS points minus
   their mean (:class:`fglocal.pipeline.refine.CentredFrame`, as for one agent). For a star the
   graph is block diagonal and elimination stays linear in the number of agents
   (``scripts/bench_network.py`` measures it).
4. **Uncertainty**: ``gtsam.Marginals`` of the joint graph, one covariance of the model's
   parameters per agent, mapped from centred to ``world_T_local`` coordinates and to gtsam's 6x6
   right-tangent covariance as one agent's solve maps it
   (:meth:`fglocal.pipeline.refine.CentredFrame.model_covariances_to_world`). With GPS or INS
   position variables the marginal includes their error.

**Pose models** (``NetworkParams.model``, as ``SolveParams.model``): every agent's variable is the
model's (Pose3 for 6 DOF; [psi, T] for 4 DOF; [psi, t_x, t_y] for the planar model), its
reference ranges the model's batch factor (:func:`fglocal.factors.model.model_range_factor`), its
links the model's two-ended factor (:func:`fglocal.factors.links.model_link_range_factor`). The
counting rule of step 1 becomes the model's: ``model.min_unique`` ranges to the framework already
localized (7 for 6 DOF, 5 for 4 DOF, 4 for the planar model), and the residual degrees of freedom
are M - dof K. The planar model keeps heights: every agent's local centre takes the world
centre's height, so that the centred T_z = (R c_l)_z + T_z - c_w,z stays 0.
5. **Regions**: each agent's likelihood-ratio 95 % region of the joint graph, pose and waypoints
   (:mod:`fglocal.network.regions`: exact for a star agent, the joint profile for a linked one).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Mapping

import gtsam
import numpy as np

from fglocal.core import compiled
from fglocal.core.calibration import RangeCalibration
from fglocal.core.checks import as_count, as_flag, as_positive, require
from fglocal.core.findings import Code, Effect, Finding, has
from fglocal.core.keys import LOCAL_POINT_SYMBOL, REFERENCE_POINT_SYMBOL, bias_key, local_point_key, pose_key, reference_point_key, scale_key
from fglocal.core.measurement import residuals
from fglocal.core.parallel import available_cores, map_chunks, split
from fglocal.core.problem import MIN_RELATIVE_SIGMA, RangeProblem
from fglocal.core.so3 import geodesic_angle_rad
from fglocal.errors import InputError, ProblemError
from fglocal.factors.links import model_link_range_factor
from fglocal.factors.model import model_range_factor, model_range_factors
from fglocal.initialization.sdp import InitialEstimate, SdpSettings
from fglocal.models import Model, Pose6, get_model
from fglocal.network.problem import NetworkProblem
from fglocal.network.regions import agent_region, is_star
from fglocal.pipeline.ambiguity import Alternative
from fglocal.pipeline.consistency import FitTest, LinkFit, fit_test, link_fit
from fglocal.pipeline.determination import weak_findings
from fglocal.pipeline.integration import add_link_ranges, add_reference_ranges
from fglocal.pipeline.lm import LmOutcome, RefineSettings, optimize_lm
from fglocal.pipeline.observability import assess
from fglocal.pipeline.params import ACCURACY_WHAT
from fglocal.pipeline.refine import CentredFrame, Refinement
from fglocal.pipeline.regions import Region, RegionSettings
from fglocal.pipeline.result import AgentResult, CalibrationPart, DiagnosticsPart, FitPart, PosePart, StarResult, Status, UncertaintyPart
from fglocal.pipeline.robust import is_outlier, robust_noise_model
from fglocal.pipeline.solve import REGION_MAX_ROWS, SolveParams, check_solvable, non_gaussian_finding, solve_rigid
from fglocal.pipeline.status import decide_status
from fglocal.pipeline.uncertainty import FisherInformation, world_sigmas

REFERENCE_INDEX = -1


@dataclasses.dataclass(frozen=True)
class NetworkParams:
    """How to solve a network.

    Attributes:
        workers: processes for the SDP initializations (None: every available core; 1: serial).
        dask: ``dask.distributed`` scheduler address, or "local" for a LocalCluster of
            ``workers`` processes; None for local processes (see :mod:`fglocal.core.parallel`).
            Given, every round runs on Dask whatever its size.
        parallel_min_agents: a round with fewer agents to initialise runs in this process:
            spawning a worker, importing and compiling the SDP there costs about 2 s, one SDP
            about 20 ms, so two workers pay off from about 200 agents (scripts/bench_network.py:
            100 agents took 2.1 s serially and 3.9 s on two spawned workers).
        chunks_per_worker: chunks per worker (a little more than 1 balances uneven chunks).
        sdp: relaxation settings.
        refine: LM settings, for each agent's own refinement and for the joint one.
        marginals: compute per-agent covariances.
        accuracy_m: the 95 % waypoint half-width the mission needs [m], or None: an agent whose
            95 % region exceeds it is ``weak`` (as ``SolveParams.accuracy_m``).
        region: settings of each agent's likelihood-ratio 95 % region (``region_95``,
            :mod:`fglocal.network.regions`), or None to skip them (then ``weak`` is judged on the
            joint marginal's 95 % ellipsoids).
        model: every agent's pose model, a :class:`fglocal.models.Model` or its name ("6dof",
            "4dof", "planar"; as ``SolveParams.model``).
        estimate_bias, estimate_scale: estimate each agent radio's range bias b [m] and scale error
            k [-] (docs/networks.md, "Range calibration": a reference range of agent a is
            (1 + k_a) |.| + b_a, a link between a and b (1 + k_a + k_b) |.| + b_a + b_b).
        robust, robust_k, outlier_sigma, one_sided: as ``SolveParams``: each agent's initialization
            runs the robust pipeline, the joint graph drops the ranges those flagged, runs one
            m-estimator factor per range, flags the ranges beyond ``outlier_sigma`` sigma and is
            refitted by least squares on the rest (docs/networks.md, "Robust").
        branch_search: after the joint LM, search the linked agents' other branches and keep the
            lowest joint cost (:func:`_search_branches`; docs/networks.md, "Branches"). False keeps
            the joint LM's first answer: what ``scripts/bench_swarm.py --no-branch-search`` compares.
    """

    workers: int | None = None
    dask: str | None = None
    parallel_min_agents: int = 200
    chunks_per_worker: int = 3
    sdp: SdpSettings = SdpSettings()
    refine: RefineSettings = RefineSettings()
    marginals: bool = True
    accuracy_m: float | None = None
    region: RegionSettings | None = RegionSettings()
    model: Model = Pose6()  # or its name: normalised to the Model
    estimate_bias: bool = False
    estimate_scale: bool = False
    robust: str | None = None
    robust_k: float | None = None
    outlier_sigma: float = 3.0
    one_sided: bool = True
    branch_search: bool = True

    def __post_init__(self):
        object.__setattr__(self, "model", get_model(self.model))
        checked = self.agent_params()  # the same checks and messages as one agent's
        for name in ("estimate_bias", "estimate_scale", "robust_k", "outlier_sigma", "one_sided"):
            object.__setattr__(self, name, getattr(checked, name))
        if self.workers is not None:
            object.__setattr__(self, "workers", as_count(self.workers, "workers", "a whole number of processes >= 1, or None (every core)"))
        object.__setattr__(self, "parallel_min_agents", as_count(self.parallel_min_agents, "parallel_min_agents", "a whole number of agents >= 1"))
        object.__setattr__(self, "chunks_per_worker", as_count(self.chunks_per_worker, "chunks_per_worker", "a whole number >= 1"))
        object.__setattr__(self, "marginals", as_flag(self.marginals, "marginals"))
        object.__setattr__(self, "branch_search", as_flag(self.branch_search, "branch_search"))
        if self.accuracy_m is not None:
            object.__setattr__(self, "accuracy_m", as_positive(self.accuracy_m, "accuracy_m", ACCURACY_WHAT))
        if self.region is not None:
            require(self.region, RegionSettings, "region", "a fglocal RegionSettings or None")

    def agent_params(self) -> SolveParams:
        """Each agent's own solve (its initialization): the model, calibration and robust options;
        no region (the joint graph reports the uncertainty)."""
        return SolveParams(model=self.model, sdp=self.sdp, refine=self.refine, region=None, estimate_bias=self.estimate_bias,
                           estimate_scale=self.estimate_scale, robust=self.robust, robust_k=self.robust_k, outlier_sigma=self.outlier_sigma,
                           one_sided=self.one_sided)

    @property
    def calibration(self) -> RangeCalibration:
        return self.agent_params().calibration

    @property
    def dof(self) -> int:
        """Unknowns per agent: the model's and its radio's calibration (as for one agent)."""
        return self.agent_params().dof

    @property
    def min_unique(self) -> int:
        """Ranges to the localized framework that determine an agent (the counting rule, one more per calibration unknown)."""
        return self.agent_params().min_unique


@dataclasses.dataclass(frozen=True)
class InitOutcome:
    """One agent's initialization (picklable: it comes back from worker processes).

    Attributes:
        agent: name.
        initial: the SDP (or linear fallback) estimate, None when it failed.
        world_R_local, world_t_local: after LM on the agent's own ranges; None when failed.
        fisher: Fisher information of those ranges at that estimate.
        failure: "" or one sentence: why the agent was not localized.
        unobservable: True when the data cannot determine the agent (else a solver failure).
        seconds: wall time.
        notes: sentences about anything not clean (SDP status, iteration caps).
        alternatives: other minima its own ranges leave statistically as good (then it is ambiguous).
        ambiguity: the findings that made its own solve ambiguous (codes ``other_minima``,
            ``too_few_for_unique``), carried into the network result.
        init_method: how its own solve made its starts ("sdp", "yaw_search", ...; None when it failed first).
        bias_m, scale: its radio's range bias and scale error from its own solve (0 when not estimated).
        outliers: per range of its effective problem, True when its own robust solve flagged it (None without --robust).
    """

    agent: str
    initial: InitialEstimate | None
    world_R_local: np.ndarray | None
    world_t_local: np.ndarray | None
    fisher: FisherInformation | None
    failure: str
    unobservable: bool
    seconds: float
    notes: tuple[str, ...] = ()
    alternatives: tuple[Alternative, ...] = ()
    ambiguity: tuple[Finding, ...] = ()
    init_method: str | None = None
    bias_m: float = 0.0
    scale: float = 0.0
    outliers: tuple[bool, ...] | None = None


def initialize_agent(problem: RangeProblem, sdp: SdpSettings = SdpSettings(), refine: RefineSettings = RefineSettings(),
                     model: str | Model = "6dof", calibration: RangeCalibration = RangeCalibration(), *,
                     params: SolveParams | None = None) -> InitOutcome:
    """One agent on its own: :func:`fglocal.pipeline.solve.solve_rigid` (the model's starts, the
    multi-hypothesis search for the global minimum, LM, the observability check) against its current
    references; ``params`` (e.g. ``NetworkParams.agent_params()``) replaces the other settings."""
    start = time.perf_counter()

    def failed(reason: str, unobservable: bool, initial=None, fisher=None) -> InitOutcome:
        return InitOutcome(problem.agent, initial, None, None, fisher, reason, unobservable, time.perf_counter() - start)

    if params is None:
        params = SolveParams(model=get_model(model), sdp=sdp, refine=refine, region=None,  # the joint graph reports the uncertainty
                             estimate_bias=calibration.bias, estimate_scale=calibration.scale)
    try:
        check_solvable(problem, params)
    except ProblemError as exc:
        return failed(str(exc), True)
    result = solve_rigid(problem, params)
    if result.status == Status.FAILED:
        return failed(result.status_reason, False, result.initial)
    if result.status == Status.UNOBSERVABLE:
        return failed(result.status_reason, True, result.initial, result.fisher)
    ambiguity = tuple(f for f in result.findings if f.effect == Effect.AMBIGUOUS)
    return InitOutcome(problem.agent, result.initial, result.world_R_local, np.asarray(result.world_t_local), result.fisher, "", False,
                       time.perf_counter() - start, tuple(result.warnings), result.alternatives, ambiguity, result.init_method,
                       result.range_bias_m or 0.0, result.range_scale or 0.0, result.outliers)


def _initialize_chunk(task) -> list[InitOutcome]:
    """Worker entry point (module level, so that processes and Dask can import it)."""
    problems, params = task
    with warnings.catch_warnings(), compiled.expected_calls(len(problems)):
        warnings.simplefilter("ignore")
        return [initialize_agent(problem, params=params) for problem in problems]


@dataclasses.dataclass(frozen=True)
class AgentLocalization:
    """How an agent was reached.

    Attributes:
        round: initialization round (0: from the reference alone), None when never localized.
        via: names whose positions its initialization used (the reference and/or neighbours).
        num_reference_ranges: its ranges to the reference.
        num_link_ranges: its ranges to other GPS-denied agents.
        num_ranges_used: its ranges in the joint graph (both ends localized).
        rows: indices (into the problem's ranges) of those ranges, in the order of the agent's
            ``residuals_m`` and ``waypoints_world_m``.
    """

    round: int | None
    via: tuple[str, ...]
    num_reference_ranges: int
    num_link_ranges: int
    num_ranges_used: int
    rows: tuple[int, ...] = ()


@dataclasses.dataclass(frozen=True)
class NetworkResult:
    """Every agent of a network.

    Attributes:
        agents: per-agent results (the same :class:`AgentResult` as a single agent's), input order.
        localization: per agent, how it was reached (:class:`AgentLocalization`).
        reference: the reference's name.
        source: where the problem came from.
        sigma_m: range sigma used when one sigma holds for all (estimated), else None.
        sigma_estimated: True when estimated from all residuals (M - dof n degrees of freedom).
        joint: the joint LM's record (its pose fields hold the first agent's pose; costs are
            those of the whole graph).
        rounds: number of initialization rounds.
        timings_s: "sdp_init" (all rounds, wall), "graph", "joint_lm" (the first joint LM),
            "branch_search" (the linked agents' other branches and the LM runs from them, when
            searched), "marginals", "region" (every agent's region_95, summed), "total".
        warnings: sentences about anything not clean.
        graph_size: the joint graph's "poses", "reference_points" (GPS variables), "ins_points"
            (INS variables) and "factors".
    """

    agents: Mapping[str, AgentResult]
    localization: Mapping[str, AgentLocalization]
    reference: str
    source: str
    sigma_m: float | None
    sigma_estimated: bool
    joint: Refinement | None
    rounds: int
    timings_s: Mapping[str, float]
    warnings: tuple[str, ...] = ()
    graph_size: Mapping[str, int] = dataclasses.field(default_factory=dict)

    def star_result(self) -> StarResult:
        """The per-agent results as a :class:`StarResult` (for the existing report and summary)."""
        return StarResult(self.agents, self.source)


def _other_end(problem: NetworkProblem, agent: int, rows: np.ndarray) -> np.ndarray:
    return np.where(problem.a_index[rows] == agent, problem.b_index[rows], problem.a_index[rows])


def _row_frames(index: np.ndarray, poses: Mapping[int, tuple[np.ndarray, np.ndarray]],
                calibrations: Mapping[int, tuple[float, float]] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per entry of ``index`` (agent indices, the reference -1): its rotation (n, 3, 3), translation
    (n, 3) and radio calibration (b, k) (n, 2); the reference's the identity and none, an agent
    without a calibration none. Looked up once per distinct agent, then gathered."""
    involved, inverse = np.unique(index, return_inverse=True)
    rot, trans, radio = np.tile(np.eye(3), (len(involved), 1, 1)), np.zeros((len(involved), 3)), np.zeros((len(involved), 2))
    for j, n in enumerate(involved.tolist()):
        if n != REFERENCE_INDEX:
            rot[j], trans[j] = poses[n]
            if calibrations and n in calibrations:
                radio[j] = calibrations[n]
    inverse = inverse.reshape(-1)
    return rot[inverse], trans[inverse], radio[inverse]


def _world_points(problem: NetworkProblem, rows: np.ndarray, other: np.ndarray, poses: Mapping[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """World positions of the far ends of ``rows``: the reference's as given, a neighbour's R_n l_n + T_n."""
    points = np.empty((len(rows), 3))
    for j, (row, n) in enumerate(zip(rows, other)):
        if n == REFERENCE_INDEX:
            points[j] = problem.a_point_m[row]
        else:
            local = problem.a_point_m[row] if problem.a_index[row] == n else problem.b_point_m[row]
            rot, trans = poses[n]
            points[j] = rot @ local + trans
    return points


def effective_rows(problem: NetworkProblem, agent: int, poses: Mapping, exclude: np.ndarray | None = None) -> np.ndarray:
    """The agent's rows to the reference and to the agents in ``poses`` (not ``exclude`` d): its effective problem's, in order."""
    rows = problem.rows_of(agent)
    other = _other_end(problem, agent, rows)
    keep = (other == REFERENCE_INDEX) | np.isin(other, list(poses))
    if exclude is not None:
        keep &= ~exclude[rows]
    return rows[keep]


def effective_problem(problem: NetworkProblem, agent: int, poses: Mapping[int, tuple[np.ndarray, np.ndarray]],
                      calibrations: Mapping[int, tuple[float, float]] | None = None, exclude: np.ndarray | None = None) -> RangeProblem:
    """The agent's ranges to the reference and to the localized agents in ``poses`` as a
    two-agent problem: their world points act as reference positions (the recursion's step).
    With the neighbours' radio calibrations (b_n, k_n) given, each link's range is corrected for
    the neighbour's share, d - b_n - k_n d, so that what remains is the agent's own
    (1 + k_a) |.| + b_a (exact in b, to first order in k: the error k_n k_a |.| is below 1e-5 m
    for k ~ 1e-4 at 1 km). Rows in ``exclude`` (outliers) are left out."""
    rows = effective_rows(problem, agent, poses, exclude)
    other = _other_end(problem, agent, rows)
    ranges = problem.range_m[rows].copy()
    for j, n in enumerate(other):
        if calibrations and n != REFERENCE_INDEX and n in calibrations:
            bias_n, scale_n = calibrations[n]
            ranges[j] -= bias_n + scale_n * ranges[j]
    return RangeProblem(
        _world_points(problem, rows, other, poses), problem.local_points_of(agent, rows), ranges,
        None if problem.sigma_m is None else problem.sigma_m[rows], None if problem.time_s is None else problem.time_s[rows],
        problem.agents[agent])


def _unreached_reason(problem: NetworkProblem, agent: int, localized: set[int], params: NetworkParams) -> str:
    rows = problem.rows_of(agent)
    other = _other_end(problem, agent, rows)
    n_ref = int(np.sum(other == REFERENCE_INDEX))
    n_links = len(rows) - n_ref
    n_known = int(np.sum(np.isin(other, list(localized))))
    return (f"only {n_ref + n_known} ranges to the reference and to localized agents ({n_ref} to the reference, "
            f"{n_known} of its {n_links} to other agents reach localized ones); localizing it needs "
            f"{params.min_unique} (paper Sec. II-B; {params.model.describe()}"
            f"{', and ' + params.calibration.describe() if params.calibration else ''}), so the graph does not determine it")


def _initialize_rounds(problem: NetworkProblem, params: NetworkParams):
    """Recursive initialization; returns outcomes of localized agents, rounds, vias, reasons for the rest."""
    workers = available_cores() if params.workers is None else params.workers
    outcomes: dict[int, InitOutcome] = {}
    attempted: dict[int, InitOutcome] = {}
    round_of: dict[int, int] = {}
    via: dict[int, tuple[str, ...]] = {}
    pending = set(range(len(problem.agents)))
    rows_of = {i: problem.rows_of(i) for i in pending}
    other_of = {i: _other_end(problem, i, rows_of[i]) for i in pending}
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    flagged = np.zeros(problem.num_ranges, dtype=bool)
    rounds, needed = 0, params.min_unique
    while pending:
        known = np.array([REFERENCE_INDEX, *poses], dtype=int)
        ready = sorted(i for i in pending if np.isin(other_of[i], known).sum() >= needed)
        if not ready:
            break
        radios = {n: (o.bias_m, o.scale) for n, o in outcomes.items()}
        task_rows = {i: effective_rows(problem, i, poses) for i in ready}
        tasks = [effective_problem(problem, i, poses, radios) for i in ready]
        parallel = params.dask is not None or (workers > 1 and len(ready) >= params.parallel_min_agents)
        chunks = split(tasks, workers * params.chunks_per_worker if parallel else 1)
        results = map_chunks(_initialize_chunk, [(chunk, params.agent_params()) for chunk in chunks],
                             workers=workers if parallel else 1, dask=params.dask if parallel else None)
        for i, outcome in zip(ready, (o for chunk in results for o in chunk)):
            attempted[i] = outcome
            if outcome.outliers is not None:  # the rows its own robust solve flagged
                flagged[task_rows[i][np.array(outcome.outliers, dtype=bool)]] = True
            round_of[i] = rounds
            used = other_of[i][np.isin(other_of[i], known)]
            via[i] = tuple(problem.reference if n == REFERENCE_INDEX else problem.agents[n] for n in dict.fromkeys(used.tolist()))
            if not outcome.failure:
                outcomes[i] = outcome
        for i in ready:  # a round only builds on earlier rounds
            rot, trans = (outcomes[i].world_R_local, outcomes[i].world_t_local) if i in outcomes else (None, None)
            if rot is not None and trans is not None:
                poses[i] = (rot, trans)
        pending -= set(ready)
        rounds += 1
    reasons = {i: _unreached_reason(problem, i, set(poses), params) for i in pending}
    return outcomes, attempted, round_of, via, reasons, rounds, flagged


def _distinct_keys(points: np.ndarray, make_key, offset: int = 0) -> tuple[np.ndarray, int]:
    """One key per distinct row of ``points`` (exactly equal rows share a key), numbered from
    ``offset``; returns the keys and the next free number."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64), offset
    _, inverse = np.unique(points, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    return np.array([make_key(offset + int(j)) for j in inverse], dtype=np.int64), offset + int(inverse.max()) + 1


@dataclasses.dataclass(frozen=True)
class _AgentFrame(CentredFrame):
    """An agent's centring in the joint graph and the key of its centred pose."""

    key: int = 0


def _agent_frame(model: Model, world_centre: np.ndarray, local_points: np.ndarray, key: int) -> _AgentFrame:
    """The agent's centring: its INS points' mean, with the world centre's height for a model that
    keeps heights (as :meth:`fglocal.core.normalization.Normalization.for_problem` with a shared vertical)."""
    local_centre = local_points.mean(axis=0)
    if model.heights_known:
        local_centre = np.array([local_centre[0], local_centre[1], world_centre[2]])
    return _AgentFrame(world_centre, local_centre, key)


def _radio_keys(agent: int, calibration: RangeCalibration) -> dict:
    """The keys of agent ``agent``'s radio calibration variables (None for those not estimated)."""
    return {"bias_key": bias_key(agent) if calibration.bias else None, "scale_key": scale_key(agent) if calibration.scale else None}


def _generic(model: Model, calibration: RangeCalibration, robust: str | None = None) -> bool:
    """The model's factors (any model, calibration or a robust loss possible) rather than the 6-DOF
    integration path (position variables possible)."""
    return not isinstance(model, Pose6) or bool(calibration) or robust is not None


@dataclasses.dataclass(frozen=True)
class _Loss:
    """A robust graph's loss: gtsam's m-estimator ``kind`` at ``k_sigma`` sigma, one factor per range
    (a robust model on a batch factor would down-weight its ranges together: fglocal.factors.model)."""

    kind: str
    k_sigma: float | None
    sigma_m: np.ndarray  # (num_ranges,) each range's sigma (given, or the residuals' robust scale)

    def noises(self, rows: np.ndarray) -> list:
        return [robust_noise_model(self.kind, float(self.sigma_m[row]), self.k_sigma) for row in rows]


def _add_reference_factors(graph, values, model: Model, calibration: RangeCalibration, agent: int, frame: _AgentFrame, centred: RangeProblem,
                           gps, ins, ref_keys, ins_keys, loss: list | None = None) -> None:
    """One agent's reference ranges: the model's batch factor with its radio's calibration
    (d = (1 + k_a) |.| + b_a), one factor per range with the robust ``loss`` (its noise models),
    or the 6-DOF integration path (GPS / INS point variables possible)."""
    if loss is not None:
        for factor in model_range_factors(model, frame.key, centred.range_m, loss, centred.local_position_m, centred.ref_position_m,
                                          **_radio_keys(agent, calibration)):
            graph.add(factor)
    elif _generic(model, calibration):
        graph.add(model_range_factor(model, frame.key, centred.range_m, centred.sigma_m, centred.local_position_m, centred.ref_position_m,
                                     **_radio_keys(agent, calibration)))
    else:
        add_reference_ranges(graph, values, frame.key, centred, insert_initial=False,
                             gps_sigma_m=gps if gps.any() else None, reference_point_keys=ref_keys,
                             ins_sigma_m=ins if ins.any() else None, local_point_keys=ins_keys)


def _add_link_factor(graph, model: Model, calibration: RangeCalibration, a: int, b: int, fa: _AgentFrame, fb: _AgentFrame, ranges, sigma,
                     a_local, b_local, loss: list | None = None) -> None:
    """The ranges between agents a and b with known points: d = (1 + k_a + k_b) |.| + b_a + b_b;
    one factor per range with the robust ``loss`` (its noise models)."""
    ka, kb = _radio_keys(a, calibration), _radio_keys(b, calibration)
    keys = {"bias_keys": (ka["bias_key"], kb["bias_key"]) if calibration.bias else None,
            "scale_keys": (ka["scale_key"], kb["scale_key"]) if calibration.scale else None}
    if loss is None:
        graph.add(model_link_range_factor(model, fa.key, fb.key, ranges, sigma, a_local, b_local, **keys))
        return
    for k, noise in enumerate(loss):
        graph.add(model_link_range_factor(model, fa.key, fb.key, ranges[k:k + 1], noise, a_local[k:k + 1], b_local[k:k + 1], **keys))


def _insert_agent_values(values: gtsam.Values, model: Model, calibration: RangeCalibration, agent: int, frame: _AgentFrame,
                         pose: tuple[np.ndarray, np.ndarray], radio: tuple[float, float]) -> None:
    """Agent ``agent``'s variables at ``pose`` (world_R_local, world_t_local) and its radio's (b, k), in centred coordinates."""
    rot, trans = pose
    values.insert(frame.key, model.to_value(rot, frame.centred_translation(rot, trans)))
    for key, value in zip(_radio_keys(agent, calibration).values(), radio):
        if key is not None:
            values.insert(key, np.array([float(value)]))


def _build_graph(problem: NetworkProblem, localized: list[int], frames: Mapping[int, _AgentFrame], poses, world_centre: np.ndarray,
                 model: Model = Pose6(), calibration: RangeCalibration = RangeCalibration(), calibrations: Mapping | None = None,
                 exclude: np.ndarray | None = None, loss: _Loss | None = None):
    """The joint graph in centred coordinates; returns (graph, values, used-row mask). ``calibrations``:
    the agents' starting (bias, scale) when ``calibration`` estimates them; rows in ``exclude`` are
    left out; ``loss``: one robust factor per range."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    sigma = problem.sigma_m
    used = _between_localized(problem, localized)
    if exclude is not None:
        used &= ~exclude
    ref_rows_all = np.flatnonzero(problem.is_reference_row & used)
    ref_keys = np.zeros(problem.num_ranges, dtype=np.int64)
    ref_keys[ref_rows_all] = _distinct_keys(problem.a_point_m[ref_rows_all], reference_point_key)[0]
    ins_keys_a, ins_keys_b = np.zeros(problem.num_ranges, dtype=np.int64), np.zeros(problem.num_ranges, dtype=np.int64)
    if np.any(problem.a_sigma_m[~problem.is_reference_row] > 0) or np.any(problem.b_sigma_m > 0):
        next_key = 0
        for i in localized:  # one INS-point variable per distinct point of each agent
            rows = problem.rows_of(i)
            keys, next_key = _distinct_keys(problem.local_points_of(i, rows), local_point_key, next_key)
            at_a = problem.a_index[rows] == i
            ins_keys_a[rows[at_a]] = keys[at_a]
            ins_keys_b[rows[~at_a]] = keys[~at_a]
    for i in localized:
        frame = frames[i]
        _insert_agent_values(values, model, calibration, i, frame, poses[i], (calibrations or {}).get(i, (0.0, 0.0)))
        rows = problem.reference_rows(i)
        rows = rows[used[rows]]
        if not len(rows):
            continue
        centred = RangeProblem(problem.a_point_m[rows] - world_centre, problem.b_point_m[rows] - frame.local_centre_m,
                               problem.range_m[rows], None if sigma is None else sigma[rows], agent=problem.agents[i])
        _add_reference_factors(graph, values, model, calibration, i, frame, centred, problem.a_sigma_m[rows], problem.b_sigma_m[rows],
                               ref_keys[rows].tolist(), ins_keys_b[rows].tolist(), None if loss is None else loss.noises(rows))
    link_rows = np.flatnonzero(~problem.is_reference_row & used)
    pairs: dict[tuple[int, int], list[int]] = {}
    for row in link_rows:
        pairs.setdefault((int(problem.a_index[row]), int(problem.b_index[row])), []).append(int(row))
    for (a, b), row_list in pairs.items():
        rows = np.array(row_list)
        fa, fb = frames[a], frames[b]
        sa, sb = problem.a_sigma_m[rows], problem.b_sigma_m[rows]
        if _generic(model, calibration, None if loss is None else loss.kind):  # known points (checked by solve_network)
            _add_link_factor(graph, model, calibration, a, b, fa, fb, problem.range_m[rows], None if sigma is None else sigma[rows],
                             problem.a_point_m[rows] - fa.local_centre_m, problem.b_point_m[rows] - fb.local_centre_m,
                             None if loss is None else loss.noises(rows))
            continue
        add_link_ranges(graph, values, fa.key, fb.key, problem.a_point_m[rows] - fa.local_centre_m, problem.b_point_m[rows] - fb.local_centre_m,
                        problem.range_m[rows], None if sigma is None else sigma[rows],
                        a_ins_sigma_m=sa if sa.any() else None, a_point_keys=ins_keys_a[rows].tolist(),
                        b_ins_sigma_m=sb if sb.any() else None, b_point_keys=ins_keys_b[rows].tolist())
    return graph, values, used


def network_residuals_m(problem: NetworkProblem, poses: Mapping[int, tuple[np.ndarray, np.ndarray]], rows: np.ndarray,
                        calibrations: Mapping[int, tuple[float, float]] | None = None) -> np.ndarray:
    """(1 + k) |p_a - p_b| + b - range [m] at ``rows`` for the given world poses and the measured
    positions; b and k are the sums of the two ends' radio calibrations (the reference's 0), when given."""
    rot_a, trans_a, radio_a = _row_frames(problem.a_index[rows], poses, calibrations)
    rot_b, trans_b, radio_b = _row_frames(problem.b_index[rows], poses, calibrations)
    world_a = np.einsum("nij,nj->ni", rot_a, problem.a_point_m[rows]) + trans_a
    world_b = np.einsum("nij,nj->ni", rot_b, problem.b_point_m[rows]) + trans_b
    calibration = radio_a + radio_b  # b_a + b_b and k_a + k_b (the reference's none)
    return residuals(np.linalg.norm(world_a - world_b, axis=1), calibration[:, 0], calibration[:, 1], problem.range_m[rows])


@dataclasses.dataclass
class _Joint:
    """The joint graph and what its refinement and marginals gave."""

    frames: dict
    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    used: np.ndarray
    refinement: Refinement | None = None
    sigma_m: float | None = None
    sigma_estimated: bool = False
    covariances: dict = dataclasses.field(default_factory=dict)  # agent -> gtsam's 6x6 right-tangent covariance of world_T_local
    model_covariances: dict = dataclasses.field(default_factory=dict)  # agent -> covariance of the model's parameters at world_T_local
    model: Model = Pose6()
    calibration: RangeCalibration = RangeCalibration()
    calibrations: dict = dataclasses.field(default_factory=dict)  # agent -> its radio's (bias [m], scale [-]) at the joint estimate
    calibration_variances: dict = dataclasses.field(default_factory=dict)  # agent -> (bias variance [m^2] or None, scale variance or None)
    fit: FitTest | None = None  # the two-sided chi-square test over every range of the graph (sigma given)
    robust_sigma_m: float | None = None  # 1.4826 MAD of those residuals (sigma estimated)
    outliers: np.ndarray | None = None  # (num_ranges,) the ranges the robust stage left out (None without --robust)
    researched: dict = dataclasses.field(default_factory=dict)  # agent -> its own solve at the joint estimate (_search_branches)

    @property
    def dof(self) -> int:
        """Unknowns per agent (pose and radio calibration)."""
        return self.model.dof + self.calibration.count


def _joint_graph(problem: NetworkProblem, localized: list[int], poses: dict, calibrations: dict, params: NetworkParams,
                 exclude: np.ndarray | None = None, loss: _Loss | None = None) -> _Joint:
    """The joint graph (centred frames, factors, starting values) over the rows not in ``exclude``."""
    model, calibration = params.model, params.calibration
    world_centre = problem.a_point_m[problem.is_reference_row].mean(axis=0)
    frames = {i: _agent_frame(model, world_centre, problem.local_points_of(i), pose_key(i)) for i in localized}
    graph, values, used = _build_graph(problem, localized, frames, poses, world_centre, model, calibration, calibrations, exclude, loss)
    return _Joint(frames, graph, values, used, model=model, calibration=calibration)


def _joint_lm(joint: _Joint, localized: list[int], poses: dict, params: NetworkParams):
    """LM over the joint graph; ``poses`` and ``joint.calibrations`` updated to its answer."""
    lm = optimize_lm(joint.graph, joint.values, params.refine)  # gtsam's LM costs O(n^2) with Python factors (see that module)
    for i in localized:
        frame = joint.frames[i]
        rotation, centred_t = joint.model.from_values(lm.values, frame.key)
        poses[i] = (rotation, frame.world_translation(rotation, centred_t))
        keys = [key for key in _radio_keys(i, joint.calibration).values() if key is not None]
        joint.calibrations[i] = joint.calibration.split([lm.values.atVector(key)[0] for key in keys])
    return lm


def joint_cost_from(problem: NetworkProblem, poses: Mapping[str, tuple[np.ndarray, np.ndarray]], params: NetworkParams = NetworkParams(),
                    calibrations: Mapping[str, tuple[float, float]] | None = None) -> tuple[float, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The joint LM of the network's least-squares graph over the agents in ``poses`` (name ->
    (world_R_local, world_t_local)) started there, with their radios' (b [m], k) ``calibrations``
    (0 when not given): its final cost 0.5 sum((r / sigma)^2) (``NetworkResult.joint.final_cost``'s
    measure) and the poses it reached. A check of a solve from other starts (the truth, another
    branch: ``scripts/bench_swarm.py``), not a solver: no search, no outliers, no position variables."""
    if problem.models_position_noise:
        raise InputError("joint_cost_from runs the graph of known positions; this problem models GPS/INS position noise")
    index = {name: i for i, name in enumerate(problem.agents)}
    localized = sorted(index[name] for name in poses)
    at = {index[name]: (np.asarray(rot, dtype=float), np.asarray(trans, dtype=float)) for name, (rot, trans) in poses.items()}
    radios = {index[name]: value for name, value in (calibrations or {}).items()}
    joint = _joint_graph(problem, localized, at, {i: radios.get(i, (0.0, 0.0)) for i in localized}, params)
    lm = _joint_lm(joint, localized, at, params)
    return lm.final_cost, {problem.agents[i]: at[i] for i in localized}


def robust_outliers(problem: NetworkProblem, localized: list[int], poses: dict, calibrations: dict, params: NetworkParams,
                    flagged: np.ndarray, notes: list) -> np.ndarray:
    """The robust stage: the joint graph without the ranges the agents' own robust solves flagged,
    one m-estimator factor per range (``params.robust``), LM from the initializations (``poses``,
    ``calibrations`` updated); returns the outlier mask: every range between localized ends whose
    residual r at that joint estimate lies beyond ``outlier_sigma`` sigma (r < -limit one-sided:
    NLOS only lengthens a range; sigma given, or 1.4826 MAD of the kept rows' residuals). A range
    an agent's own solve flagged is re-admitted when the joint estimate, which sees both of its
    ends, fits it."""
    if params.robust is None:
        raise InputError("robust_outliers needs NetworkParams.robust (an m-estimator name)")
    between = np.flatnonzero(_between_localized(problem, localized))
    kept = between[~flagged[between]]
    sigma = problem.sigma_m if problem.sigma_m is not None else np.full(problem.num_ranges, _scale_m(problem, poses, calibrations, kept))
    joint = _joint_graph(problem, localized, poses, calibrations, params, flagged, _Loss(params.robust, params.robust_k, sigma))
    lm = _joint_lm(joint, localized, poses, params)
    if not lm.converged:
        notes.append(f"robust joint LM over {len(localized)} agents: {lm.stop_reason}")
    calibrations.update(joint.calibrations)
    r = network_residuals_m(problem, poses, between, calibrations)
    limit = params.outlier_sigma * (sigma[between] if problem.sigma_m is not None else _scale_m(problem, poses, calibrations, kept))
    outliers = np.zeros(problem.num_ranges, dtype=bool)  # every range re-tested at the joint estimate, those flagged before too
    outliers[between] = is_outlier(r, limit, params.one_sided)
    return outliers


def _scale_m(problem: NetworkProblem, poses: dict, calibrations: dict, rows: np.ndarray) -> float:
    """The residuals' robust scale at ``rows`` [m]: 1.4826 MAD, at least the physical floor of
    fglocal.core.problem (an exact fit has no scale to judge a range by)."""
    floor = MIN_RELATIVE_SIGMA * float(np.mean(problem.range_m))
    if not len(rows):
        return floor
    return max(1.4826 * float(np.median(np.abs(network_residuals_m(problem, poses, rows, calibrations)))), floor)


def _between_localized(problem: NetworkProblem, localized: list[int]) -> np.ndarray:
    """(num_ranges,) rows whose two ends are the reference or localized agents."""
    is_loc = np.zeros(len(problem.agents) + 1, dtype=bool)  # index -1 -> the last slot, the reference
    is_loc[localized] = True
    is_loc[REFERENCE_INDEX] = True
    return is_loc[problem.a_index] & is_loc[problem.b_index]


def _refine_jointly(problem: NetworkProblem, localized: list[int], poses: dict, calibrations: dict, params: NetworkParams, timings: dict,
                    notes: list, exclude: np.ndarray | None = None, outcomes: Mapping[int, InitOutcome] | None = None,
                    round_of: Mapping[int, int] | None = None) -> _Joint:
    """Build the joint graph (without the rows in ``exclude``), run LM over it (updating ``poses``),
    search the linked agents' other branches (:func:`_search_branches`, given the ``outcomes``),
    estimate sigma, and take the marginals."""
    t0 = time.perf_counter()
    joint = _joint_graph(problem, localized, poses, calibrations, params, exclude)
    joint.outliers = exclude
    timings["graph"] = time.perf_counter() - t0
    if not localized:
        return joint
    t0 = time.perf_counter()
    lm = _joint_lm(joint, localized, poses, params)
    first_lm = lm
    timings["joint_lm"] = time.perf_counter() - t0
    if params.branch_search and outcomes is not None and exclude is None and not problem.models_position_noise:
        t0 = time.perf_counter()
        lm, iterations = _search_branches(problem, localized, poses, joint, params, outcomes, round_of or {}, lm, notes)
        timings["branch_search"] = time.perf_counter() - t0
    else:
        iterations = lm.iterations
    reason = f"joint LM over {len(localized)} agents: {lm.stop_reason}"
    if not lm.converged:
        notes.append(reason)
    first = poses[localized[0]]
    joint.refinement = Refinement(first[0], first[1], "lm_joint", iterations, first_lm.initial_cost, lm.final_cost, lm.converged, reason,
                                  timings["joint_lm"] + timings.get("branch_search", 0.0), *joint.calibrations[localized[0]])
    variance_scale = _noise_and_fit(problem, poses, joint, len(localized), notes)
    t0 = time.perf_counter()
    if params.marginals and variance_scale is not None:
        _marginals(joint, lm.values, poses, localized, variance_scale, notes)
    timings["marginals"] = time.perf_counter() - t0
    return joint


#: Passes of the branch search (:func:`_search_branches`): each re-solves linked agents against their neighbours at the
#: joint estimate and, when one moved to a lower minimum, runs the joint LM again from there.
BRANCH_PASSES = 3
#: Another branch of an agent is distinct from its pose when their rotations differ by more than this [rad] ...
BRANCH_DISTINCT_RAD = 1e-3
#: ... or their translations by more than this fraction of the mean range.
BRANCH_DISTINCT_REL = 1e-3
#: A branch is taken when it lowers the joint cost by more than this fraction of it (above its round-off).
BRANCH_MIN_GAIN_REL = 1e-9
#: Joint LM restarts from the linked agents' other minima when agents are still rejected.
BRANCH_RESTARTS = 8


def _linked_agents(problem: NetworkProblem, localized: list[int], used: np.ndarray) -> list[int]:
    """The localized agents with at least one link (a range to another agent) in the joint graph."""
    link_rows = np.flatnonzero(used & ~problem.is_reference_row)
    ends = set(problem.a_index[link_rows].tolist()) | set(problem.b_index[link_rows].tolist())
    return [i for i in localized if i in ends]


def _neighbours(problem: NetworkProblem, agent: int, used: np.ndarray) -> set[int]:
    rows = problem.rows_of(agent)
    return set(_other_end(problem, agent, rows[used[rows]]).tolist()) - {REFERENCE_INDEX}


def _distinct_pose(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], length_m: float) -> bool:
    return geodesic_angle_rad(a[0], b[0]) > BRANCH_DISTINCT_RAD or float(np.linalg.norm(np.asarray(a[1]) - np.asarray(b[1]))) > BRANCH_DISTINCT_REL * length_m


def _own_cost(problem: NetworkProblem, rows: np.ndarray, poses: Mapping, calibrations: Mapping) -> float:
    """0.5 sum((r / sigma)^2) over ``rows`` (sigma 1 when not given): the joint graph's cost of those rows."""
    r = network_residuals_m(problem, poses, rows, calibrations)
    sigma = 1.0 if problem.sigma_m is None else problem.sigma_m[rows]
    return 0.5 * float(np.sum((r / sigma) ** 2))


def _rejected_agents(problem: NetworkProblem, agents: list[int], poses: dict, joint: _Joint) -> list[int]:
    """The ``agents`` whose own ranges the fit test rejects at the current joint estimate (those
    that would be ``inconsistent``; a sigma too large for every range is no agent's doing)."""
    _noise_and_fit(problem, poses, joint, len(joint.frames), [])
    if joint.fit is not None and joint.fit.rejected and joint.fit.side == "too_large":
        return []
    return [i for i in agents if _agent_fit(problem, i, poses, joint, _rows_used(problem, i, joint)).findings]


def _rows_used(problem: NetworkProblem, agent: int, joint: _Joint) -> np.ndarray:
    rows = problem.rows_of(agent)
    return rows[joint.used[rows]]


def _restart_lm(problem: NetworkProblem, localized: list[int], poses: dict, calibrations: Mapping, joint: _Joint, params: NetworkParams) -> LmOutcome:
    """The joint LM from ``poses`` and ``calibrations`` (updated to its answer)."""
    values = gtsam.Values()
    for i in localized:
        _insert_agent_values(values, joint.model, joint.calibration, i, joint.frames[i], poses[i], calibrations.get(i, (0.0, 0.0)))
    joint.values = values
    joint.calibrations = dict(calibrations)
    return _joint_lm(joint, localized, poses, params)


def _branches(outcome: InitOutcome | None) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """(rotation, translation, b, k) of every alternative of an agent's own solve."""
    return [] if outcome is None else [(alt.world_R_local, np.asarray(alt.world_t_local), alt.range_bias_m or 0.0, alt.range_scale or 0.0)
                                       for alt in outcome.alternatives if alt.world_R_local is not None and alt.world_t_local is not None]


def _own_branch(problem: NetworkProblem, i: int, localized: list[int], poses: dict, joint: _Joint, init: InitOutcome | None,
                agent_params: SolveParams, length_m: float, gain_floor: float):
    """Agent i solved again on its own ranges with every neighbour at the joint estimate
    (:func:`initialize_agent`); returns that outcome and the (rotation, translation, b, k) of the
    distinct minimum, of that solve or of its initialization ``init``, whose own cost is lowest and
    below its current one by more than ``gain_floor``, or None."""
    rows = _rows_used(problem, i, joint)
    others = {n: poses[n] for n in localized if n != i}
    outcome = initialize_agent(effective_problem(problem, i, others, joint.calibrations), params=agent_params)
    candidates = [] if outcome.failure or outcome.world_R_local is None or outcome.world_t_local is None \
        else [(outcome.world_R_local, np.asarray(outcome.world_t_local), outcome.bias_m, outcome.scale)]
    candidates += _branches(outcome) + _branches(init)
    best, best_cost = None, _own_cost(problem, rows, poses, joint.calibrations) - gain_floor
    for rot, trans, bias, scale in candidates:
        if _distinct_pose((rot, trans), poses[i], length_m):
            cost = _own_cost(problem, rows, {**poses, i: (rot, trans)}, {**joint.calibrations, i: (bias, scale)})
            if cost < best_cost:
                best, best_cost = (rot, trans, bias, scale), cost
    return outcome, best


@dataclasses.dataclass
class _BranchSearch:
    """The state of :func:`_search_branches`: the last joint LM, the iterations of every LM run and
    one sentence per move."""

    lm: LmOutcome
    iterations: int
    moves: list = dataclasses.field(default_factory=list)


def _branch_passes(problem: NetworkProblem, todo: list[int], linked: list[int], localized: list[int], poses: dict, joint: _Joint,
                   params: NetworkParams, outcomes: Mapping[int, InitOutcome], state: _BranchSearch) -> None:
    """Step 1 of :func:`_search_branches` from the agents ``todo``: move each to its lowest own
    minimum at the joint estimate, then the joint LM; again around the agents moved."""
    length, agent_params = float(np.mean(problem.range_m)), params.agent_params()
    for _ in range(BRANCH_PASSES):
        moved = []
        with warnings.catch_warnings(), compiled.expected_calls(len(todo)):
            warnings.simplefilter("ignore")
            for i in todo:
                joint.researched[i], best = _own_branch(problem, i, localized, poses, joint, outcomes.get(i), agent_params, length,
                                                        BRANCH_MIN_GAIN_REL * max(state.lm.final_cost, 0.0))
                if best is not None:
                    poses[i], joint.calibrations[i] = (best[0], best[1]), (best[2], best[3])
                    moved.append(i)
        if not moved:
            return
        before = state.lm.final_cost
        state.lm = _restart_lm(problem, localized, poses, joint.calibrations, joint, params)
        state.iterations += state.lm.iterations
        state.moves.append(f"{', '.join(problem.agents[i] for i in moved)} (joint cost {before:.6g} -> {state.lm.final_cost:.6g})")
        border = set(moved).union(*(_neighbours(problem, i, joint.used) for i in moved))
        todo = [i for i in linked if i in border]


def _joint_restarts(problem: NetworkProblem, rejected: list[int], linked: list[int], localized: list[int], poses: dict, joint: _Joint,
                    params: NetworkParams, outcomes: Mapping[int, InitOutcome], state: _BranchSearch) -> int | None:
    """Step 2 of :func:`_search_branches`: the joint LM from each other minimum of the linked agents
    (the ``rejected`` first), one agent moved at a time; the lowest joint cost kept (``poses``,
    ``joint.calibrations`` and ``state`` updated). Returns the agent moved, or None."""
    length = float(np.mean(problem.range_m))
    order = rejected + [i for i in linked if i not in rejected]
    starts = [(i, branch) for i in order for branch in _branches(joint.researched.get(i)) + _branches(outcomes.get(i))
              if _distinct_pose(branch[:2], poses[i], length)][:BRANCH_RESTARTS]
    best, radios_now = None, dict(joint.calibrations)
    for i, (rot, trans, bias, scale) in starts:
        trial_poses = {**poses, i: (rot, trans)}
        trial = _restart_lm(problem, localized, trial_poses, {**radios_now, i: (bias, scale)}, joint, params)
        state.iterations += trial.iterations
        if trial.final_cost < (state.lm.final_cost if best is None else best[2].final_cost) - BRANCH_MIN_GAIN_REL * max(state.lm.final_cost, 0.0):
            best = (i, trial_poses, trial, dict(joint.calibrations))
    if best is None:
        joint.calibrations = radios_now  # the poses never left the answer kept
        return None
    i, trial_poses, trial, radios = best
    state.moves.append(f"{problem.agents[i]} (a joint restart; joint cost {state.lm.final_cost:.6g} -> {trial.final_cost:.6g})")
    poses.update(trial_poses)
    state.lm, joint.calibrations = trial, radios
    return i


def _search_branches(problem: NetworkProblem, localized: list[int], poses: dict, joint: _Joint, params: NetworkParams,
                     outcomes: Mapping[int, InitOutcome], round_of: Mapping[int, int], lm: LmOutcome, notes: list) -> tuple[LmOutcome, int]:
    """Escape the local minima of the joint LM that a linked agent's wrong branch holds it in.

    1. **Own minima at the joint estimate** (:func:`_branch_passes`). Each linked agent whose
       initialization found other minima or whose ranges the fit test rejects is solved again on its
       own ranges with every neighbour held at the joint estimate (:func:`initialize_agent`: the
       model's starts and the multi-hypothesis search). With the others fixed the change of the
       joint cost is the change of the agent's own rows' cost, so a distinct minimum there (or of its
       initialization) with a lower own cost is a lower joint cost: the agent moves to the lowest.
       When any moved, the joint LM runs again from there (its cost can only fall) and the agents
       that moved or border one are searched again; at most ``BRANCH_PASSES`` passes.
    2. **Joint restarts** (:func:`_joint_restarts`). If agents are still rejected, the joint LM is
       restarted from each other minimum of the linked agents (the rejected first, then in round
       order; at most ``BRANCH_RESTARTS``), one agent moved at a time, and the lowest joint cost is
       kept (a neighbour dragged by the wrong branch makes the right one look worse with the others
       fixed); then step 1 again around the agent moved.

    Deterministic; the joint cost never rises; a network without links costs nothing. Returns the
    last LM and the iterations of every LM run; ``poses`` and ``joint.calibrations`` hold the
    answer, ``joint.researched`` each searched agent's last own solve (its alternatives at the
    joint estimate)."""
    linked = sorted(_linked_agents(problem, localized, joint.used), key=lambda k: (round_of.get(k, 0), k))
    state = _BranchSearch(lm, lm.iterations)
    if not linked:
        return lm, state.iterations
    rejected = _rejected_agents(problem, linked, poses, joint)
    _branch_passes(problem, [i for i in linked if outcomes[i].alternatives or i in rejected], linked, localized, poses, joint, params, outcomes,
                   state)
    rejected = _rejected_agents(problem, linked, poses, joint)
    moved = _joint_restarts(problem, rejected, linked, localized, poses, joint, params, outcomes, state) if rejected else None
    if moved is not None:
        _branch_passes(problem, [n for n in linked if n in {moved} | _neighbours(problem, moved, joint.used)], linked, localized, poses, joint,
                       params, outcomes, state)
    if state.moves:
        notes.append(f"the joint LM had stopped in a local minimum: moved to another branch of {'; then '.join(state.moves)} "
                     "(each agent's own minima searched with its neighbours at the joint estimate)")
    return state.lm, state.iterations


def _noise_and_fit(problem: NetworkProblem, poses: dict, joint: _Joint, count: int, notes: list) -> float | None:
    """The fit test over every range (sigma given) or sigma from the residuals with M - dof K degrees
    of freedom; returns what multiplies the graph's marginals (None: no covariance)."""
    all_rows = np.flatnonzero(joint.used)
    r_all = network_residuals_m(problem, poses, all_rows, joint.calibrations)
    if not problem.models_position_noise:  # the range residuals at the measured positions: the fit test's input
        robust_sigma = 1.4826 * float(np.median(np.abs(r_all)))
        # an exact fit (a residual scale below the physical floor of fglocal.core.problem) has no scale to judge a range by
        joint.robust_sigma_m = robust_sigma if robust_sigma >= MIN_RELATIVE_SIGMA * float(np.mean(problem.range_m[all_rows])) else None
        joint.fit = None if problem.sigma_m is None else fit_test(r_all, problem.sigma_m[all_rows], joint.dof * count)
    if problem.sigma_m is not None:
        return 1.0
    redundancy = len(all_rows) - joint.dof * count
    joint.sigma_estimated = True
    if redundancy <= 0:
        notes.append(f"sigma unknown and no redundancy (ranges - {joint.dof} x agents <= 0): no covariances; pass --sigma")
        return None
    joint.sigma_m = float(np.sqrt(np.sum(r_all**2) / redundancy))
    return joint.sigma_m**2


def _marginals(joint: _Joint, values: gtsam.Values, poses: dict, localized: list[int], variance_scale: float, notes: list) -> None:
    """Each agent's covariances from the joint graph's marginals (the model's, mapped as one agent's
    solve maps them; its radio's calibration variances)."""
    try:
        marginals = gtsam.Marginals(joint.graph, values)
        for i in localized:
            centred = marginals.marginalCovariance(joint.frames[i].key) * variance_scale
            joint.covariances[i], joint.model_covariances[i] = joint.frames[i].model_covariances_to_world(joint.model, poses[i][0], centred)
            radio = _radio_keys(i, joint.calibration)
            joint.calibration_variances[i] = tuple(None if key is None else float(marginals.marginalCovariance(key)[0, 0]) * variance_scale
                                                   for key in radio.values())
    except RuntimeError as exc:  # gtsam: indeterminant linear system
        notes.append(f"marginals failed ({str(exc).splitlines()[0]}); covariances are null")


def _localized_result(problem: NetworkProblem, i: int, outcome: InitOutcome, poses: dict, joint: _Joint, rows_used: np.ndarray,
                      ambiguous_via: list[str], timings: dict, params: NetworkParams, regions: dict, rows_reported: np.ndarray) -> AgentResult:
    """One localized agent at the joint estimate: the pipeline's observability stage on its own ranges
    (neighbours held at the joint estimate), its initialization's ambiguity carried over (the joint
    graph cannot resolve it: later agents were placed on the branch this one chose), its 95 % region
    (:func:`_agent_region`), and the status decided from the findings, with the determination judged
    on the region (:mod:`fglocal.pipeline.determination`), or on the joint marginal's 95 % ellipsoids
    without one. ``rows_used``: its rows in the graph (the fit, the region); ``rows_reported``: those
    and the outliers left out (residuals, waypoints, outlier flags)."""
    name = problem.agents[i]
    rot, trans = poses[i]
    own = effective_problem(problem, i, poses, joint.calibrations, joint.outliers)  # its neighbours' radios' share taken off its links
    model = joint.model
    bias, scale = joint.calibrations.get(i, (0.0, 0.0))
    observability = assess(own, rot, trans, model, joint.calibration, scale=scale)
    findings = list(observability.findings) + list(outcome.ambiguity)
    if ambiguous_via:
        findings.append(Finding(Code.AMBIGUOUS_VIA, f"localized via {', '.join(ambiguous_via)}: its pose holds only as far as theirs does, "
                                "and theirs is not settled"))
    fit = _agent_fit(problem, i, poses, joint, rows_used)
    findings += fit.findings
    covariance = joint.covariances.get(i)
    local_points = problem.local_points_of(i, rows_reported)
    pose = gtsam.Pose3(gtsam.Rot3(rot), trans)
    sigmas = None if covariance is None else world_sigmas(pose, covariance, local_points)
    region = _agent_region(problem, i, outcome, poses, joint, rows_used, own, observability, findings, params.region, timings, regions)
    if observability.observable and (sigmas is not None or region is not None):
        findings += weak_findings(region, sigmas, own, model.waypoint_dims, model.heights_known, params.accuracy_m)
    status, reason = decide_status(findings)
    if status == Status.UNOBSERVABLE:
        return AgentResult.failed(name, reason, len(problem.rows_of(i)), status=Status.UNOBSERVABLE, initial=outcome.initial,
                                  timings_s=timings, findings=tuple(findings), model=model.name, dof=joint.dof)
    residuals = network_residuals_m(problem, poses, rows_reported, joint.calibrations)
    sigma_rows = None if problem.sigma_m is None else problem.sigma_m[rows_reported]
    outliers = None if joint.outliers is None else tuple(bool(x) for x in joint.outliers[rows_reported])
    robust = outliers is not None
    refinement = None if joint.refinement is None else dataclasses.replace(joint.refinement, world_R_local=rot, world_t_local=trans, bias_m=bias, scale=scale)
    return AgentResult.compose(
        name, status, reason, num_measurements=len(rows_reported), model=model.name, dof=joint.dof,
        pose=PosePart(rot, trans, local_points),
        fit=FitPart(residuals, 1.0 if sigma_rows is None else sigma_rows, float(np.mean(sigma_rows)) if sigma_rows is not None else joint.sigma_m,
                    joint.sigma_estimated, outliers, fit.test),
        calibration=_calibration_part(joint, i),
        uncertainty=UncertaintyPart(covariance, joint.model_covariances.get(i), sigmas, region),
        diagnostics=DiagnosticsPart(tuple(findings), notes=outcome.notes, fisher=observability.fisher, initial=outcome.initial, refinement=refinement,
                                    timings_s=timings, alternatives=outcome.alternatives, observability=observability, init_method=outcome.init_method,
                                    robust=params.robust if robust else None, robust_k_sigma=params.agent_params().robust_k_sigma if robust else None))


def _with_branches(outcome: InitOutcome, researched: InitOutcome | None, pose: tuple[np.ndarray, np.ndarray], length_m: float) -> InitOutcome:
    """The agent's initialization with what its own solve at the joint estimate found (``researched``,
    :func:`_search_branches`): its ambiguity added (codes the initialization did not have), and the
    alternatives of both that are distinct from the reported ``pose``."""
    if researched is None:
        return outcome
    codes = {f.code for f in outcome.ambiguity}
    ambiguity = outcome.ambiguity + tuple(Finding(f.code, f"with its neighbours at the joint estimate: {f.message}") for f in researched.ambiguity
                                          if f.code not in codes)
    alternatives = tuple(alt for alt in (*outcome.alternatives, *researched.alternatives)
                         if _distinct_pose((alt.world_R_local, alt.world_t_local), pose, length_m))
    return dataclasses.replace(outcome, ambiguity=ambiguity, alternatives=alternatives)


def _calibration_part(joint: _Joint, i: int) -> CalibrationPart:
    """Agent i's radio calibration (as one agent's solve reports it)."""
    bias, scale = joint.calibrations.get(i, (0.0, 0.0))
    var_b, var_k = joint.calibration_variances.get(i, (None, None))
    return CalibrationPart(joint.calibration.bias, bias, var_b, joint.calibration.scale, scale, var_k)


@dataclasses.dataclass(frozen=True)
class _Seed:
    """A minimum to explore the region from: the pose and the agent's radio calibration (b [m], k)."""

    world_R_local: np.ndarray
    world_t_local: np.ndarray
    bias_m: float = 0.0
    scale: float = 0.0


def _agent_region(problem: NetworkProblem, i: int, outcome: InitOutcome, poses: dict, joint: _Joint, rows_used: np.ndarray,
                  own: RangeProblem, observability, findings: list, settings: RegionSettings | None, timings: dict,
                  regions: dict) -> Region | None:
    """The agent's likelihood-ratio 95 % region of the joint graph (:mod:`fglocal.network.regions`),
    explored from its joint estimate and the alternatives its initialization found; a finding when
    it is not the Gaussian ellipsoid (as for one agent). None when skipped, not observable, not
    consistent, with position noise modelled, with --robust, or with a radio calibration on a linked agent (solve_network
    notes it; a star agent's calibrated region is its single-agent one, the calibration profiled out)."""
    if settings is None or (joint.calibration and not is_star(problem, rows_used)) or joint.outliers is not None or not observability.observable \
            or has(findings, Code.INCONSISTENT_RANGES, Code.ROTATION_UNDETERMINED):
        return None
    t0 = time.perf_counter()
    if len(rows_used) > REGION_MAX_ROWS:
        settings = dataclasses.replace(settings, method="gaussian")
    bias, scale = joint.calibrations.get(i, (0.0, 0.0))
    rot, trans = poses[i]
    seeds = [_Seed(rot, trans, bias, scale)] + [_Seed(alt.world_R_local, alt.world_t_local, alt.range_bias_m or 0.0, alt.range_scale or 0.0)
                                                for alt in outcome.alternatives]
    residual_dof = int(np.sum(joint.used)) - joint.dof * len(joint.frames)
    region = agent_region(problem, i, poses, joint.used, rows_used, joint.covariances, joint.sigma_m, residual_dof, settings, own, seeds, regions,
                          joint.model, joint.calibration)
    timings["region"] = time.perf_counter() - t0
    if region is not None:
        regions[i] = region
        finding = non_gaussian_finding(region)
        if finding is not None:
            findings.append(finding)
    return region


def _agent_fit(problem: NetworkProblem, i: int, poses: dict, joint: _Joint, rows_used: np.ndarray) -> LinkFit:
    """The agent's fit test at the joint estimate (:func:`fglocal.pipeline.consistency.link_fit`); none with position noise modelled."""
    if problem.models_position_noise or (joint.fit is None and joint.robust_sigma_m is None):
        return LinkFit(None, ())
    other = _other_end(problem, i, rows_used)
    labels = [problem.reference if n == REFERENCE_INDEX else problem.agents[n] for n in other]
    sigma = None if problem.sigma_m is None else problem.sigma_m[rows_used]
    return link_fit(network_residuals_m(problem, poses, rows_used, joint.calibrations), sigma, labels, rows_used, joint.fit, joint.robust_sigma_m,
                    joint.dof)


def _reported_rows(joint: _Joint, rows: np.ndarray) -> np.ndarray:
    """The rows a localized agent reports (residuals, waypoints, outlier flags): those of the joint
    graph and, with --robust, the ranges between localized ends it left out as outliers."""
    between = joint.used if joint.outliers is None else joint.used | joint.outliers
    return rows[between[rows]]


def _agent_timings(outcome: InitOutcome | None) -> dict:
    timings = {} if outcome is None else {"sdp_init": outcome.seconds}
    if outcome is not None and outcome.initial is not None and outcome.initial.sdp is not None:
        timings.update(sdp_compile=outcome.initial.sdp.compile_s, sdp_solve=outcome.initial.sdp.solve_s)
    return timings


def solve_network(problem: NetworkProblem, params: NetworkParams = NetworkParams()) -> NetworkResult:
    """Localize every agent of ``problem`` that its ranges determine; report the others, and those
    whose own ranges leave more than one solution as ambiguous with their alternatives.

    Raises:
        ProblemError: position noise is modelled but the range sigma is unknown.
        InputError: ``problem`` is not a NetworkProblem.
    """
    if not isinstance(problem, NetworkProblem):
        raise InputError(f"solve_network takes a NetworkProblem, got {type(problem).__name__}; "
                         "read a links CSV with fglocal.read_links_csv or build one with NetworkProblem.from_star")
    start = time.perf_counter()
    if problem.models_position_noise and _generic(params.model, params.calibration, params.robust):
        raise InputError(f"{problem.source}: GPS/INS position variables are modelled for 6-DOF poses without a range calibration or robust "
                         f"loss only (their point variables enter the range through the Pose3 chart of range_factor_with_point_variables, "
                         f"a least-squares factor without b or k), here model {params.model.name!r}"
                         f"{' with ' + params.calibration.describe() if params.calibration else ''}{' robust' if params.robust else ''}; "
                         "drop --gps-sigma/--ins-sigma, or --model/--estimate-bias/--estimate-scale/--robust")
    if problem.models_position_noise and problem.sigma_m is None:
        raise ProblemError(f"{problem.source}: GPS/INS position noise is modelled but the range sigma is unknown; "
                           "give a sigma column or --sigma (an estimated sigma cannot be split from known position noise)")
    notes: list[str] = []
    t0 = time.perf_counter()
    outcomes, attempted, round_of, via, reasons, rounds, flagged = _initialize_rounds(problem, params)
    timings = {"sdp_init": time.perf_counter() - t0}
    localized = sorted(outcomes)
    poses = {i: (outcomes[i].world_R_local, outcomes[i].world_t_local) for i in localized}
    calibrations = {i: (outcomes[i].bias_m, outcomes[i].scale) for i in localized}
    outliers = None
    if params.robust is not None and localized:
        t0 = time.perf_counter()
        outliers = robust_outliers(problem, localized, poses, calibrations, params, flagged, notes)
        timings["robust_lm"] = time.perf_counter() - t0
    joint = _refine_jointly(problem, localized, poses, calibrations, params, timings, notes, outliers, outcomes, round_of)
    outcomes = {i: _with_branches(outcome, joint.researched.get(i), poses[i], float(np.mean(problem.range_m))) if i in poses else outcome
                for i, outcome in outcomes.items()}
    if (params.calibration or params.robust) and params.region is not None:
        why = ([f"{params.calibration.describe()} estimated for a linked agent (the joint profiles hold no calibration variables; a star "
                "agent's region is its own, the calibration profiled out)"] if params.calibration else []) \
            + (["--robust (the regions' profiles know no flagged ranges)"] if params.robust else [])
        notes.append(f"no region_95 with {' and '.join(why)}: the covariances are the joint marginals (the least-squares refit's) "
                     "and weak is judged on their 95 % ellipsoids")

    agents: dict[str, AgentResult] = {}
    localization: dict[str, AgentLocalization] = {}
    for i, name in enumerate(problem.agents):  # in round order: a neighbour's verdict is known before its dependants'
        rows = problem.rows_of(i)
        n_ref = int(np.sum(problem.a_index[rows] == REFERENCE_INDEX))
        rows_used = rows[joint.used[rows]] if i in outcomes else rows[:0]
        rows_reported = _reported_rows(joint, rows) if i in outcomes else rows[:0]
        localization[name] = AgentLocalization(round_of.get(i), via.get(i, ()), n_ref, len(rows) - n_ref, len(rows_used),
                                               tuple(rows_reported.tolist()))
        outcome = attempted.get(i)
        if i in outcomes and outcome is not None:
            continue
        if outcome is None:
            agents[name] = AgentResult.failed(name, reasons[i], len(rows), status=Status.UNOBSERVABLE, model=params.model.name, dof=params.dof)
        else:
            status = Status.UNOBSERVABLE if outcome.unobservable else Status.FAILED
            agents[name] = AgentResult.failed(name, outcome.failure, len(rows), status=status, initial=outcome.initial, timings_s=_agent_timings(outcome),
                                              model=params.model.name, dof=params.dof)
    unsettled: dict[str, str] = {}  # agents whose pose another's placement cannot lean on: name -> why
    regions: dict[int, Region] = {}  # the agents' regions so far, in round order (a linked agent's candidates)
    for i in sorted(outcomes, key=lambda k: round_of[k]):
        name, outcome = problem.agents[i], outcomes[i]
        rows = problem.rows_of(i)
        rows_used = rows[joint.used[rows]]
        via_ambiguous = [f"{v} ({unsettled[v]})" for v in via.get(i, ()) if v in unsettled]
        agents[name] = _localized_result(problem, i, outcome, poses, joint, rows_used, via_ambiguous, _agent_timings(outcome), params, regions,
                                         _reported_rows(joint, rows))
        status = agents[name].status
        if status == Status.AMBIGUOUS:  # another solution fits its ranges as well (its own, or a neighbour's)
            unsettled[name] = "ambiguous: its ranges leave more than one solution"
        elif status == Status.INCONSISTENT:  # the joint estimate does not fit its ranges (a wrong branch, a local minimum, outliers)
            unsettled[name] = "inconsistent: its ranges do not fit the joint estimate"
    agents = {name: agents[name] for name in problem.agents}  # input order
    flagged_out = 0 if joint.outliers is None else int(np.sum(joint.outliers))
    dropped = int(np.sum(~joint.used)) - flagged_out
    if dropped:
        notes.append(f"{dropped} ranges touch agents that are not localized and are left out of the joint graph")
    if flagged_out:
        notes.append(f"{flagged_out} ranges flagged as outliers (robust) are left out of the least-squares refit")
    keys = [gtsam.Symbol(key).chr() for key in joint.values.keys()]
    graph_size = {"poses": len(localized), "reference_points": keys.count(ord(REFERENCE_POINT_SYMBOL)),
                  "ins_points": keys.count(ord(LOCAL_POINT_SYMBOL)), "factors": joint.graph.size()}
    timings["region"] = sum(agent.timings_s.get("region", 0.0) for agent in agents.values())
    timings["total"] = time.perf_counter() - start
    return NetworkResult(agents, localization, problem.reference, problem.source, joint.sigma_m, joint.sigma_estimated, joint.refinement,
                         rounds, timings, tuple(notes), graph_size)
