"""The one entry point for an agent: the rigid pipeline, or the INS drift chain.

:func:`solve_agent` runs :func:`fglocal.pipeline.solve.solve_rigid` (stages 1-10, docs/design.md)
when the agent's INS frame is rigid over the window, and :func:`fglocal.drift.chain.solve_drift`
(a chain of waypoint variables seeded by the rigid pipeline on one window) when
``params.ins_drift`` is set. It sits above both, so that the pipeline never imports the drift
chain that is built on it (dependencies point one way).
"""

from __future__ import annotations

from fglocal.core.parallel import map_chunks, split
from fglocal.core.problem import RangeProblem, StarProblem
from fglocal.drift.chain import check_drift_input, solve_drift
from fglocal.errors import InputError
from fglocal.pipeline import solve as rigid
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.result import AgentResult, StarResult


def check_solvable(problem: RangeProblem, params: SolveParams = SolveParams()) -> None:
    """Raise :class:`fglocal.errors.ProblemError` when ``problem`` cannot be solved under ``params``
    (too few ranges, a trajectory that stands still, a drift spec the rows cannot carry)."""
    rigid.check_solvable(problem, params)
    if params.ins_drift is not None:
        check_drift_input(problem, params)


def solve_agent(problem: RangeProblem, params: SolveParams = SolveParams(), initial=None) -> AgentResult:
    """Estimate ``world_T_local`` for one agent, with its covariance, alternatives and diagnostics.

    Args:
        problem: the agent's measurements.
        params: the model, the options (robust, bias, scale, INS drift), initializer, search, refiner and their settings.
        initial: a caller's own initial value (a ``gtsam.Pose3`` world_T_local, or an
            ``InitialEstimate``): refined without the search (rigid frames only).

    Raises:
        ProblemError: too few measurements for the model, or a stationary trajectory (see :func:`check_solvable`).
        InputError: ``problem`` or ``initial`` is not of the expected type.
    """
    if isinstance(params, SolveParams) and params.ins_drift is not None:
        if initial is not None:
            raise InputError("initial: the drift chain seeds itself from its first determined window; drop initial= or params.ins_drift")
        if not isinstance(problem, RangeProblem):
            raise InputError(f"solve_agent takes a RangeProblem (one agent's measurements), got {type(problem).__name__}; "
                             "build one with fglocal.RangeProblem(ref_position_m, local_position_m, range_m) or read a CSV")
        check_solvable(problem, params)
        return solve_drift(problem, params)
    return rigid.solve_rigid(problem, params, initial)


def solve(star: StarProblem, params: SolveParams = SolveParams(), workers: int = 1, dask: str | None = None) -> StarResult:
    """Solve every agent of a star problem on its own (paper Remark, Sec. III): serially, or the
    agents shared among ``workers`` local processes or a Dask scheduler (``dask``: an address or
    "local"; :func:`fglocal.core.parallel.map_chunks`). The results do not depend on how."""
    if not isinstance(star, StarProblem):
        raise InputError(f"solve takes a StarProblem (several agents), got {type(star).__name__}; for one agent call solve_agent")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"workers must be a whole number >= 1 (1: serial), got {workers!r}")
    items = list(star.agents.items())
    chunks = [(chunk, params) for chunk in split(items, workers if dask is None else max(workers, len(items)))]
    solved = map_chunks(_solve_chunk, chunks, workers, dask) if (workers > 1 and len(items) > 1) or dask is not None else [_solve_chunk(c) for c in chunks]
    return StarResult({name: result for chunk in solved for name, result in chunk}, star.source)


def _solve_chunk(chunk) -> list[tuple[str, AgentResult]]:
    """One worker's share of a star: [(name, result)] (top level: it is pickled to the workers)."""
    items, params = chunk
    return [(name, solve_agent(problem, params)) for name, problem in items]
