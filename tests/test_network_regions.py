"""region_95 of network agents (fglocal/network/regions.py): a star agent's is the single-agent
region exactly, a linked agent's is the joint profile's, the JSON report carries both per agent
and per waypoint, --no-region drops them, and the coverage of the true waypoints on seeded batches."""

import json

import numpy as np

from fglocal import NetworkParams, solve_agent, solve_network
from fglocal.cli.main import main
from fglocal.io.csv_files import write_links_csv
from fglocal.network.solver import effective_problem
from tests.sampling import random_network
from tests.scripts_loader import load_script

#: A star agent's waypoint extents against the single-agent solve of its own ranges, relative to the
#: largest extent [-]: the same exploration from minima equal to LM's round-off (measured <= 4e-9).
STAR_REGION_EXTENT_REL = 1e-6
#: Range sigma of the 60 dB networks: ranges of 500-1500 m [m].
SIGMA_60DB_M = 1.0
#: Coverage band of the quick benchmark's cells (4 networks each, sigma 5 m): wide, since a handful of
#: networks' shares scatter by several points about the 95 % the full benchmark measures.
QUICK_COVERAGE_BAND = (0.80, 1.0)
#: Networks of the linked-agent batch, and the band of the linked agents' coverage there.
LINKED_NETWORKS, LINKED_COVERAGE_BAND = 8, (0.80, 1.0)


def _true_waypoints(problem, result, truth, name):
    i = problem.agents.index(name)
    rot, trans = truth[name]
    return problem.local_points_of(i, np.array(result.localization[name].rows)) @ rot.T + trans


def test_star_agent_region_is_the_single_agent_region():
    problem, _ = random_network(np.random.default_rng(0), {"A": 12, "B": 15, "C": 10}, sigma_m=SIGMA_60DB_M)
    result = solve_network(problem, NetworkParams(workers=1))
    for i, name in enumerate(problem.agents):
        single = solve_agent(effective_problem(problem, i, {}))
        network_region, single_region = result.agents[name].region, single.region
        assert network_region is not None and single_region is not None
        expected = single_region.waypoint_extents_m()
        assert np.max(np.abs(network_region.waypoint_extents_m() - expected)) <= STAR_REGION_EXTENT_REL * expected.max()
        assert network_region.method == single_region.method  # the single-agent exploration itself, no joint profile


def test_linked_agent_region_covers_the_true_waypoints_on_a_seeded_batch():
    shares = []
    for seed in range(LINKED_NETWORKS):
        problem, truth = random_network(np.random.default_rng(seed), {"A": 15}, {("A", "B"): 15}, sigma_m=5.0)
        result = solve_network(problem, NetworkParams(workers=1))
        region = result.agents["B"].region  # B ranges to A only
        assert region is not None and region.method.endswith("+joint_profile")
        shares.append(float(np.mean(region.contains_waypoints(_true_waypoints(problem, result, truth, "B")))))
    assert LINKED_COVERAGE_BAND[0] <= np.mean(shares) <= LINKED_COVERAGE_BAND[1]


def test_region_params_none_skips_the_regions():
    problem, _ = random_network(np.random.default_rng(1), {"A": 15}, {("A", "B"): 12}, sigma_m=5.0)
    result = solve_network(problem, NetworkParams(workers=1, region=None))
    assert all(agent.region is None for agent in result.agents.values())
    assert all(agent.covariance is not None for agent in result.agents.values())  # the marginals stay


def test_network_report_has_region_95_per_agent_and_waypoint_and_no_region_drops_it(tmp_path):
    problem, _ = random_network(np.random.default_rng(2), {"A": 15, "B": 10}, {("B", "C"): 12}, sigma_m=5.0)
    links = tmp_path / "links.csv"
    write_links_csv(links, problem)
    out, bare = tmp_path / "report.json", tmp_path / "bare.json"
    assert main(["solve", str(links), "--json", str(out)]) == 0
    agents = json.loads(out.read_text())["agents"]
    assert set(agents) == {"A", "B", "C"}
    for agent in agents.values():
        assert agent["region_95"] is not None and agent["region_95"]["waypoint_extent_m"] is not None
        assert agent["waypoints"] and all(w["region_95"] for w in agent["waypoints"])
    assert "joint_profile" in agents["C"]["region_95"]["method"]
    assert main(["solve", str(links), "--no-region", "--json", str(bare)]) == 0
    agents = json.loads(bare.read_text())["agents"]
    assert all(a["region_95"] is None and all(w["region_95"] is None for w in a["waypoints"]) for a in agents.values())


def test_bench_network_regions_quick_prints_coverage_in_band(capsys):
    rows = load_script("bench_network_regions").run(quick=True)
    out = capsys.readouterr().out
    assert "region %" in out and "worst cell" in out
    assert [r["family"] for r in rows] == ["star", "chain"]
    for row in rows:
        assert QUICK_COVERAGE_BAND[0] <= row["coverage"] <= QUICK_COVERAGE_BAND[1]
    assert rows[1]["linked"] is not None and QUICK_COVERAGE_BAND[0] <= rows[1]["linked"] <= QUICK_COVERAGE_BAND[1]
