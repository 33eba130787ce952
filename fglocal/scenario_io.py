"""Reading measurement files (DESIGN.md "Input files").

The CSV has a header row and one row per measurement::

    t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range[, sigma]

``t`` and ``agent`` are optional (one agent named "agent" by default); ``sigma`` [m] is optional
but, when present, must be given on every row. Blank lines and lines starting with ``#`` are
skipped. Every problem is reported as one line naming the file, the line and the column.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from fglocal.errors import InputError
from fglocal.problem import RangeProblem, StarProblem

REQUIRED_COLUMNS = ("ref_x", "ref_y", "ref_z", "local_x", "local_y", "local_z", "range")
OPTIONAL_COLUMNS = ("t", "agent", "sigma")
DEFAULT_AGENT = "agent"
_HEADER_HINT = "t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range[, sigma]"


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file; check the path") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory; give a CSV file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror}); check the permissions") from None
    if b"\x00" in data:
        raise InputError(f"{path}: binary data, not a CSV text file; give a CSV with header {_HEADER_HINT}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start}); save the CSV as UTF-8") from None


def _number(cell: str, path: Path, line: int, column: str) -> float:
    text = cell.strip()
    if not text:
        raise InputError(f"{path}: line {line}, column {column!r} is empty; fill it in or delete the row")
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{path}: line {line}, column {column!r}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{path}: line {line}, column {column!r}: {text} is not finite; repair or delete the row")
    return value


def _content_lines(text: str) -> list[tuple[int, str]]:
    """(line number, text) of every line that is neither blank nor a ``#`` comment."""
    return [(number, line) for number, line in enumerate(text.splitlines(), start=1) if line.strip() and not line.lstrip().startswith("#")]


def _header_names(header_text: str) -> list[str]:
    """The header row's column names, stripped and lower-cased."""
    return [name.strip().lower() for name in next(csv.reader(io.StringIO(header_text)))]


def _header_columns(path: Path, lines: list[tuple[int, str]], required: tuple[str, ...], optional: tuple[str, ...], hint: str, rows_name: str,
                    row_name: str = "range") -> dict[str, int]:
    """Column name -> index from the header row, after checking it names every required column
    once, nothing unknown, and that rows follow."""
    if not lines:
        raise InputError(f"{path}: the file is empty; expected a header row: {hint}")
    header_line, header_text = lines[0]
    header = _header_names(header_text)
    known = set(required) | set(optional)
    for name in header:
        if name not in known:
            raise InputError(f"{path}: line {header_line}: unknown column {name!r}; the columns are {hint}")
        if header.count(name) > 1:
            raise InputError(f"{path}: line {header_line}: column {name!r} appears twice; keep one")
    missing = [name for name in required if name not in header]
    if missing:
        raise InputError(f"{path}: missing column {missing[0]!r}; the header must name {hint}")
    if len(lines) == 1:
        raise InputError(f"{path}: header only, no {rows_name}; add one row per {row_name}")
    return {name: header.index(name) for name in header}


def _row_cells(path: Path, number: int, line_text: str, num_columns: int) -> list[str]:
    cells = next(csv.reader(io.StringIO(line_text)))
    if len(cells) != num_columns:
        kind = "short" if len(cells) < num_columns else "long"
        raise InputError(f"{path}: line {number} has {len(cells)} cells but the header has {num_columns} ({kind} row); one value per column")
    return cells


