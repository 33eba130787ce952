"""Streams under hostile bytes (issue 23, item 8): binary data is located by its line, and a huge
line without a line end is refused within a bounded buffer (MAX_LINE_BYTES), by ``track`` (a file
or a pipe) and by the batch reader of ``solve``."""

import io
import sys
from pathlib import Path

import pytest

from fglocal.cli.main import main
from fglocal.errors import InputError
from fglocal.io.csv_files import MAX_LINE_BYTES, read_text
from fglocal.io.csv_stream import bounded_lines

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "scenarios" / "dstg_flight.csv"
GOOD = FLIGHT.read_bytes()  # a header and 11 rows


class Endless(io.RawIOBase):
    """A pipe that sends ``size`` bytes without a line end after ``head``, counting what was read."""

    def __init__(self, head: bytes, size: int):
        self.head, self.left, self.sent = head, size, 0

    def readable(self):
        return True

    def readinto(self, buffer):
        if self.head:
            n = min(len(buffer), len(self.head))
            buffer[:n], self.head = self.head[:n], self.head[n:]
        else:
            n = min(len(buffer), self.left)
            buffer[:n] = b"7" * n
            self.left -= n
        self.sent += n
        return n


def run(argv, capsys, stdin=None, monkeypatch=None):
    if stdin is not None:
        monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BufferedReader(stdin)))
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def assert_one_line(code, err, needle):
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 1 and len(lines) == 1 and lines[0].startswith("fglocal: error:") and needle in lines[0], err


def test_nul_bytes_after_ten_good_rows_are_located_by_line(tmp_path, capsys, monkeypatch):
    lines = GOOD.split(b"\n")
    data = b"\n".join(lines[:11]) + b"\n3.0,uav2,1,\x00\x00,3\n"  # the header, 10 rows, then NUL bytes on line 12
    path = tmp_path / "nul.csv"
    path.write_bytes(data)
    for argv in (["track", path, "--no-region"], ["solve", path]):
        assert_one_line(*run(argv, capsys), "line 12 holds binary data")
    assert_one_line(*run(["track", "-", "--no-region"], capsys, io.BytesIO(data), monkeypatch), "stdin: line 12 holds binary data")


def test_a_huge_line_on_a_pipe_is_refused_within_the_bound(capsys, monkeypatch):
    """The old code read the whole line (a 300 MB line held 1.06 GB) before any check."""
    pipe = Endless(GOOD.split(b"\n")[0] + b"\n", 16 * MAX_LINE_BYTES)
    code, err = run(["track", "-", "--no-region"], capsys, pipe, monkeypatch)
    assert_one_line(code, err, f"stdin: line 2 is longer than {MAX_LINE_BYTES} bytes")
    assert pipe.sent <= 2 * MAX_LINE_BYTES + 65536  # what was read: the bound and one buffer


def test_a_huge_line_in_a_file_is_refused_by_track_and_solve(tmp_path, capsys):
    path = tmp_path / "long.csv"
    path.write_bytes(GOOD + b"1" * (MAX_LINE_BYTES + 10) + b"\n")
    for argv in (["track", path, "--no-region"], ["solve", path]):
        assert_one_line(*run(argv, capsys), "line 13 is longer than")


def test_the_batch_reader_stops_at_the_first_long_line(monkeypatch):
    import fglocal.io.csv_files as csv_files

    pipe = Endless(b"t,agent\n", 64 * MAX_LINE_BYTES)
    monkeypatch.setattr(csv_files, "open", lambda *a, **k: io.BufferedReader(pipe), raising=False)  # read_text on a 64 MiB pipe
    with pytest.raises(InputError, match="line 2 is longer than"):
        read_text("pipe")
    assert pipe.sent <= 3 * MAX_LINE_BYTES


@pytest.mark.parametrize("data, count", [(b"a\nb\n", 2), (b"a\nb", 2), (b"", 0), (b"x" * MAX_LINE_BYTES + b"\n", 1)])
def test_bounded_lines_yield_every_line_up_to_the_bound(data, count):
    assert b"".join(bounded_lines(io.BytesIO(data), "f")) == data
    assert len(list(bounded_lines(io.BytesIO(data), "f"))) == count


def test_a_line_just_over_the_bound_is_refused():
    with pytest.raises(InputError, match="line 2 is longer than 1048576 bytes"):
        list(bounded_lines(io.BytesIO(b"ok\n" + b"x" * (MAX_LINE_BYTES + 1)), "f"))
