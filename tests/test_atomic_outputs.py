"""Every file a command writes is written whole or not at all (issue 23, item 1): a failed run (bad
input, a folder as the path, a full disk) leaves the file that was there byte-identical and no
temporary file behind; two writers of one path never leave a mixture."""

import errno
import io
import json
import os
from pathlib import Path

import pytest

import fglocal.io.atomic as atomic
from fglocal.errors import InputError
from fglocal.io.atomic import AtomicFile, atomic_output, check_output_path
from tests.processes import run_cli as run

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "scenarios" / "dstg_flight.csv"
PLAN = ROOT / "scenarios" / "plan_good.csv"
OLD = b"the good file a user had\n"




def assert_one_line(code, err, needle=""):
    assert code in (1, 2), err
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("fglocal: warning")]
    assert len(lines) == 1 and lines[0].startswith("fglocal: error:") and "Traceback" not in err, err
    assert needle in lines[0], err


def old_file(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(OLD)
    return path


def assert_untouched(path):
    assert path.read_bytes() == OLD
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")], "a temporary file was left behind"


class FullDisk(io.RawIOBase):
    """A file whose writes stop with ENOSPC after ``room`` bytes (the rest of the disk)."""

    def __init__(self, handle, room):
        self.handle, self.room = handle, room

    def write(self, data):
        if len(data) > self.room:
            self.handle.write(data[:self.room])
            self.room = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(data)
        return self.handle.write(data)

    def __getattr__(self, name):
        return getattr(self.handle, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.handle.close()


@pytest.fixture
def full_disk(monkeypatch):
    """Every file opened by fglocal.io.atomic runs out of space after 100 bytes."""
    real = os.fdopen

    def fdopen(fd, *args, **kwargs):
        return FullDisk(real(fd, *args, **kwargs), 100)

    monkeypatch.setattr(atomic.os, "fdopen", fdopen)


# --- the helper ------------------------------------------------------------------------------------


def test_a_failed_write_keeps_the_old_file_and_a_good_one_replaces_it(tmp_path):
    path = old_file(tmp_path, "out.txt")
    with pytest.raises(RuntimeError), atomic_output(path) as handle:
        handle.write("half a new file")
        raise RuntimeError("interrupted")
    assert_untouched(path)
    with atomic_output(path) as handle:
        handle.write("new\n")
    assert path.read_text() == "new\n"


def test_a_new_file_gets_the_umask_mode_not_mkstemps(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_output(tmp_path / "new.txt") as handle:
            handle.write("x")
    finally:
        os.umask(old)
    assert (tmp_path / "new.txt").stat().st_mode & 0o777 == 0o644


def test_two_writers_of_one_path_never_mix(tmp_path):
    """Interleaved writers (as two commands at once): each renames its own complete file."""
    path = tmp_path / "out.json"
    with atomic_output(path) as first:
        first.write("A" * 100_000)
        with atomic_output(path) as second:
            second.write("B" * 50_000)
        assert path.read_text() == "B" * 50_000
        first.write("A" * 100_000)
    assert path.read_text() == "A" * 200_000


def test_a_full_disk_is_one_input_error_and_the_old_file_stays(tmp_path, full_disk):
    path = old_file(tmp_path, "out.txt")
    with pytest.raises(InputError, match="No space left on device"), atomic_output(path) as handle:
        handle.write("x" * 1000)
    assert_untouched(path)


def test_a_streamed_file_appears_only_when_committed(tmp_path):
    path = old_file(tmp_path, "steps.jsonl")
    out = AtomicFile(path)
    out.write("row 1\n")
    out.flush()
    assert path.read_bytes() == OLD  # the rows so far are in the temporary file beside it
    out.discard()
    assert_untouched(path)
    out = AtomicFile(path)
    out.write("row 1\n")
    out.commit()
    out.discard()
    assert path.read_text() == "row 1\n"


@pytest.mark.parametrize("make, needle", [
    (lambda d: d, "is a directory"),
    (lambda d: d / "plain.txt" / "out.json", "is a file, not a folder"),
])
def test_unwritable_paths_are_refused_before_any_work(tmp_path, make, needle):
    (tmp_path / "plain.txt").write_text("x")
    with pytest.raises(InputError, match=needle):
        check_output_path(make(tmp_path), "--json")


@pytest.mark.skipif(os.geteuid() == 0 if hasattr(os, "geteuid") else True, reason="root may write anywhere")
def test_a_folder_without_write_permission_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            check_output_path(locked / "out.json", "--json")
    finally:
        locked.chmod(0o700)


def test_a_device_is_written_in_place_not_replaced(tmp_path):
    with atomic_output(os.devnull) as handle:
        handle.write("gone")
    assert Path(os.devnull).exists() and not Path(os.devnull).is_file()


# --- every command's writers ----------------------------------------------------------------------


def test_solve_json_and_plot_survive_bad_input_and_a_full_disk(tmp_path, capsys, monkeypatch):
    report, plot = old_file(tmp_path, "report.json"), old_file(tmp_path, "plot.png")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,agent,ref_x\n1,a,2\n")
    for argv in (["solve", tmp_path / "missing.csv", "--json", report, "--plot", plot],
                 ["solve", bad, "--json", report, "--plot", plot],
                 ["solve", FLIGHT, "--json", report, "--plot", tmp_path]):
        assert_one_line(*run(argv, capsys))
        assert_untouched(report)
        assert_untouched(plot)
    real = os.fdopen
    monkeypatch.setattr(atomic.os, "fdopen", lambda fd, *a, **k: FullDisk(real(fd, *a, **k), 100))
    code, err = run(["solve", FLIGHT, "--no-region", "--json", report], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(report)
    code, err = run(["solve", FLIGHT, "--no-region", "--plot", plot], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(plot)


def test_network_reports_survive_a_full_disk(tmp_path, capsys, full_disk):
    report = old_file(tmp_path, "network.json")
    code, err = run(["solve", FLIGHT, "--network", "--workers", "1", "--json", report], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(report)


def test_track_jsonl_survives_a_missing_input_a_bad_header_a_bad_row_and_a_full_disk(tmp_path, capsys, monkeypatch):
    steps = old_file(tmp_path, "steps.jsonl")
    header = tmp_path / "header.csv"
    header.write_text("t,agent,bogus\n1,a,2\n")
    rows = FLIGHT.read_text().splitlines()
    late_bad = tmp_path / "late_bad.csv"
    late_bad.write_text("\n".join(rows[:9] + ["1e9,uav2,1,2,3,4,5,6,-1"]) + "\n")
    for source in (tmp_path / "missing.csv", header, late_bad):
        assert_one_line(*run(["track", source, "--jsonl", steps, "--no-region"], capsys))
        assert_untouched(steps)
    real = os.fdopen
    monkeypatch.setattr(atomic.os, "fdopen", lambda fd, *a, **k: FullDisk(real(fd, *a, **k), 100))
    code, err = run(["track", FLIGHT, "--jsonl", steps, "--no-region"], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(steps)


def test_track_jsonl_is_replaced_whole_by_a_good_run(tmp_path, capsys):
    steps = old_file(tmp_path, "steps.jsonl")
    assert run(["track", FLIGHT, "--jsonl", steps, "--no-region"], capsys)[0] == 0
    lines = steps.read_text().splitlines()
    assert len(lines) >= 11 and all(json.loads(line)["agent"] == "uav2" for line in lines)


@pytest.mark.parametrize("output, missing", [("a/b/out.jsonl", True), ("file.txt/out.jsonl", False)])
def test_track_jsonl_into_a_missing_folder_or_under_a_file(tmp_path, capsys, output, missing):
    (tmp_path / "file.txt").write_text("x")
    code, err = run(["track", FLIGHT, "--jsonl", tmp_path / output, "--no-region"], capsys)
    if missing:  # created, as solve --json creates its folder
        assert code == 0 and (tmp_path / output).read_text().count("\n") >= 11
    else:
        assert_one_line(code, err, "not a folder")


def test_simulate_checks_both_outputs_before_writing_either(tmp_path, capsys):
    good = old_file(tmp_path, "good.csv")
    (tmp_path / "good.truth.json").mkdir()  # the truth path is a folder
    code, err = run(["simulate", "--n", "10", "--snr", "30", "-o", good], capsys)
    assert_one_line(code, err, "truth")
    assert_untouched(good)


def test_simulate_on_a_full_disk_keeps_both_old_files(tmp_path, capsys, full_disk):
    good, truth = old_file(tmp_path, "good.csv"), old_file(tmp_path, "good.truth.json")
    code, err = run(["simulate", "--n", "50", "--snr", "30", "-o", good], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(good)
    assert_untouched(truth)


SWEEP = ["sweep", "--snr", "30", "--n", "7", "--trials", "2", "--workers", "1", "--no-progress"]


@pytest.mark.parametrize("content, needle", [
    ("123\n", "not a fglocal sweep results file"),
    ("null\n", "not a fglocal sweep results file"),
    ("[1, 2]\n", "not a fglocal sweep results file"),
    ('{"fglocal_sweep": 2}\n', "not a fglocal sweep results file"),
])
def test_sweep_out_with_odd_content_is_one_line_and_untouched(tmp_path, capsys, content, needle):
    out = tmp_path / "sweep.jsonl"
    out.write_text(content)
    code, err = run(SWEEP + ["--out", out], capsys)
    assert_one_line(code, err, needle)
    assert out.read_text() == content


def test_sweep_out_with_a_null_trial_line_names_the_line(tmp_path, capsys):
    out = tmp_path / "sweep.jsonl"
    assert run(SWEEP + ["--out", out], capsys)[0] == 0
    text = out.read_text().splitlines()
    odd = "\n".join([text[0], "null", *text[1:]]) + "\n"
    out.write_text(odd)
    code, err = run(SWEEP + ["--out", out], capsys)
    assert_one_line(code, err, "line 2 is not a sweep trial record")
    assert out.read_text() == odd


def test_sweep_out_on_a_full_disk_keeps_what_it_had(tmp_path, capsys, monkeypatch):
    import fglocal.simulation.sweep as sweep

    out = tmp_path / "sweep.jsonl"
    assert run(SWEEP + ["--out", out], capsys)[0] == 0
    out.write_text("\n".join(out.read_text().splitlines()[:2]) + "\n")  # as if interrupted after one trial of two
    before = out.read_bytes()
    real = os.write

    def write(fd, data):
        real(fd, data[:10])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sweep.os, "write", write)
    code, err = run(SWEEP + ["--out", out], capsys)
    assert_one_line(code, err, "No space left on device")
    assert out.read_bytes() == before
    monkeypatch.undo()
    assert run(SWEEP + ["--out", out], capsys)[0] == 0  # and resumes from there
    assert len(out.read_text().splitlines()) == 3


def test_a_second_sweep_on_the_same_results_file_is_refused(tmp_path):
    import fcntl

    from fglocal.simulation.sweep import SweepGrid, TrialLog, run_sweep

    out = tmp_path / "sweep.jsonl"
    grid = SweepGrid(snr_db=(30,), n=(7,), trials=1)
    run_sweep(grid, out, workers=1, progress=False, max_new_trials=0)
    with TrialLog(out) as log:
        assert fcntl.flock(log.fd, fcntl.LOCK_EX | fcntl.LOCK_NB) is None  # held by this process
        with pytest.raises(InputError, match="another sweep is writing"):
            run_sweep(grid, out, workers=1, progress=False)


def test_sweep_json_on_a_full_disk(tmp_path, capsys, full_disk):
    summary = old_file(tmp_path, "summary.json")
    code, err = run(SWEEP + ["--out", tmp_path / "s.jsonl", "--json", summary], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(summary)


def test_plan_json_and_plot_survive_a_full_disk(tmp_path, capsys, full_disk):
    report, plot = old_file(tmp_path, "plan.json"), old_file(tmp_path, "plan.png")
    code, err = run(["plan", PLAN, "--sigma", "1", "--region-trials", "0", "--json", report], capsys)
    assert_one_line(code, err, "No space left on device")
    code, err = run(["plan", PLAN, "--sigma", "1", "--region-trials", "0", "--plot", plot], capsys)
    assert_one_line(code, err, "No space left on device")
    assert_untouched(report)
    assert_untouched(plot)


def test_write_measurements_csv_is_atomic(tmp_path, full_disk):
    import fglocal
    from fglocal.io.csv_files import write_measurements_csv

    path = old_file(tmp_path, "m.csv")
    with pytest.raises(InputError, match="No space"):
        write_measurements_csv(path, fglocal.simulate(50, snr_db=30, seed=0).star)
    assert_untouched(path)

