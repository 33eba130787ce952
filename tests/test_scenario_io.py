from pathlib import Path

import numpy as np
import pytest

from fglocal import InputError, read_measurements_csv, write_measurements_csv
from fglocal.core.problem import RangeProblem, StarProblem

HEADER = "t,agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range"
ROW = "0.0,a,1,2,3,4,5,6,100"
FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"


def _write(tmp_path, text, name="in.csv"):
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def test_reads_the_real_flight():
    star = read_measurements_csv(FLIGHT)
    problem = star.agents["uav2"]
    assert problem.num_measurements == 11 and problem.sigma_m is None
    assert problem.time_s[0] == 3.2 and problem.range_m[-1] == 2084.6
    np.testing.assert_allclose(problem.ref_position_m[0], [349.1, -924.1, 374.4])


def test_optional_columns_and_comments(tmp_path):
    text = "# a comment\nref_x,ref_y,ref_z,local_x,local_y,local_z,range,sigma\n\n" + "\n".join(f"{k},0,0,0,{k},0,{10 + k},0.5" for k in range(8))
    star = read_measurements_csv(_write(tmp_path, text))
    problem = star.agents["agent"]
    assert problem.time_s is None and problem.num_measurements == 8 and np.all(problem.sigma_m == 0.5)


def test_round_trip(tmp_path, rng):
    problems = {name: RangeProblem(rng.normal(size=(7, 3)) * 1e6, rng.normal(size=(7, 3)), rng.uniform(1, 9, 7), sigma_m=rng.uniform(1, 2, 7),
                                   time_s=np.arange(7.0), agent=name) for name in ("a", "b")}
    path = tmp_path / "rt.csv"
    write_measurements_csv(path, StarProblem(problems))
    back = read_measurements_csv(path)
    for name, problem in problems.items():
        np.testing.assert_array_equal(back.agents[name].ref_position_m, problem.ref_position_m)
        np.testing.assert_array_equal(back.agents[name].sigma_m, problem.sigma_m)


BAD_FILES = [
    ("", "the file is empty"),
    (HEADER + "\n", "header only"),
    ("t,agent,ref_x,ref_y,ref_z,local_x,local_y,local_z\n0,a,1,2,3,4,5,6\n", "missing column 'range'"),
    (HEADER + ",rnage\n" + ROW + ",1\n", "unknown column 'rnage'"),
    (HEADER + "\n" + ROW.replace(",4,", ",four,") + "\n", "line 2, column 'local_x': 'four' is not a number"),
    (HEADER + "\n" + ROW + "\n0.0,a,1,2,3,4,5\n", "line 3 has 7 cells but the header has 9 \\(short row\\)"),
    (HEADER + "\n" + ROW.replace(",100", ",nan") + "\n", "column 'range': nan is not finite"),
    (HEADER + "\n" + ROW.replace(",1,2,", ",inf,2,") + "\n", "column 'ref_x': inf is not finite"),
    (HEADER + "\n" + ROW.replace(",100", ",0") + "\n", "column 'range': 0 is not a positive distance"),
    (HEADER + "\n" + ROW.replace(",100", ",-3") + "\n", "column 'range': -3 is not a positive distance"),
    (HEADER + "\n" + ROW.replace(",100", ",") + "\n", "column 'range' is empty"),
    (HEADER + ",sigma\n" + ROW + ",-1\n", "column 'sigma': -1 must be a positive"),
    (HEADER + ",range\n" + ROW + ",1\n", "column 'range' appears twice"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary data"),
    (b"ref_x,\xff\xfe\n", "not UTF-8"),
]


@pytest.mark.parametrize("text, message", BAD_FILES)
def test_bad_files_give_one_line_naming_the_problem(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(InputError, match=message) as info:
        read_measurements_csv(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_measurements_csv(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="is a directory"):
        read_measurements_csv(tmp_path)
