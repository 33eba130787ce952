"""Ground-truth files for ``fglocal solve --truth``: simulate's truth JSON or a ``*_truth.csv``.

* The truth JSON (``fglocal simulate`` writes ``SCENARIO.truth.json``): per agent ``rotation``,
  ``translation`` (world_T_local) and ``world_position_m`` (N, 3), one row per range.
* A truth CSV (such as ``scenarios/plaza1_truth.csv``): a header with ``x, y`` and optionally
  ``z``, ``t``, ``agent`` (other columns such as ``heading_deg`` are ignored), one row per range of
  the measurement CSV in its order; without an ``agent`` column it is the truth of the only agent.
  It holds positions only (no pose), and without ``z`` only the horizontal position is compared.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from fglocal.errors import InputError


@dataclasses.dataclass(frozen=True)
class AgentTruthRecord:
    """One agent's truth as read from a file.

    Attributes:
        world_R_local, world_t_local: the true pose (p_world = R p_local + T) [-, m], or None (a CSV).
        world_position_m: (N, k) the true world positions at the agent's ranges, k = 3 (x, y, z) or 2
            (x, y: the height is not known) [m], or None.
        time_s: (N,) the truth's times [s], or None.
    """

    world_R_local: np.ndarray | None
    world_t_local: np.ndarray | None
    world_position_m: np.ndarray | None
    time_s: np.ndarray | None = None


def read_truth_file(path: str | Path) -> dict[str, AgentTruthRecord]:
    """Agent name -> its truth; an agent named "" is the only agent of a truth CSV without an
    ``agent`` column. One-line :class:`fglocal.errors.InputError` for anything unreadable."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not a text file"
        raise InputError(f"--truth {path}: cannot read it ({reason}); give simulate's .truth.json or a *_truth.csv") from None
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        return _from_json(path, text)
    return _from_csv(path, text)


def _from_json(path: Path, text: str) -> dict[str, AgentTruthRecord]:
    try:
        agents = json.loads(text)["agents"]
        out = {}
        for name, agent in agents.items():
            rotation, translation = np.array(agent["rotation"], dtype=float), np.array(agent["translation"], dtype=float)
            positions = agent.get("world_position_m")
            positions = None if positions is None else np.array(positions, dtype=float).reshape(-1, 3)
            if rotation.shape != (3, 3) or translation.shape != (3,):
                raise ValueError(f"agent {name!r}: rotation must be 3x3 and translation 3 numbers")
            out[str(name)] = AgentTruthRecord(rotation, translation, positions)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"--truth {path}: not a truth JSON ({type(exc).__name__}: {exc}); give the .truth.json fglocal simulate wrote") from None
    return out


def _from_csv(path: Path, text: str) -> dict[str, AgentTruthRecord]:
    lines = [(k + 1, line) for k, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"--truth {path}: empty; give a truth CSV with a header (x, y[, z][, t][, agent])")
    header = [c.strip().lower() for c in lines[0][1].split(",")]
    missing = [c for c in ("x", "y") if c not in header]
    if missing:
        raise InputError(f"--truth {path}: missing column {missing[0]!r}; a truth CSV needs x, y (and optionally z, t, agent)")
    col = {name: header.index(name) for name in ("x", "y", "z", "t", "agent") if name in header}
    rows: dict[str, list] = {}
    for number, line in lines[1:]:
        cells = [c.strip() for c in line.split(",")]
        if len(cells) < len(header):
            raise InputError(f"--truth {path}: line {number}: short row ({len(cells)} of {len(header)} columns)")
        name = cells[col["agent"]] if "agent" in col else ""
        try:
            values = [float(cells[col[c]]) for c in ("x", "y", "z", "t") if c in col]
        except ValueError:
            raise InputError(f"--truth {path}: line {number}: a non-numeric x, y, z or t") from None
        if not np.all(np.isfinite(values)):
            raise InputError(f"--truth {path}: line {number}: a non-finite x, y, z or t")
        rows.setdefault(name, []).append(values)
    if not rows:
        raise InputError(f"--truth {path}: header only; give one row per range")
    k = 3 if "z" in col else 2
    out = {}
    for name, values in rows.items():
        array = np.array(values)
        out[name] = AgentTruthRecord(None, None, array[:, :k], array[:, k] if "t" in col else None)
    return out
