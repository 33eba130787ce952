"""Each status on a constructed case, and the mirror on the real flight."""

from pathlib import Path

import numpy as np
import pytest

from fglocal import RangeProblem, Status, read_measurements_csv, solve_agent
from fglocal.core.so3 import rotation_from_yaw_pitch_roll_deg
from fglocal.pipeline.observability import shape_of
from tests.sampling import random_problem, random_rotation

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"


def _problem(ref, local, rot, trans, sigma=1.0, rng=None):
    ranges = np.linalg.norm(local @ rot.T + trans - ref, axis=1)
    if rng is not None:
        ranges = ranges + sigma * rng.normal(size=len(ranges))
    return RangeProblem(ref, local, ranges, sigma_m=sigma)


def test_generic_well_posed_case_is_ok(rng):
    problem, *_ = random_problem(rng, 15, sigma_m=1.0)
    result = solve_agent(problem)
    assert result.status == Status.OK and result.status_reason == "" and result.alternatives == ()
    assert result.observability.observable and result.observability.fisher.rank == 6
    assert result.covariance is not None


def test_parallel_straight_lines_are_unobservable_and_explained(rng):
    s = np.linspace(0.0, 1500.0, 12)[:, None]
    ref = s * [1.0, 0.0, 0.0] + [0.0, 0.0, 300.0]
    world = s * [1.0, 0.0, 0.0] + [100.0, 800.0, 250.0]
    rot, trans = random_rotation(rng), rng.normal(scale=300, size=3)
    problem = RangeProblem(ref, (world - trans) @ rot, np.linalg.norm(world - ref, axis=1), sigma_m=1.0)
    result = solve_agent(problem)
    assert result.status == Status.UNOBSERVABLE
    assert "parallel" in result.status_reason and "fly a turn" in result.status_reason
    assert result.world_R_local is None and result.world_t_local is None and result.covariance is None


def test_agent_on_a_straight_line_is_unobservable(rng):
    ref = rng.uniform(-800, 800, size=(12, 3))
    local = np.linspace(0, 1, 12)[:, None] * [900.0, 200.0, 50.0]
    problem = _problem(ref, local, random_rotation(rng), np.array([500.0, 900.0, 100.0]))
    result = solve_agent(problem)
    assert result.status == Status.UNOBSERVABLE and "agent flew a straight line" in result.status_reason


def test_six_measurements_are_always_ambiguous(rng):
    problem, *_ = random_problem(rng, 6, sigma_m=1.0)
    result = solve_agent(problem)
    assert result.status == Status.AMBIGUOUS and "6 measurements" in result.status_reason


def test_nearly_coplanar_flight_reports_its_mirror(rng):
    n = 14
    ref = np.c_[rng.uniform(-900, 900, (n, 2)), 400.0 + rng.normal(scale=0.5, size=n)]
    local = np.c_[rng.uniform(-600, 600, (n, 2)), 10.0 + rng.normal(scale=0.5, size=n)]
    rot = rotation_from_yaw_pitch_roll_deg(40.0, 3.0, -2.0)
    trans = np.array([300.0, 1200.0, 650.0])
    result = solve_agent(_problem(ref, local, rot, trans, sigma=2.0, rng=rng))
    assert result.status == Status.AMBIGUOUS
    assert result.observability.nearly_coplanar and "coplanar" in result.status_reason
    mirrors = [a for a in result.alternatives if a.note.startswith("mirror solution")]
    assert mirrors, [a.note for a in result.alternatives]
    best_altitude = float((local @ result.world_R_local.T + result.world_t_local)[:, 2].mean())
    assert abs(mirrors[0].mean_altitude_m - 400.0) == pytest.approx(abs(best_altitude - 400.0), rel=0.05)  # reflected about z = 400


def test_real_flight_is_ambiguous_with_its_mirror():
    result = solve_agent(read_measurements_csv(FLIGHT).agents["uav2"])
    assert result.status == Status.AMBIGUOUS
    assert result.residual_rms_m == pytest.approx(4.65, abs=0.01)
    (mirror,) = [a for a in result.alternatives if a.note.startswith("mirror solution")]
    assert mirror.residual_rms_m == pytest.approx(4.74, abs=0.01)
    assert mirror.mean_altitude_m == pytest.approx(38, abs=5) and "719" in mirror.note
    assert mirror.p_value > 0.5


def test_shapes():
    line = np.linspace(0, 1, 5)[:, None] * [1.0, 2.0, 3.0]
    assert shape_of(line, 1e-6) == "line"
    assert shape_of(np.zeros((4, 3)), 1e-6) == "point"
    plane = np.c_[np.random.default_rng(0).normal(size=(6, 2)), np.zeros(6)]
    assert shape_of(plane, 1e-6) == "plane"
    assert shape_of(np.random.default_rng(1).normal(size=(6, 3)), 1e-6) == "volume"


def test_lifted_singular_values_chunked_as_whole(monkeypatch):
    """The R factor accumulated chunk by chunk has the singular values of [A b] and of A."""
    import fglocal.initialization.sdp as sdp
    from fglocal.core.normalization import Normalization
    from fglocal.pipeline.observability import lifted_singular_values

    rng = np.random.default_rng(3)
    problem = RangeProblem(rng.uniform(-800, 800, (50, 3)), rng.uniform(-300, 300, (50, 3)), rng.uniform(500, 1500, 50))
    norm = Normalization.for_problem(problem)
    whole = lifted_singular_values(problem, norm)
    monkeypatch.setattr(sdp, "LIFTED_CHUNK_ROWS", 7)
    chunked = lifted_singular_values(problem, norm)
    for a, b in zip(whole, chunked):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12 * a[0])