def read_measurements_csv(path: str | Path) -> StarProblem:
    """Read a measurement CSV into a :class:`StarProblem` (one :class:`RangeProblem` per agent).

    Raises:
        InputError: one line naming the file, line and column, and the fix.
    """
    path = Path(path)
    lines = _content_lines(_read_text(path))
    column = _header_columns(path, lines, REQUIRED_COLUMNS, OPTIONAL_COLUMNS, _HEADER_HINT, "measurements")
    per_agent: dict[str, dict[str, list]] = {}
    for number, line_text in lines[1:]:
        cells = _row_cells(path, number, line_text, len(column))
        agent = cells[column["agent"]].strip() if "agent" in column else DEFAULT_AGENT
        if not agent:
            raise InputError(f"{path}: line {number}, column 'agent' is empty; name the agent")
        values = {name: _number(cells[column[name]], path, number, name) for name in REQUIRED_COLUMNS}
        if values["range"] <= 0:
            raise InputError(f"{path}: line {number}, column 'range': {values['range']:g} is not a positive distance [m]; repair or delete the row")
        store = per_agent.setdefault(agent, {"ref": [], "local": [], "range": [], "sigma": [], "t": []})
        store["ref"].append([values["ref_x"], values["ref_y"], values["ref_z"]])
        store["local"].append([values["local_x"], values["local_y"], values["local_z"]])
        store["range"].append(values["range"])
        if "sigma" in column:
            sigma = _number(cells[column["sigma"]], path, number, "sigma")
            if sigma <= 0:
                raise InputError(f"{path}: line {number}, column 'sigma': {sigma:g} must be a positive standard deviation [m]")
            store["sigma"].append(sigma)
        if "t" in column:
            store["t"].append(_number(cells[column["t"]], path, number, "t"))

    problems = {}
    for agent, store in per_agent.items():
        problems[agent] = RangeProblem(
            ref_position_m=np.array(store["ref"]), local_position_m=np.array(store["local"]),
            range_m=np.array(store["range"]), sigma_m=np.array(store["sigma"]) if store["sigma"] else None,
            time_s=np.array(store["t"]) if store["t"] else None, agent=agent,
        )
    return StarProblem(problems, source=str(path))


