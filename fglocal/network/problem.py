"""The multi-agent problem: one reference, many GPS-denied agents, ranges between any two of them.

Every range is one row of a link table (the links CSV, :func:`fglocal.io.csv_files.read_links_csv`):
ends ``a`` and ``b`` are agent names; the reference's point is in world coordinates, every other
agent's point is its INS position in its own local frame; the row's range is the distance between
the two world points. Rows are stored with the reference, when it is one of the ends, as end ``a``
(a range is symmetric, so swapping the ends changes nothing).

Optional per-row position noise (the GPS-noise and INS-noise options): ``a_sigma_m`` and
``b_sigma_m`` give each end's 1-sigma per axis [m]: GPS error for the reference's end, INS error
for an agent's end; a row of zeros means "exact" (the point is data, not a variable).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence

import numpy as np

from fglocal.core.checks import measured_array, per_axis_sigmas
from fglocal.core.problem import RangeProblem, StarProblem
from fglocal.errors import InputError

#: Default name of the reference (GPS-equipped) agent.
DEFAULT_REFERENCE = "ref"


@dataclasses.dataclass(frozen=True)
class NetworkProblem:
    """Ranges among a reference and GPS-denied agents (one row per range).

    Attributes:
        a, b: (M,) names of the two ends of each range; the reference, when it is an end, is ``a``.
        a_point_m, b_point_m: (M, 3) each end's position [m]: world coordinates for the
            reference, the agent's INS position in its local frame otherwise.
        range_m: (M,) measured distances [m], > 0.
        sigma_m: (M,) range standard deviations [m], or None when unknown (then estimated from
            the residuals).
        a_sigma_m, b_sigma_m: (M, 3) 1-sigma per axis of each end's position [m] (GPS for the
            reference, INS for an agent); rows of zeros mean exact. Given as None, a scalar, 3
            per-axis values, (M, 1) one value per range, or (M, 3).
        time_s: (M,) measurement times [s], or None.
        reference: the reference agent's name.
        source: where the problem came from (a file name), for messages.

    Derived: ``agents`` (GPS-denied agents in order of first appearance) and ``a_index`` /
    ``b_index`` (M,) indices into ``agents``, -1 for the reference.
    """

    a: Sequence[str]
    b: Sequence[str]
    a_point_m: np.ndarray
    b_point_m: np.ndarray
    range_m: np.ndarray
    sigma_m: np.ndarray | None = None
    a_sigma_m: np.ndarray = None  # type: ignore[assignment]  # None given: exact (normalised to zeros)
    b_sigma_m: np.ndarray = None  # type: ignore[assignment]
    time_s: np.ndarray | None = None
    reference: str = DEFAULT_REFERENCE
    source: str = "network"
    agents: tuple[str, ...] = dataclasses.field(init=False)
    a_index: np.ndarray = dataclasses.field(init=False, repr=False)
    b_index: np.ndarray = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        src, reference = self.source, str(self.reference)
        if not reference:
            raise InputError(f"{src}: the reference name is empty; name it (--reference NAME)")
        ranges = measured_array(self.range_m, "range_m", (), None, src)
        n = len(ranges)
        if n == 0:
            raise InputError(f"{src}: no ranges; give one row per range")
        a, b = [str(x) for x in self.a], [str(x) for x in self.b]
        if len(a) != n or len(b) != n:
            raise InputError(f"{src}: a has {len(a)} names and b {len(b)} for {n} ranges; give both ends of every range")
        a_point = measured_array(self.a_point_m, "a_point_m", (3,), n, src).copy()
        b_point = measured_array(self.b_point_m, "b_point_m", (3,), n, src).copy()
        a_sigma = per_axis_sigmas(self.a_sigma_m, "a_sigma_m", n, src).copy()
        b_sigma = per_axis_sigmas(self.b_sigma_m, "b_sigma_m", n, src).copy()
        if (ranges <= 0).any():
            k = int(np.argmax(ranges <= 0))
            raise InputError(f"{src}: range_m[{k}] = {ranges[k]:g} is not a positive distance [m]; repair or drop that range")
        sigma = None
        if self.sigma_m is not None:
            sigma = measured_array(np.broadcast_to(np.asarray(self.sigma_m, dtype=float), (n,)) if np.ndim(self.sigma_m) == 0 else self.sigma_m, "sigma_m", (), n, src)
            if (sigma <= 0).any():
                raise InputError(f"{src}: sigma_m[{int(np.argmax(sigma <= 0))}] must be a positive range standard deviation [m]; omit sigma to estimate it")
        time = None if self.time_s is None else measured_array(self.time_s, "time_s", (), n, src)
        agents: dict[str, int] = {}
        a_index, b_index = np.empty(n, dtype=int), np.empty(n, dtype=int)
        for k in range(n):
            if not a[k] or not b[k]:
                raise InputError(f"{src}: range {k} has an empty agent name; name both ends")
            if a[k] == b[k]:
                raise InputError(f"{src}: range {k} has both ends {a[k]!r}; a range links two different agents")
            if b[k] == reference:  # the reference always as end a
                a[k], b[k] = b[k], a[k]
                a_point[k], b_point[k] = b_point[k].copy(), a_point[k].copy()
                a_sigma[k], b_sigma[k] = b_sigma[k].copy(), a_sigma[k].copy()
            a_index[k] = -1 if a[k] == reference else agents.setdefault(a[k], len(agents))
            b_index[k] = agents.setdefault(b[k], len(agents))
        if (a_index >= 0).all():
            raise InputError(f"{src}: no range involves the reference {reference!r}; name the reference agent with --reference NAME")
        for value in (a_point, b_point, a_sigma, b_sigma, a_index, b_index):
            value.setflags(write=False)
        for name, value in (("a", tuple(a)), ("b", tuple(b)), ("a_point_m", a_point), ("b_point_m", b_point), ("range_m", ranges),
                            ("sigma_m", sigma), ("a_sigma_m", a_sigma), ("b_sigma_m", b_sigma), ("time_s", time),
                            ("reference", reference), ("agents", tuple(agents)), ("a_index", a_index), ("b_index", b_index)):
            object.__setattr__(self, name, value)

    # --- construction -------------------------------------------------------------------------

    @classmethod
    def from_star(cls, star: StarProblem, reference: str = DEFAULT_REFERENCE) -> NetworkProblem:
        """The star of the simple CSV as a network (every range between the reference and one agent)."""
        if not isinstance(star, StarProblem):
            raise InputError(f"NetworkProblem.from_star takes a fglocal.StarProblem (read_measurements_csv, simulate(...).star), got {type(star).__name__}")
        if reference in star.agents:
            raise InputError(f"{star.source}: an agent is named {reference!r} like the reference; rename it or pass another --reference")
        problems = list(star.agents.values())
        has_sigma = all(p.sigma_known for p in problems)
        has_time = all(p.time_s is not None for p in problems)
        return cls(
            a=[reference] * sum(p.num_measurements for p in problems),
            b=[p.agent for p in problems for _ in range(p.num_measurements)],
            a_point_m=np.vstack([p.ref_position_m for p in problems]),
            b_point_m=np.vstack([p.local_position_m for p in problems]),
            range_m=np.concatenate([p.range_m for p in problems]),
            sigma_m=np.concatenate([p.sigma_m for p in problems]) if has_sigma else None,
            time_s=np.concatenate([p.time_s for p in problems]) if has_time else None,
            reference=reference, source=star.source or "star",
        )

    def with_sigma(self, sigma_m) -> NetworkProblem:
        """A copy with every range's standard deviation set (scalar or per range) [m]."""
        return self._replace(sigma_m=sigma_m)

    def with_position_noise(self, gps_sigma_m=None, ins_sigma_m=None) -> NetworkProblem:
        """A copy whose reference positions (``gps_sigma_m``) and/or agents' INS points
        (``ins_sigma_m``) carry the given 1-sigma per axis [m] (scalar or 3 values); None keeps
        what the problem has."""
        a_sigma, b_sigma = np.array(self.a_sigma_m), np.array(self.b_sigma_m)
        is_ref = self.a_index < 0
        if gps_sigma_m is not None:
            a_sigma[is_ref] = per_axis_sigmas(gps_sigma_m, "gps_sigma_m", 1, self.source)[0]
        if ins_sigma_m is not None:
            ins = per_axis_sigmas(ins_sigma_m, "ins_sigma_m", 1, self.source)[0]
            a_sigma[~is_ref] = ins
            b_sigma[:] = ins
        return self._replace(a_sigma_m=a_sigma, b_sigma_m=b_sigma)

    def _replace(self, **changes) -> NetworkProblem:
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        fields.update(changes)
        return NetworkProblem(**fields)

    # --- views --------------------------------------------------------------------------------

    @property
    def num_ranges(self) -> int:
        return len(self.range_m)

    @property
    def is_reference_row(self) -> np.ndarray:
        """(M,) True where end a is the reference."""
        return self.a_index < 0

    @property
    def models_position_noise(self) -> bool:
        """True when some reference position or INS point is a variable (a nonzero sigma)."""
        return bool(np.any(self.a_sigma_m > 0) or np.any(self.b_sigma_m > 0))

    @functools.cached_property
    def _rows_by_agent(self) -> list[np.ndarray]:
        ends = np.concatenate([self.a_index, self.b_index])
        rows = np.concatenate([np.arange(self.num_ranges)] * 2)
        order = np.argsort(ends, kind="stable")
        ends, rows = ends[order], rows[order]
        bounds = np.searchsorted(ends, np.arange(len(self.agents) + 1))
        return [np.sort(rows[bounds[i]:bounds[i + 1]]) for i in range(len(self.agents))]

    def rows_of(self, agent: int) -> np.ndarray:
        """Indices of the ranges with ``agents[agent]`` at either end (ascending)."""
        return self._rows_by_agent[agent]

    def reference_rows(self, agent: int) -> np.ndarray:
        """Indices of the ranges between the reference and ``agents[agent]``."""
        rows = self._rows_by_agent[agent]
        return rows[self.a_index[rows] < 0]

    def reference_counts(self) -> np.ndarray:
        """(num agents,) how many ranges each agent has to the reference."""
        return np.bincount(self.b_index[self.is_reference_row], minlength=len(self.agents))

    def local_points_of(self, agent: int, rows: np.ndarray | None = None) -> np.ndarray:
        """(K, 3) the agent's INS points at ``rows`` (default: all its ranges), in its frame [m]."""
        rows = self.rows_of(agent) if rows is None else rows
        return np.where((self.a_index[rows] == agent)[:, None], self.a_point_m[rows], self.b_point_m[rows])

    def star(self) -> Mapping[str, RangeProblem]:
        """Each agent's ranges to the reference as a :class:`RangeProblem` (agents without any are left out)."""
        out = {}
        for i, name in enumerate(self.agents):
            rows = self.reference_rows(i)
            if len(rows):
                out[name] = RangeProblem(self.a_point_m[rows], self.b_point_m[rows], self.range_m[rows],
                                         None if self.sigma_m is None else self.sigma_m[rows],
                                         None if self.time_s is None else self.time_s[rows], name)
        return out
