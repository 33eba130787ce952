"""Reading and writing the CSV files (docs/design.md, "Input files"):

* the **measurement CSV**, one range between the reference and a GPS-denied agent per row (a star)::

      t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range[, sigma][, local_yaw_deg | local_qw, local_qx, local_qy, local_qz]

  (the optional INS orientation, the body's heading [deg] or attitude quaternion in the local
  frame, feeds the drift chain's between-factors, ``--ins-drift``);
* the **trajectories CSV** of ``fglocal plan``: the same without ``range`` (ranges are predicted);
* the **links CSV**, one range between any two agents per row (a network)::

      t, a, b, a_x, a_y, a_z, b_x, b_y, b_z, range[, sigma][, a_sigma][, b_sigma]

``t`` and ``agent`` are optional (one agent named "agent" by default); a sigma column, when
present, is filled on every row. Blank lines and lines starting with ``#`` are skipped (a line that
starts with ``#`` but reads as a full data row is refused: quote the name). Rows end at ``\\n``
(``\\r\\n`` too) only. Every problem is reported as one line naming the file, the line and the column.
"""

from __future__ import annotations

import array
import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from fglocal.core.problem import MAX_ABS_COORDINATE_M, RangeProblem, StarProblem, Trajectories
from fglocal.errors import InputError
from fglocal.io.atomic import atomic_output

REQUIRED_COLUMNS = ("ref_x", "ref_y", "ref_z", "local_x", "local_y", "local_z", "range")
QUATERNION_COLUMNS = ("local_qw", "local_qx", "local_qy", "local_qz")
ORIENTATION_COLUMNS = ("local_yaw_deg",) + QUATERNION_COLUMNS
OPTIONAL_COLUMNS = ("t", "agent", "sigma") + ORIENTATION_COLUMNS
DEFAULT_AGENT = "agent"
HEADER_HINT = "t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z, range[, sigma][, local_yaw_deg | local_qw, local_qx, local_qy, local_qz]"

PLAN_COLUMNS = ("ref_x", "ref_y", "ref_z", "local_x", "local_y", "local_z")
_PLAN_HEADER_HINT = "t, agent, ref_x, ref_y, ref_z, local_x, local_y, local_z[, sigma] (a measurement CSV's range and orientation columns are ignored)"

LINK_REQUIRED_COLUMNS = ("a", "b", "a_x", "a_y", "a_z", "b_x", "b_y", "b_z", "range")
LINK_OPTIONAL_COLUMNS = ("t", "sigma", "a_sigma", "b_sigma")
_LINK_HEADER_HINT = "t, a, b, a_x, a_y, a_z, b_x, b_y, b_z, range[, sigma][, a_sigma][, b_sigma]"

#: The two CSV formats ``fglocal solve`` reads.
MEASUREMENTS_FORMAT = "measurements"
LINKS_FORMAT = "links"

#: The longest cell a measurement file can sensibly hold (the csv module's own limit).
MAX_CELL_CHARS = 131072
#: The longest line read [bytes] (1 MiB: a row of the widest table, 15 cells, is under 1 KB): a
#: longer line is refused as it is read, so a newline-free stream costs at most this much memory.
MAX_LINE_BYTES = 1 << 20
#: Files are read in chunks of this size [bytes].
_CHUNK_BYTES = 1 << 20


def binary_data_error(path, line: int) -> InputError:
    return InputError(f"{path}: line {line} holds binary data (a NUL byte), not CSV text; give a CSV with header {HEADER_HINT}")


def long_line_error(path, line: int) -> InputError:
    return InputError(f"{path}: line {line} is longer than {MAX_LINE_BYTES} bytes (1 MiB) without a line end; this is not a measurement table")