def write_measurements_csv(path: str | Path, star: StarProblem) -> None:
    """Write ``star`` in the format :func:`read_measurements_csv` reads (round trip)."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        has_sigma = all(p.sigma_known for p in star.agents.values())
        has_time = all(p.time_s is not None for p in star.agents.values())
        writer.writerow((["t"] if has_time else []) + ["agent", *REQUIRED_COLUMNS] + (["sigma"] if has_sigma else []))
        for problem in star.agents.values():
            for k in range(problem.num_measurements):
                row = ([repr(float(problem.time_s[k]))] if has_time else []) + [problem.agent]
                row += [repr(float(v)) for v in (*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k])]
                row += [repr(float(problem.sigma_m[k]))] if has_sigma else []
                writer.writerow(row)


# --- The links CSV: one range between two agents per row ----------------------------------------
#
#     t, a, b, a_x, a_y, a_z, b_x, b_y, b_z, range[, sigma][, a_sigma][, b_sigma]
#
# ``a`` and ``b`` name the two ends; the reference agent's (``--reference NAME``, default "ref")
# coordinates are world coordinates, every other agent's are its INS position in its own frame.
# ``sigma`` is the range's standard deviation [m]; ``a_sigma``/``b_sigma`` the 1-sigma per axis of
# that end's position [m] (GPS error for the reference, INS error for an agent; 0 = exact). ``t``
# and the sigma columns are optional; a sigma column, when present, is filled on every row.

LINK_REQUIRED_COLUMNS = ("a", "b", "a_x", "a_y", "a_z", "b_x", "b_y", "b_z", "range")
LINK_OPTIONAL_COLUMNS = ("t", "sigma", "a_sigma", "b_sigma")
_LINK_HEADER_HINT = "t, a, b, a_x, a_y, a_z, b_x, b_y, b_z, range[, sigma][, a_sigma][, b_sigma]"

#: The two CSV formats ``fglocal solve`` reads.
MEASUREMENTS_FORMAT = "measurements"
LINKS_FORMAT = "links"


def detect_csv_format(path: str | Path) -> str:
    """``LINKS_FORMAT`` when the header names columns ``a`` and ``b``, else ``MEASUREMENTS_FORMAT``
    (whose reader then reports anything wrong with the file).

    Raises:
        InputError: the file is missing, unreadable or binary.
    """
    lines = _content_lines(_read_text(Path(path)))
    if not lines:
        return MEASUREMENTS_FORMAT
    header = {name.strip().lower() for name in next(csv.reader(io.StringIO(lines[0][1])))}
    return LINKS_FORMAT if {"a", "b"} <= header else MEASUREMENTS_FORMAT


def read_links_csv(path: str | Path, reference: str = "ref"):
    """Read a links CSV into a :class:`fglocal.network.NetworkProblem`.

    Raises:
        InputError: one line naming the file, line and column, and the fix.
    """
    from fglocal.network import NetworkProblem

    path = Path(path)
    lines = _content_lines(_read_text(path))
    column = _header_columns(path, lines, LINK_REQUIRED_COLUMNS, LINK_OPTIONAL_COLUMNS, _LINK_HEADER_HINT, "ranges")
    numeric = [name for name in column if name not in ("a", "b")]
    rows: dict[str, list] = {name: [] for name in (*numeric, "a", "b")}
    saw_reference = False
    for number, line_text in lines[1:]:
        cells = _row_cells(path, number, line_text, len(column))
        a, b = cells[column["a"]].strip(), cells[column["b"]].strip()
        for name, value in (("a", a), ("b", b)):
            if not value:
                raise InputError(f"{path}: line {number}, column {name!r} is empty; name the agent at that end")
        if a == b:
            raise InputError(f"{path}: line {number}, column 'b': both ends are {a!r}; a range links two different agents")
        saw_reference = saw_reference or reference in (a, b)
        values = {name: _number(cells[column[name]], path, number, name) for name in numeric}
        if values["range"] <= 0:
            raise InputError(f"{path}: line {number}, column 'range': {values['range']:g} is not a positive distance [m]; repair or delete the row")
        if "sigma" in values and values["sigma"] <= 0:
            raise InputError(f"{path}: line {number}, column 'sigma': {values['sigma']:g} must be a positive standard deviation [m]")
        for name in ("a_sigma", "b_sigma"):
            if name in values and values[name] < 0:
                raise InputError(f"{path}: line {number}, column {name!r}: {values[name]:g} must be >= 0 [m] (0: exact position)")
        rows["a"].append(a)
        rows["b"].append(b)
        for name in numeric:
            rows[name].append(values[name])
    if not saw_reference:
        raise InputError(f"{path}: no row involves the reference {reference!r}; name the reference agent with --reference NAME")
    get = lambda name: np.array(rows[name]) if name in column else None  # noqa: E731
    return NetworkProblem(
        a=rows["a"], b=rows["b"],
        a_point_m=np.column_stack([rows["a_x"], rows["a_y"], rows["a_z"]]), b_point_m=np.column_stack([rows["b_x"], rows["b_y"], rows["b_z"]]),
        range_m=np.array(rows["range"]), sigma_m=get("sigma"),
        a_sigma_m=None if "a_sigma" not in column else get("a_sigma")[:, None], b_sigma_m=None if "b_sigma" not in column else get("b_sigma")[:, None],
        time_s=get("t"), reference=reference, source=str(path))


def write_links_csv(path: str | Path, problem) -> None:
    """Write a :class:`fglocal.network.NetworkProblem` in the format :func:`read_links_csv` reads.

    Position sigmas are written as one value per end (their per-axis maximum) when any is nonzero.
    """
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        has_time, has_sigma, has_pos = problem.time_s is not None, problem.sigma_m is not None, problem.models_position_noise
        writer.writerow((["t"] if has_time else []) + list(LINK_REQUIRED_COLUMNS) + (["sigma"] if has_sigma else [])
                        + (["a_sigma", "b_sigma"] if has_pos else []))
        for k in range(problem.num_ranges):
            row = ([repr(float(problem.time_s[k]))] if has_time else []) + [problem.a[k], problem.b[k]]
            row += [repr(float(v)) for v in (*problem.a_point_m[k], *problem.b_point_m[k], problem.range_m[k])]
            row += [repr(float(problem.sigma_m[k]))] if has_sigma else []
            row += [repr(float(problem.a_sigma_m[k].max())), repr(float(problem.b_sigma_m[k].max()))] if has_pos else []
            writer.writerow(row)
