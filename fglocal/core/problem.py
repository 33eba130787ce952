"""The measurement data model: one validated, immutable :class:`RangeProblem` per GPS-denied agent.

Conventions (docs/design.md): measurement k pairs the reference (GPS) position
``ref_position_m[k]`` in world coordinates with the agent's INS position ``local_position_m[k]``
in its own local frame and the measured range ``range_m[k]``; the unknown transform maps
``p_world = R p_local + T`` (paper eq. distance norm).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

from fglocal.errors import InputError

#: Fewest measurements that generically determine R and T uniquely (paper Sec. II-B).
MIN_UNIQUE_MEASUREMENTS = 7
#: Fewest measurements that can be solved at all (6 give up to 40 solutions, paper Sec. II-B).
MIN_SOLVABLE_MEASUREMENTS = 6


#: Largest coordinate or range magnitude accepted [m]: a million kilometres, beyond any terrestrial
#: or near-Earth frame; larger values overflow the squared distances of the lifted system.
MAX_ABS_COORDINATE_M = 1e9
#: A given range sigma below this fraction of the mean range is not a physical noise level.
MIN_RELATIVE_SIGMA = 1e-9
#: An INS quaternion whose norm differs from 1 by more than this is refused (within it, it is normalised).
QUATERNION_NORM_TOL = 1e-3


def as_real_array(value, name: str, where: str) -> np.ndarray:
    """``value`` as a float array, refusing booleans, complex numbers, strings and objects.

    Raises:
        InputError: naming ``name`` (prefixed by ``where``) and the fix.
    """
    raw = np.asarray(value) if not isinstance(value, np.ndarray) else value
    if raw.dtype.kind == "b":
        raise InputError(f"{where}{name} holds booleans; pass numbers [m]")
    if raw.dtype.kind == "c":
        raise InputError(f"{where}{name} holds complex numbers; pass real numbers [m]")
    if raw.dtype.kind not in "iuf":
        raise InputError(f"{where}{name} must be numeric (got {raw.dtype.name} values); pass an array of floats [m]")
    return np.array(raw, dtype=float)


def _frozen_array(value, name: str, shape_tail: tuple[int, ...], agent: str, limit: bool = True) -> np.ndarray:
    try:
        array = as_real_array(value, name, f"agent {agent!r}: ")
    except (TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"agent {agent!r}: {name} must be numeric; pass an array of floats") from None
    expected = f"(N, {shape_tail[0]})" if shape_tail else "(N,)"
    if array.ndim != 1 + len(shape_tail) or array.shape[1:] != shape_tail:
        raise InputError(f"agent {agent!r}: {name} has shape {array.shape}, expected {expected}")
    bad = ~np.isfinite(array)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise InputError(
            f"agent {agent!r}: {name} has a NaN or infinite value at measurement {row}; "
            "remove or repair that measurement"
        )
    huge = np.abs(array) > MAX_ABS_COORDINATE_M
    if limit and huge.any():
        row = int(np.argwhere(huge)[0][0])
        raise InputError(f"agent {agent!r}: {name} at measurement {row} is {array[np.nonzero(huge)][0]:.3g} m, beyond "
                         f"{MAX_ABS_COORDINATE_M:.0e} m; give positions and ranges in metres in a local or UTM frame")
    array.setflags(write=False)
    return array


@dataclasses.dataclass(frozen=True)
class RangeProblem:
    """Range measurements between the reference and one GPS-denied agent.

    Attributes:
        ref_position_m: (N, 3) reference (GPS) positions in world coordinates [m].
        local_position_m: (N, 3) the agent's INS positions in its local frame [m].
        range_m: (N,) measured distances between the two at each instant [m], > 0.
        sigma_m: (N,) standard deviation of each range [m], or None when unknown (then it is
            estimated from the residuals with N - 6 degrees of freedom).
        time_s: (N,) measurement times [s], or None.
        agent: the GPS-denied agent's name.
        local_yaw_deg: (N,) the INS body's heading in its local frame [deg] at each range, or None
            (optional; only the drift chain uses it, for the body axes of its between-factors).
        local_quaternion_wxyz: (N, 4) the INS body's attitude local_R_body as a unit quaternion
            (w, x, y, z) at each range, or None (the same, for 6 DOF); normalised on construction.
    """

    ref_position_m: np.ndarray
    local_position_m: np.ndarray
    range_m: np.ndarray
    sigma_m: np.ndarray | None = None
    time_s: np.ndarray | None = None
    agent: str = "agent"
    local_yaw_deg: np.ndarray | None = None
    local_quaternion_wxyz: np.ndarray | None = None

    def __post_init__(self) -> None:
        agent = str(self.agent)
        object.__setattr__(self, "agent", agent)
        ref = _frozen_array(self.ref_position_m, "ref_position_m", (3,), agent)
        local = _frozen_array(self.local_position_m, "local_position_m", (3,), agent)
        rng = _frozen_array(self.range_m, "range_m", (), agent)
        n = len(rng)
        if n == 0:
            raise InputError(f"agent {agent!r}: no measurements; give at least {MIN_UNIQUE_MEASUREMENTS}")
        if len(ref) != n or len(local) != n:
            raise InputError(
                f"agent {agent!r}: mismatched lengths: ref_position_m has {len(ref)} rows, "
                f"local_position_m {len(local)}, range_m {n}; give one row of each per measurement"
            )
        if (rng <= 0).any():
            k = int(np.argmax(rng <= 0))
            raise InputError(
                f"agent {agent!r}: range_m[{k}] = {rng[k]:g} is not positive; ranges are distances "
                "in metres, drop or repair that measurement"
            )
        object.__setattr__(self, "ref_position_m", ref)
        object.__setattr__(self, "local_position_m", local)
        object.__setattr__(self, "range_m", rng)
        if self.sigma_m is not None:
            raw_sigma = as_real_array(self.sigma_m, "sigma_m", f"agent {agent!r}: ")
            sigma = _frozen_array(np.broadcast_to(raw_sigma, (n,)) if raw_sigma.ndim == 0 else raw_sigma, "sigma_m", (), agent)
            if len(sigma) != n:
                raise InputError(f"agent {agent!r}: sigma_m has {len(sigma)} entries for {n} measurements; give one per measurement or a scalar")
            if (sigma <= 0).any():
                raise InputError(f"agent {agent!r}: sigma_m must be positive [m]; omit it to estimate it from the residuals")
            floor = MIN_RELATIVE_SIGMA * float(np.mean(rng))
            if (sigma < floor).any():
                raise InputError(f"agent {agent!r}: sigma_m = {float(sigma.min()):.3g} m is below {MIN_RELATIVE_SIGMA:g} of the mean range "
                                 f"({float(np.mean(rng)):.3g} m), not a physical range noise; give the ranging sensor's standard deviation in metres")
            object.__setattr__(self, "sigma_m", sigma)
        if self.time_s is not None:
            time = _frozen_array(self.time_s, "time_s", (), agent)
            if len(time) != n:
                raise InputError(f"agent {agent!r}: time_s has {len(time)} entries for {n} measurements")
            object.__setattr__(self, "time_s", time)
        if self.local_yaw_deg is not None:
            yaw = _frozen_array(self.local_yaw_deg, "local_yaw_deg", (), agent)
            if len(yaw) != n:
                raise InputError(f"agent {agent!r}: local_yaw_deg has {len(yaw)} entries for {n} measurements; give one heading per measurement")
            object.__setattr__(self, "local_yaw_deg", yaw)
        if self.local_quaternion_wxyz is not None:
            object.__setattr__(self, "local_quaternion_wxyz", _unit_quaternions(self.local_quaternion_wxyz, n, agent))

    @property
    def num_measurements(self) -> int:
        return len(self.range_m)

    @property
    def sigma_known(self) -> bool:
        return self.sigma_m is not None

    def with_sigma(self, sigma_m) -> RangeProblem:
        """A copy with the range noise set (scalar or per measurement) [m]."""
        return dataclasses.replace(self, sigma_m=sigma_m)

    def subset(self, index) -> RangeProblem:
        """A copy keeping only the measurements selected by ``index`` (mask or integer array)."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return RangeProblem(
            self.ref_position_m[index], self.local_position_m[index], self.range_m[index],
            pick(self.sigma_m), pick(self.time_s), self.agent, pick(self.local_yaw_deg), pick(self.local_quaternion_wxyz),
        )


