"""The optional INS orientation columns of the measurement CSV (local_yaw_deg; local_qw..local_qz):
read, validated like every column, carried through subsets, written back."""

import numpy as np
import pytest

from fglocal import RangeProblem, StarProblem, read_measurements_csv, write_measurements_csv
from fglocal.cli.main import main
from fglocal.errors import InputError

HEADER = "t,ref_x,ref_y,ref_z,local_x,local_y,local_z,range"
ROWS = [f"{k},{10.0 * k},{5.0 * (k % 3)},0,{3.0 * k},{2.0 * (k % 2)},0,{40.0 + k}" for k in range(8)]


def table(extra_header: str, cells) -> str:
    return "\n".join([HEADER + extra_header] + [row + "," + ",".join(map(str, c)) for row, c in zip(ROWS, cells)]) + "\n"


def test_the_heading_and_the_quaternion_are_read(tmp_path):
    path = tmp_path / "yaw.csv"
    path.write_text(table(",local_yaw_deg", [[10.0 * k] for k in range(8)]))
    problem = read_measurements_csv(path).agents["agent"]
    np.testing.assert_allclose(problem.local_yaw_deg, 10.0 * np.arange(8))
    assert problem.subset(np.arange(3)).local_yaw_deg.tolist() == [0.0, 10.0, 20.0]
    path.write_text(table(",local_qw,local_qx,local_qy,local_qz", [[0.0, 0.0, 0.0, 1.0005]] * 8))  # within 1e-3 of unit: normalised
    problem = read_measurements_csv(path).agents["agent"]
    np.testing.assert_allclose(problem.local_quaternion_wxyz, [[0.0, 0.0, 0.0, 1.0]] * 8)


def test_orientation_round_trip(tmp_path):
    star = read_measurements_csv_text(tmp_path, table(",local_yaw_deg", [[1.5 * k] for k in range(8)]))
    out = tmp_path / "out.csv"
    write_measurements_csv(out, star)
    np.testing.assert_array_equal(read_measurements_csv(out).agents["agent"].local_yaw_deg, star.agents["agent"].local_yaw_deg)


def read_measurements_csv_text(tmp_path, text) -> StarProblem:
    path = tmp_path / "in.csv"
    path.write_text(text)
    return read_measurements_csv(path)


@pytest.mark.parametrize("extra, cells, needle", [
    (",local_yaw_deg", [["abc"]] + [[0]] * 7, "column 'local_yaw_deg': 'abc' is not a number"),
    (",local_yaw_deg", [["nan"]] + [[0]] * 7, "not finite"),
    (",local_yaw_deg", [[""]] + [[0]] * 7, "is empty"),
    (",local_qw,local_qx,local_qy", [[1, 0, 0]] * 8, "missing column 'local_qz'"),
    (",local_qw,local_qx,local_qy,local_qz", [[2, 0, 0, 0]] * 8, "norm 2, not 1"),
    (",local_qw,local_qx,local_qy,local_qz", [[0, 0, 0, 0]] * 8, "norm 0, not 1"),
    (",local_yaw_deg,local_qw,local_qx,local_qy,local_qz", [[0, 1, 0, 0, 0]] * 8, "both 'local_yaw_deg' and the quaternion"),
])
def test_bad_orientation_cells_are_one_line_errors(tmp_path, capsys, extra, cells, needle):
    path = tmp_path / "bad.csv"
    path.write_text(table(extra, cells))
    assert main(["solve", str(path), "--model", "planar"]) == 1
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_the_problem_validates_the_orientation_arrays():
    ref, local, ranges = np.zeros((3, 3)) + [50.0, 0.0, 0.0], np.eye(3), np.full(3, 50.0)
    with pytest.raises(InputError, match="local_yaw_deg has 2 entries"):
        RangeProblem(ref, local, ranges, local_yaw_deg=[0.0, 1.0])
    with pytest.raises(InputError, match="NaN or infinite"):
        RangeProblem(ref, local, ranges, local_yaw_deg=[0.0, np.nan, 1.0])
    with pytest.raises(InputError, match=r"shape \(3, 3\), expected \(N, 4\)"):
        RangeProblem(ref, local, ranges, local_quaternion_wxyz=np.eye(3))
    with pytest.raises(InputError, match="norm 0.5"):
        RangeProblem(ref, local, ranges, local_quaternion_wxyz=np.tile([0.5, 0.0, 0.0, 0.0], (3, 1)))