def _read_bounded(handle, path) -> bytes:
    """Every byte of ``handle``, read in chunks; refuses, as soon as it is read, a NUL byte or a
    line longer than :data:`MAX_LINE_BYTES`, naming the line."""
    chunks: list[bytes] = []
    lines_before, run = 0, 0  # complete lines so far; bytes of the current line so far
    while chunk := handle.read(_CHUNK_BYTES):
        nul = chunk.find(b"\x00")
        if nul >= 0:
            raise binary_data_error(path, lines_before + chunk.count(b"\n", 0, nul) + 1)
        pieces = chunk.split(b"\n")  # the first continues the current line, the last starts the next
        lengths = [run + len(pieces[0])] + [len(p) for p in pieces[1:]]
        if max(lengths) > MAX_LINE_BYTES:
            raise long_line_error(path, lines_before + next(k for k, n in enumerate(lengths) if n > MAX_LINE_BYTES) + 1)
        lines_before += len(pieces) - 1
        run = lengths[-1]
        chunks.append(chunk)
    return b"".join(chunks)


def read_text(path: str | Path) -> str:
    """The file's text (UTF-8, a BOM allowed), read once; one-line errors for anything else."""
    if not isinstance(path, (str, Path)) or str(path).strip() == "":
        raise InputError(f"the input path is {'empty' if isinstance(path, (str, Path)) else type(path).__name__}; give a CSV file")
    path = Path(path)
    try:
        with open(path, "rb") as handle:  # one pass: works for pipes and /dev/stdin too
            data = _read_bounded(handle, path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file; check the path") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory; give a CSV file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror}); check the permissions") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start}); save the CSV as UTF-8") from None