def _unit_quaternions(value, n: int, agent: str) -> np.ndarray:
    q = np.array(_frozen_array(value, "local_quaternion_wxyz", (4,), agent, limit=False))
    if len(q) != n:
        raise InputError(f"agent {agent!r}: local_quaternion_wxyz has {len(q)} rows for {n} measurements; give one attitude per measurement")
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > QUATERNION_NORM_TOL
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"agent {agent!r}: local_quaternion_wxyz at measurement {k} has norm {norm[k]:.4g}, not 1; "
                         "give the INS attitude as a unit quaternion (w, x, y, z)")
    q = q / norm[:, None]
    q.setflags(write=False)
    return q


@dataclasses.dataclass(frozen=True)
class StarProblem:
    """Several GPS-denied agents, each ranging to one reference (star topology).

    Each agent is solved on its own; ``agents`` maps the agent's name to its problem.
    """

    agents: Mapping[str, RangeProblem]
    source: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.agents, Mapping):
            raise InputError(f"agents must be a mapping of agent name -> RangeProblem, got {type(self.agents).__name__}")
        if not self.agents:
            raise InputError(f"{self.source or 'problem'}: no agents; give at least one agent's measurements")
        for name, problem in self.agents.items():
            if not isinstance(problem, RangeProblem) or problem.agent != name:
                raise InputError(f"agent {name!r}: expected a RangeProblem named {name!r}")
        object.__setattr__(self, "agents", MappingProxyType(dict(self.agents)))

    def __len__(self) -> int:
        return len(self.agents)


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """One agent's planned trajectory pair: (N, 3) reference and INS positions, optional sigma and t;
    ``ignored_columns``: the measured columns of a flown file that planning does not use (range, orientation)."""

    agent: str
    ref_position_m: np.ndarray
    local_position_m: np.ndarray
    sigma_m: np.ndarray | None
    time_s: np.ndarray | None
    ignored_columns: tuple[str, ...] = ()
