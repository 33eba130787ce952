"""The Python-driven Levenberg-Marquardt gives gtsam's answer."""

import gtsam
import numpy as np
import pytest

import fglocal
from fglocal.pipeline.lm import RefineSettings, lm_params, optimize_lm
from tests.sampling import random_network, random_problem


@pytest.mark.parametrize("diagonal_damping", [True, False])
def test_same_minimum_as_gtsams_optimizer(rng, diagonal_damping):
    network, truth = random_network(rng, {"A": 10, "B": 8}, {("A", "B"): 8}, sigma_m=1.0)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    keys = {name: gtsam.symbol("q", i) for i, name in enumerate(network.agents)}
    start = {name: gtsam.Pose3(gtsam.Rot3(rot), trans).compose(gtsam.Pose3.Expmap(np.r_[0.03, -0.02, 0.01, 8.0, -5.0, 3.0]))
             for name, (rot, trans) in truth.items()}
    for i, (name, problem) in enumerate(network.star().items()):
        fglocal.add_reference_ranges(graph, values, keys[name], problem, initial=start[name], gps_sigma_m=2.0,
                                     reference_point_keys=[gtsam.symbol("g", 100 * i + k) for k in range(problem.num_measurements)])
    links = ~network.is_reference_row
    fglocal.add_link_ranges(graph, values, keys["A"], keys["B"], network.a_point_m[links], network.b_point_m[links], network.range_m[links], 1.0)
    settings = RefineSettings(diagonal_damping=diagonal_damping)
    ours = optimize_lm(graph, values, settings)
    theirs = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params(settings)).optimize()
    assert ours.converged and ours.iterations > 1 and ours.final_cost < ours.initial_cost
    assert ours.final_cost == pytest.approx(graph.error(theirs), rel=1e-9)
    for key in keys.values():
        assert np.abs(ours.values.atPose3(key).localCoordinates(theirs.atPose3(key))).max() < 1e-6


def test_stops_at_the_iteration_cap_and_says_so(rng):
    problem, *_ = random_problem(rng, 12, sigma_m=1.0)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    key = gtsam.symbol("q", 0)
    fglocal.add_reference_ranges(graph, values, key, problem, initial=gtsam.Pose3(gtsam.Rot3(), np.zeros(3)).compose(gtsam.Pose3.Expmap(np.full(6, 0.3))))
    out = optimize_lm(graph, values, RefineSettings(max_iterations=1))
    assert out.iterations == 1 and not out.converged and "iteration cap" in out.stop_reason