def parse_number(cell: str, path, line: int, column: str) -> float:
    text = cell.strip()
    if not text:
        raise InputError(f"{path}: line {line}, column {column!r} is empty; fill it in or delete the row")
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{path}: line {line}, column {column!r}: {text[:40]!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{path}: line {line}, column {column!r}: {text} is not finite; repair or delete the row")
    if column != "t" and abs(value) > MAX_ABS_COORDINATE_M:
        raise InputError(f"{path}: line {line}, column {column!r}: {value:.3g} is beyond {MAX_ABS_COORDINATE_M:.0e} m; "
                         "give positions and ranges in metres in a local or UTM frame")
    return value


def split_row(path, number: int, line: str) -> list[str]:
    """The cells of one CSV line (quotes honoured), or one line naming the file and line."""
    if '"' not in line:
        cells = line.split(",")
    else:
        try:
            cells = next(csv.reader([line]))
        except csv.Error as exc:
            raise InputError(f"{path}: line {number} is not a CSV row ({exc}); check the quoting") from None
    if any(len(c) > MAX_CELL_CHARS for c in cells):
        raise InputError(f"{path}: line {number} has a cell longer than {MAX_CELL_CHARS} characters; this is not a measurement table")
    return cells


def header_names(header_text: str) -> list[str]:
    """The header row's column names, stripped and lower-cased."""
    return [name.strip().lower() for name in split_row("header", 1, header_text)]


def _lines(text: str):
    """(line number, text) of every line, split at \\n only (\\r\\n allowed)."""
    for number, line in enumerate(text.split("\n"), start=1):
        yield number, line[:-1] if line.endswith("\r") else line


@dataclasses.dataclass(frozen=True)
class Table:
    """A CSV table: its columns (name -> index) and its data rows (line number, cells)."""

    path: str
    column: dict[str, int]
    rows: list[tuple[int, list[str]]]

    def number(self, number: int, cells: list[str], name: str) -> float:
        return parse_number(cells[self.column[name]], self.path, number, name)


def read_table(path, required: tuple[str, ...], optional: tuple[str, ...], hint: str, rows_name: str, row_name: str = "range",
               text: str | None = None) -> Table:
    """Read ``path`` (or the given ``text`` read from it) as a table with a header naming every
    required column once and nothing unknown, and at least one data row."""
    if not isinstance(path, (str, Path)):
        raise InputError(f"the input path must be a file name (str or Path), got {type(path).__name__}")
    path = str(path)
    text = read_text(path) if text is None else text
    header = None
    rows: list[tuple[int, list[str]]] = []
    for number, line in _lines(text):
        if not line.strip():
            continue
        if line.lstrip().startswith("#"):
            if header is not None and _reads_as_row(path, number, line, header):
                raise InputError(f"{path}: line {number} starts with '#' but reads as a data row; quote a name that starts with '#' "
                                 "(\"#x\") or delete the line")
            continue
        if header is None:
            header = (number, header_names(line))
            continue
        cells = split_row(path, number, line)
        if len(cells) != len(header[1]):
            kind = "short" if len(cells) < len(header[1]) else "long"
            raise InputError(f"{path}: line {number} has {len(cells)} cells but the header has {len(header[1])} ({kind} row); one value per column")
        rows.append((number, cells))
    if header is None:
        raise InputError(f"{path}: the file is empty; expected a header row: {hint}")
    header_line, names = header
    column = check_header(path, header_line, names, required, optional, hint)
    if not rows:
        raise InputError(f"{path}: header only, no {rows_name}; add one row per {row_name}")
    return Table(path, column, rows)


def check_header(path, header_line: int, names: list[str], required: tuple[str, ...], optional: tuple[str, ...], hint: str) -> dict[str, int]:
    """The header's columns (name -> index): every required column once and nothing unknown."""
    known = set(required) | set(optional)
    for name in names:
        if name not in known:
            raise InputError(f"{path}: line {header_line}: unknown column {name[:40]!r}; the columns are {hint}")
        if names.count(name) > 1:
            raise InputError(f"{path}: line {header_line}: column {name!r} appears twice; keep one")
    missing = [name for name in required if name not in names]
    if missing:
        raise InputError(f"{path}: missing column {missing[0]!r}; the header must name {hint}")
    return {name: names.index(name) for name in names}


#: Columns that hold names, not numbers.
_NAME_COLUMNS = ("agent", "a", "b")


def _reads_as_row(path, number: int, line: str, header) -> bool:
    """True when a '#' line has the header's cells and every number column parses: a data row
    whose first name starts with '#', not a comment."""
    cells = line.split(",")
    if len(cells) != len(header[1]):
        return False
    for name, cell in zip(header[1], cells):
        if name in _NAME_COLUMNS:
            continue
        try:
            float(cell)
        except ValueError:
            return False
    return True


def agent_name(table: Table, number: int, cells: list[str]) -> str:
    """The row's agent (the default agent without an agent column)."""
    if "agent" not in table.column:
        return DEFAULT_AGENT
    agent = cells[table.column["agent"]].strip()
    if not agent:
        raise InputError(f"{table.path}: line {number}, column 'agent' is empty; name the agent")
    return agent


def positive_value(table: Table, number: int, value: float, name: str, what: str) -> float:
    """``value`` when positive, else one line naming the file, line and column."""
    if value <= 0:
        raise InputError(f"{table.path}: line {number}, column {name!r}: {value:g} {what}")
    return value


class _Columns:
    """Numeric columns gathered per agent in compact arrays (8 bytes per value)."""

    def __init__(self, names):
        self.names = names
        self.store: dict[str, dict[str, array.array]] = {}

    def add(self, agent: str, values: dict[str, float]) -> None:
        columns = self.store.get(agent)
        if columns is None:
            columns = self.store[agent] = {name: array.array("d") for name in self.names}
        for name, value in values.items():
            columns[name].append(value)

    def arrays(self, agent: str) -> dict[str, np.ndarray]:
        """Every column of ``agent`` (columns the file does not have are absent)."""
        return {name: np.frombuffer(column, dtype=float) for name, column in self.store[agent].items() if len(column)}


def read_measurements_csv(path: str | Path, text: str | None = None) -> StarProblem:
    """Read a measurement CSV into a :class:`StarProblem` (one :class:`RangeProblem` per agent).

    Raises:
        InputError: one line naming the file, line and column, and the fix.
    """
    if not isinstance(path, (str, Path)):
        raise InputError(f"read_measurements_csv takes a file path (str or pathlib.Path), got {type(path).__name__}")
    table = read_table(path, REQUIRED_COLUMNS, OPTIONAL_COLUMNS, HEADER_HINT, "measurements", text=text)
    check_orientation_columns(table)
    extras = [name for name in ("sigma", "t") + ORIENTATION_COLUMNS if name in table.column]
    columns = _Columns(REQUIRED_COLUMNS + tuple(extras))
    for number, cells in table.rows:
        agent = agent_name(table, number, cells)
        values = {name: table.number(number, cells, name) for name in REQUIRED_COLUMNS + tuple(extras)}
        positive_value(table, number, values["range"], "range", "is not a positive distance [m]; repair or delete the row")
        if "sigma" in values:
            positive_value(table, number, values["sigma"], "sigma", "must be a positive standard deviation [m]")
        if "local_qw" in values:
            _unit_quaternion(table, number, values)
        columns.add(agent, values)
    problems = {}
    for agent in columns.store:
        c = columns.arrays(agent)
        problems[agent] = RangeProblem(
            ref_position_m=np.column_stack([c["ref_x"], c["ref_y"], c["ref_z"]]),
            local_position_m=np.column_stack([c["local_x"], c["local_y"], c["local_z"]]),
            range_m=c["range"], sigma_m=c.get("sigma"), time_s=c.get("t"), agent=agent, local_yaw_deg=c.get("local_yaw_deg"),
            local_quaternion_wxyz=np.column_stack([c[name] for name in QUATERNION_COLUMNS]) if "local_qw" in c else None,
        )
    return StarProblem(problems, source=str(path))


def check_orientation_columns(table: Table) -> None:
    """The INS orientation is a heading or a whole quaternion, never both, never part of one."""
    present = [name for name in QUATERNION_COLUMNS if name in table.column]
    if present and len(present) < 4:
        missing = next(name for name in QUATERNION_COLUMNS if name not in table.column)
        raise InputError(f"{table.path}: missing column {missing!r}: the INS attitude needs all four of {', '.join(QUATERNION_COLUMNS)}; "
                         "add it or drop the others")
    if present and "local_yaw_deg" in table.column:
        raise InputError(f"{table.path}: both 'local_yaw_deg' and the quaternion columns are given; keep local_yaw_deg for --model planar or "
                         "4dof, or the quaternion for 6dof")


def _unit_quaternion(table: Table, number: int, values: dict) -> None:
    from fglocal.core.problem import QUATERNION_NORM_TOL

    norm = math.sqrt(sum(values[name] ** 2 for name in QUATERNION_COLUMNS))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise InputError(f"{table.path}: line {number}, columns 'local_qw'..'local_qz': the quaternion has norm {norm:.4g}, not 1; "
                         "give the INS attitude as a unit quaternion (w, x, y, z)")


def write_measurements_csv(path: str | Path, star: StarProblem) -> None:
    """Write ``star`` in the format :func:`read_measurements_csv` reads (round trip), whole or not at all."""
    if not isinstance(star, StarProblem):
        raise InputError(f"write_measurements_csv writes a fglocal.StarProblem, got {type(star).__name__}")
    with atomic_output(path, newline="") as handle:
        write_measurements(handle, star)


def write_measurements(handle, star: StarProblem) -> None:
    """Write ``star`` as a measurement CSV to the open text ``handle`` (opened with ``newline=""``)."""
    writer = csv.writer(handle)
    has_sigma = all(p.sigma_known for p in star.agents.values())
    has_time = all(p.time_s is not None for p in star.agents.values())
    has_yaw = all(p.local_yaw_deg is not None for p in star.agents.values())
    has_quaternion = all(p.local_quaternion_wxyz is not None for p in star.agents.values())
    writer.writerow((["t"] if has_time else []) + ["agent", *REQUIRED_COLUMNS] + (["sigma"] if has_sigma else [])
                    + (["local_yaw_deg"] if has_yaw else []) + (list(QUATERNION_COLUMNS) if has_quaternion else []))
    for problem in star.agents.values():
        time_s, sigma_m = problem.time_s, problem.sigma_m
        for k in range(problem.num_measurements):
            row = ([repr(float(time_s[k]))] if has_time and time_s is not None else []) + [problem.agent]
            row += [repr(float(v)) for v in (*problem.ref_position_m[k], *problem.local_position_m[k], problem.range_m[k])]
            row += [repr(float(sigma_m[k]))] if has_sigma and sigma_m is not None else []
            row += [repr(float(problem.local_yaw_deg[k]))] if has_yaw and problem.local_yaw_deg is not None else []
            if has_quaternion and problem.local_quaternion_wxyz is not None:
                row += [repr(float(v)) for v in problem.local_quaternion_wxyz[k]]
            writer.writerow(row)


def read_trajectories_csv(path: str | Path, text: str | None = None) -> dict[str, Trajectories]:
    """Read a planning CSV: the measurement CSV, whose ``range`` and orientation columns (a flown
    flight's) are read past and named in ``ignored_columns``; one-line errors like the solver's."""
    text = read_text(path) if text is None else text
    table = read_table(path, PLAN_COLUMNS, ("t", "agent", "sigma", "range") + ORIENTATION_COLUMNS, _PLAN_HEADER_HINT, "waypoints",
                       "planned measurement", text=text)
    ignored = tuple(name for name in ("range",) + ORIENTATION_COLUMNS if name in table.column)
    extras = [name for name in ("sigma", "t") if name in table.column]
    columns = _Columns(PLAN_COLUMNS + tuple(extras))
    for number, cells in table.rows:
        values = {name: table.number(number, cells, name) for name in PLAN_COLUMNS + tuple(extras)}
        if "sigma" in values:
            positive_value(table, number, values["sigma"], "sigma", "must be a positive standard deviation [m]")
        columns.add(agent_name(table, number, cells), values)
    out = {}
    for agent in columns.store:
        c = columns.arrays(agent)
        out[agent] = Trajectories(agent, np.column_stack([c["ref_x"], c["ref_y"], c["ref_z"]]),
                                  np.column_stack([c["local_x"], c["local_y"], c["local_z"]]), c.get("sigma"), c.get("t"), ignored)
    return out


def detect_csv_format(path: str | Path, text: str | None = None) -> str:
    """``LINKS_FORMAT`` when the header names columns ``a`` and ``b``, else ``MEASUREMENTS_FORMAT``
    (whose reader then reports anything wrong with the file).

    Raises:
        InputError: the file is missing, unreadable or binary.
    """
    text = read_text(path) if text is None else text
    first = next((line for _, line in _lines(text) if line.strip() and not line.lstrip().startswith("#")), None)
    if first is None:
        return MEASUREMENTS_FORMAT
    return LINKS_FORMAT if {"a", "b"} <= set(header_names(first)) else MEASUREMENTS_FORMAT


def read_links_csv(path: str | Path, reference: str = "ref", text: str | None = None):
    """Read a links CSV into a :class:`fglocal.network.problem.NetworkProblem`.

    Raises:
        InputError: one line naming the file, line and column, and the fix.
    """
    from fglocal.network.problem import NetworkProblem

    table = read_table(path, LINK_REQUIRED_COLUMNS, LINK_OPTIONAL_COLUMNS, _LINK_HEADER_HINT, "ranges", text=text)
    numeric = [name for name in table.column if name not in ("a", "b")]
    rows: dict[str, list] = {name: [] for name in (*numeric, "a", "b")}
    saw_reference = False
    for number, cells in table.rows:
        a, b = cells[table.column["a"]].strip(), cells[table.column["b"]].strip()
        for name, value in (("a", a), ("b", b)):
            if not value:
                raise InputError(f"{path}: line {number}, column {name!r} is empty; name the agent at that end")
        if a == b:
            raise InputError(f"{path}: line {number}, column 'b': both ends are {a!r}; a range links two different agents")
        saw_reference = saw_reference or reference in (a, b)
        values = {name: table.number(number, cells, name) for name in numeric}
        positive_value(table, number, values["range"], "range", "is not a positive distance [m]; repair or delete the row")
        if "sigma" in values:
            positive_value(table, number, values["sigma"], "sigma", "must be a positive standard deviation [m]")
        for name in ("a_sigma", "b_sigma"):
            if name in values and values[name] < 0:
                raise InputError(f"{path}: line {number}, column {name!r}: {values[name]:g} must be >= 0 [m] (0: exact position)")
        rows["a"].append(a)
        rows["b"].append(b)
        for name in numeric:
            rows[name].append(values[name])
    if not saw_reference:
        raise InputError(f"{path}: no row involves the reference {reference!r}; name the reference agent with --reference NAME")
    def get(name: str) -> np.ndarray | None:
        return np.array(rows[name]) if name in table.column else None

    def per_end(name: str) -> np.ndarray:
        return np.array(rows[name])[:, None] if name in table.column else np.zeros((len(rows["range"]), 3))

    return NetworkProblem(
        a=rows["a"], b=rows["b"],
        a_point_m=np.column_stack([rows["a_x"], rows["a_y"], rows["a_z"]]), b_point_m=np.column_stack([rows["b_x"], rows["b_y"], rows["b_z"]]),
        range_m=np.array(rows["range"]), sigma_m=get("sigma"),
        a_sigma_m=per_end("a_sigma"), b_sigma_m=per_end("b_sigma"),
        time_s=get("t"), reference=reference, source=str(path))


def write_links_csv(path: str | Path, problem) -> None:
    """Write a :class:`fglocal.network.problem.NetworkProblem` in the format :func:`read_links_csv` reads.

    Position sigmas are written as one value per end (their per-axis maximum) when any is nonzero;
    the file is written whole or not at all.
    """
    from fglocal.network.problem import NetworkProblem

    if not isinstance(problem, NetworkProblem):
        raise InputError(f"write_links_csv writes a fglocal.NetworkProblem, got {type(problem).__name__}")
    with atomic_output(path, newline="") as handle:
        writer = csv.writer(handle)
        time_s, sigma_m = problem.time_s, problem.sigma_m
        has_time, has_sigma, has_pos = time_s is not None, sigma_m is not None, problem.models_position_noise
        writer.writerow((["t"] if has_time else []) + list(LINK_REQUIRED_COLUMNS) + (["sigma"] if has_sigma else [])
                        + (["a_sigma", "b_sigma"] if has_pos else []))
        for k in range(problem.num_ranges):
            row = ([repr(float(time_s[k]))] if time_s is not None else []) + [problem.a[k], problem.b[k]]
            row += [repr(float(v)) for v in (*problem.a_point_m[k], *problem.b_point_m[k], problem.range_m[k])]
            row += [repr(float(sigma_m[k]))] if sigma_m is not None else []
            row += [repr(float(problem.a_sigma_m[k].max())), repr(float(problem.b_sigma_m[k].max()))] if has_pos else []
            writer.writerow(row)


REFERENCE_PLAN_COLUMNS = ("t", "ref_x", "ref_y", "ref_z")


def read_reference_plan_csv(path: str | Path, text: str | None = None):
    """Read the reference's plan (columns t, ref_x, ref_y, ref_z; t increasing) into a
    :class:`fglocal.planning.propose.ReferencePlan`.

    Raises:
        InputError: one line naming the file, line and column, and the fix.
    """
    from fglocal.planning.propose import ReferencePlan

    table = read_table(path, REFERENCE_PLAN_COLUMNS, (), ", ".join(REFERENCE_PLAN_COLUMNS), "reference positions", "planned reference position", text=text)
    values = np.array([[table.number(number, cells, name) for name in REFERENCE_PLAN_COLUMNS] for number, cells in table.rows], dtype=float)
    for (number, _), (a, b) in zip(table.rows[1:], zip(values[:-1, 0], values[1:, 0])):
        if not b > a:
            raise InputError(f"{table.path}: line {number}, column 't': {b:g} s is not after the row before ({a:g} s); sort the plan by t")
    if np.max(np.abs(values[:, 1:])) > MAX_ABS_COORDINATE_M:
        raise InputError(f"{table.path}: a reference position is beyond {MAX_ABS_COORDINATE_M:.0e} m; give positions in metres in a local or UTM frame")
    return ReferencePlan(values[:, 0], values[:, 1:])
