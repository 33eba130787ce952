"""What every command shares: argument types that refuse bad values with one line, the output
checks made before any work, and the writers of JSON documents and figures."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from fglocal.errors import InputError

#: Figure formats matplotlib writes without extra dependencies.
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".eps", ".ps", ".jpg", ".jpeg")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit 2), naming the argument."""

    def error(self, message: str):
        self.exit(2, f"fglocal: error: {message}; see '{self.prog} --help'\n")


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number of metres")
    return value


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return value


def vector3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} must be three numbers x,y,z [m]")
    x, y, z = (finite_float(p) for p in parts)
    return x, y, z


def per_axis_sigma(text: str):
    """One positive sigma or three (x,y,z) [m]."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or three comma-separated numbers [m]") from None
    if len(values) not in (1, 3) or not all(0 < v < float("inf") for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: give one positive sigma or three (x,y,z) [m]")
    return values[0] if len(values) == 1 else values


def workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give at least 1 worker")
    return value


def int_option(text: str, option: str, minimum: int, hint: str, maximum: int | None = None) -> int:
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise InputError(f"{option} {text!r} is not an integer; {hint}") from None
    if value < minimum or (maximum is not None and value > maximum):
        raise InputError(f"{option} {value}: {hint}")
    return value


def float_list(text: str, option: str, hint: str, allow_inf: bool = False, maximum: float | None = None) -> list[float]:
    values = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise InputError(f"{option} {item.strip()!r} is not a number; {hint}") from None
        if math.isnan(value) or (math.isinf(value) and not (allow_inf and value > 0)):
            raise InputError(f"{option} {item.strip()!r} is not a usable value; {hint}")
        if maximum is not None and math.isfinite(value) and abs(value) > maximum:
            raise InputError(f"{option} {item.strip()}: beyond {maximum:g}; {hint}")
        values.append(value)
    if len(set(values)) != len(values):
        raise InputError(f"{option} {text}: a value is given twice; give each once")
    return values


def choice_list(text: str, option: str, choices) -> list[str]:
    values = [item.strip() for item in text.split(",") if item.strip()]
    for value in values:
        if value not in choices:
            raise InputError(f"{option} {value!r} is unknown; use one of {', '.join(choices)}")
    if not values:
        raise InputError(f"{option} is empty; use one of {', '.join(choices)}")
    if len(set(values)) != len(values):
        raise InputError(f"{option} {text}: a value is given twice; give each once")
    return values


def check_output_file(path: str | None, option: str, suffixes: tuple[str, ...] | None = None, allow_stdout: bool = False) -> None:
    """Refuse, before any work, an output path that cannot be written as a file."""
    if path is None:
        return
    if path == "-" and allow_stdout:
        return
    if path.strip() == "":
        raise InputError(f"{option} is empty; give a file name" + (" or '-' for stdout" if allow_stdout else ""))
    target = Path(path)
    if target.is_dir() or path.endswith(("/", "\\")):
        raise InputError(f"{option} {path}: is a directory; give a file name inside it")
    if suffixes is not None and target.suffix.lower() not in suffixes:
        raise InputError(f"{option} {path}: unknown figure format {target.suffix or '(none)'!r}; end the name with one of {', '.join(suffixes)}")


def emit_json(target: str, document: str | dict, text_out) -> None:
    """Write a JSON document to ``target`` ('-' for stdout) and say where it went. A dict is
    streamed (``json.dump``, indent 2) instead of built as one string: the text of a 1e5-row
    agent's report is 100 MB, and building it whole held about 1 GB (scripts/bench_memory.py)."""
    if target == "-":
        _write_document(sys.stdout, document)
        sys.stdout.flush()
        return
    prepare_output(target)
    try:
        with open(target, "w") as handle:
            _write_document(handle, document)
    except OSError as exc:
        raise InputError(f"{target}: cannot write ({exc.strerror}); check the folder exists") from None
    print(f"wrote {target}", file=text_out)


def _write_document(handle, document: str | dict) -> None:
    if isinstance(document, str):
        handle.write(document)
    else:
        json.dump(document, handle, indent=2, allow_nan=False)
    handle.write("\n")


def save_figure(figure, path: str, text_out) -> None:
    """Save a matplotlib Figure as ``path`` (folder created), one-line error if it cannot."""
    prepare_output(path)
    target = Path(path)
    partial = target.with_name(f".{target.name}.partial{target.suffix}")  # written whole or not at all
    try:
        figure.savefig(partial, dpi=120)
        os.replace(partial, target)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        raise InputError(f"{path}: cannot write the plot ({exc.strerror}); check the folder exists") from None
    print(f"wrote {path}", file=text_out)


def prepare_output(path: str) -> None:
    """Create the output's folder if needed."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot create its folder ({exc.strerror})") from None


def text_stream(json_target: str | None):
    """Where the human-readable summary goes: stderr when the JSON goes to stdout."""
    return sys.stderr if json_target == "-" else sys.stdout
