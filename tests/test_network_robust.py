"""Networks with --robust: the agents' robust initializations, the robust joint graph (one
m-estimator factor per range), the outlier flags and the least-squares refit on the rest."""

import dataclasses
import json

import numpy as np
import pytest
from scipy import stats

from fglocal import InputError, NetworkParams, Status, solve_network, write_links_csv
from fglocal.cli.main import main
from fglocal.core.so3 import geodesic_angle_rad, wrap_angle, yaw_of
from fglocal.models import get_model
from fglocal.simulation.crlb import nees, pose_error_xi
from tests.sampling import random_network
from tests.tolerances import NOISE_FREE_ROTATION_RAD, NOISE_FREE_TRANSLATION_REL

#: Each agent's pose error against its covariance must lie within this chi-square quantile.
NEES_QUANTILE = 0.999


def _ring_with_nlos(seed: int, model: str):
    """12 agents in a ring (12 reference ranges each, 6 to each neighbour), sigma 2 m given, 10 %
    of the ranges 20-150 m too long (NLOS); returns (problem, truth, the NLOS rows)."""
    rng = np.random.default_rng(seed)
    problem, truth = random_network(rng, {f"u{i}": 12 for i in range(12)}, {(f"u{i}", f"u{(i + 1) % 12}"): 6 for i in range(12)},
                                    sigma_m=2.0, model=model)
    ranges = problem.range_m.copy()
    nlos = rng.choice(len(ranges), size=len(ranges) // 10, replace=False)
    ranges[nlos] += rng.uniform(20.0, 150.0, size=len(nlos))
    return dataclasses.replace(problem, range_m=ranges), truth, set(nlos.tolist())


def _flagged_rows(result):
    rows = set()
    for name, agent in result.agents.items():
        reported = np.array(result.localization[name].rows)
        rows |= set(reported[np.array(agent.outliers, dtype=bool)].tolist())
    return rows


def _nees(agent, truth, model):
    rot, trans = truth
    if model == "6dof":
        return nees(pose_error_xi(agent.world_R_local, agent.world_t_local, rot, trans), agent.covariance)
    err = np.concatenate([[wrap_angle(yaw_of(agent.world_R_local) - yaw_of(rot))], agent.world_t_local - trans])
    return nees(err, agent.model_covariance)


@pytest.mark.parametrize("model", ["6dof", "4dof"])
def test_a_robust_network_flags_every_nlos_range_and_stays_within_its_covariance(model):
    problem, truth, nlos = _ring_with_nlos(4, model)
    result = solve_network(problem, NetworkParams(workers=1, model=model, robust="huber", region=None))
    flagged = _flagged_rows(result)
    assert nlos <= flagged and len(flagged - nlos) <= 2  # measured: all 21 NLOS ranges flagged, none else
    limit = stats.chi2.ppf(NEES_QUANTILE, get_model(model).dof)
    for name, agent in result.agents.items():
        assert agent.status == Status.OK, (name, agent.status_reason)
        assert agent.robust == "huber" and len(agent.outliers) == len(agent.residuals_m) == len(result.localization[name].rows)
        assert _nees(agent, truth[name], model) < limit, name
    assert any("21 ranges flagged as outliers" in w for w in result.warnings) == (len(flagged) == 21)


def test_the_least_squares_network_on_the_same_ranges_is_not_ok():
    """The control: without --robust the same NLOS ranges leave no agent `ok`."""
    problem, _, _ = _ring_with_nlos(4, "4dof")
    result = solve_network(problem, NetworkParams(workers=1, model="4dof", region=None))
    assert not any(a.status == Status.OK for a in result.agents.values())


def test_a_noise_free_robust_network_is_recovered_exactly_and_flags_nothing():
    problem, truth = random_network(np.random.default_rng(7), {"S": 9, "A": 10, "B": 4}, {("A", "B"): 9, ("A", "C"): 8, ("B", "C"): 8})
    result = solve_network(problem, NetworkParams(workers=1, robust="tukey"))
    scene = float(np.ptp(np.vstack([problem.a_point_m, problem.b_point_m]), axis=0).max() + np.max(problem.range_m))
    for name, (rot, trans) in truth.items():
        agent = result.agents[name]
        assert agent.status == Status.OK, (name, agent.status_reason)
        assert not any(agent.outliers)
        assert geodesic_angle_rad(agent.world_R_local, rot) < NOISE_FREE_ROTATION_RAD
        assert np.linalg.norm(agent.world_t_local - trans) < NOISE_FREE_TRANSLATION_REL * scene


def test_robust_network_refusals_name_the_field(rng):
    with pytest.raises(InputError, match="robust must be one of"):
        NetworkParams(robust="l1")
    problem, _ = random_network(rng, {"A": 10}, sigma_m=1.0)
    with pytest.raises(InputError, match="robust loss"):
        solve_network(problem.with_position_noise(1.0, None), NetworkParams(workers=1, robust="huber"))


def test_solve_links_csv_with_robust_reports_the_outliers(tmp_path, capsys):
    problem, _, nlos = _ring_with_nlos(4, "6dof")
    path = tmp_path / "links.csv"
    write_links_csv(path, problem)
    assert main(["solve", str(path), "--robust", "huber", "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    for agent in report["agents"].values():
        assert agent["status"] == "ok" and len(agent["outliers"]) == len(agent["residuals_m"])
        assert agent["num_outliers"] == sum(agent["outliers"])
    assert sum(a["num_outliers"] for a in report["agents"].values()) >= len(nlos)  # a link's flag shows at both ends
    assert any("no region_95 with --robust" in w for w in report["network"]["warnings"])
    capsys.readouterr()
