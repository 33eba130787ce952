"""A measurement CSV read row by row as it arrives (``fglocal track``: a file or a pipe).

The same format and the same one-line errors as :func:`fglocal.io.csv_files.read_measurements_csv`
(header, cells, numbers, positive ranges and sigmas), checked row by row, so that a bad row stops
the stream at that row. Rows must come in time order (non-decreasing ``t``) when ``t`` is given.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator

import numpy as np

from fglocal.errors import InputError
from fglocal.io.csv_files import (
    HEADER_HINT,
    MAX_LINE_BYTES,
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    Table,
    agent_name,
    binary_data_error,
    check_header,
    check_orientation_columns,
    header_names,
    long_line_error,
    positive_value,
    split_row,
)


@dataclasses.dataclass(frozen=True)
class MeasurementRow:
    """One range: its line in the file, agent, time [s] (or None), positions [m], range [m], sigma [m] (or None)."""

    line: int
    agent: str
    t: float | None
    ref_position_m: np.ndarray
    local_position_m: np.ndarray
    range_m: float
    sigma_m: float | None


def bounded_lines(handle, path) -> Iterator[bytes]:
    """The lines of a binary ``handle`` (a file or a pipe) as they arrive, each read with a bound:
    a line longer than :data:`fglocal.io.csv_files.MAX_LINE_BYTES` is refused as soon as that much
    of it has arrived, so memory stays bounded however the input is framed."""
    number = 0
    while line := handle.readline(MAX_LINE_BYTES + 1):
        number += 1
        if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
            raise long_line_error(path, number)
        yield line


def _decode(path, number: int, raw: bytes) -> str:
    if b"\x00" in raw:
        raise binary_data_error(path, number)
    try:
        text = raw.decode("utf-8-sig" if number == 1 else "utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: line {number} is not UTF-8 text (byte {exc.start}); save the CSV as UTF-8") from None
    return text.rstrip("\n").rstrip("\r")


def iter_measurement_rows(path: str, lines: Iterable[bytes]) -> Iterator[MeasurementRow]:
    """Yield every data row of a measurement CSV from ``lines`` (bytes, one per line) as it arrives."""
    table: Table | None = None
    header_line = 0
    previous_t = None
    rows = 0
    for number, raw in enumerate(lines, start=1):
        line = _decode(path, number, raw)
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if table is None:
            names = header_names(line)
            header_line = number
            table = Table(path, check_header(path, number, names, REQUIRED_COLUMNS, OPTIONAL_COLUMNS, HEADER_HINT), [])
            check_orientation_columns(table)
            continue
        cells = split_row(path, number, line)
        if len(cells) != len(table.column):
            kind = "short" if len(cells) < len(table.column) else "long"
            raise InputError(f"{path}: line {number} has {len(cells)} cells but the header has {len(table.column)} ({kind} row); one value per column")
        values = {name: table.number(number, cells, name) for name in REQUIRED_COLUMNS + tuple(n for n in ("t", "sigma") if n in table.column)}
        positive_value(table, number, values["range"], "range", "is not a positive distance [m]; repair or delete the row")
        if "sigma" in values:
            positive_value(table, number, values["sigma"], "sigma", "must be a positive standard deviation [m]")
        t = values.get("t")
        if t is not None and previous_t is not None and t < previous_t:
            raise InputError(f"{path}: line {number}, column 't': {t:g} s is before the previous row's {previous_t:g} s; "
                             "give the rows in time order (sort the file by t)")
        previous_t = t if t is not None else previous_t
        rows += 1
        yield MeasurementRow(number, agent_name(table, number, cells), t, np.array([values["ref_x"], values["ref_y"], values["ref_z"]]),
                             np.array([values["local_x"], values["local_y"], values["local_z"]]), values["range"], values.get("sigma"))
    if table is None:
        raise InputError(f"{path}: the file is empty; expected a header row: {HEADER_HINT}")
    if rows == 0:
        raise InputError(f"{path}: line {header_line}: header only, no measurements; add one row per range")
