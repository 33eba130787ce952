"""Networks of every pose model (6dof, 4dof, planar): exact recovery, the joint covariance against
an independent numerical sigma^2 (J^T J)^-1, and a star's agents against each agent solved alone."""

import dataclasses

import numpy as np
import pytest

from fglocal import InputError, NetworkParams, SolveParams, Status, solve_agent, solve_network
from fglocal.core.so3 import exp_map, geodesic_angle_rad, rz
from fglocal.factors.links import batch_pose_pose_range_factor, model_link_range_factor
from fglocal.models import MODEL_NAMES, get_model
from tests.sampling import random_network
from tests.tolerances import COVARIANCE_REL, FACTOR_ERROR_M, NOISE_FREE_ROTATION_RAD, NOISE_FREE_TRANSLATION_REL

#: A star agent S, a chain ref-A-B, and C reached through A and B together.
REFERENCE_RANGES = {"S": 9, "A": 10, "B": 4}
LINKS = {("A", "B"): 9, ("A", "C"): 5, ("B", "C"): 5}
EXPECTED_ROUNDS = {"6dof": [0, 0, 1, 2], "4dof": [0, 0, 1, 1], "planar": [0, 0, 0, 1]}
#: Central-difference step of the numerical Jacobian [rad, m]: truncation ~h^2 |r''|, round-off
#: ~1e-16 |r| / h, both far below COVARIANCE_REL on ~1e3 m lever arms.
NUMERICAL_STEP = 1e-5


def _serial(model):
    return NetworkParams(workers=1, model=model)


def _scene_size(problem):
    return float(np.ptp(np.vstack([problem.a_point_m, problem.b_point_m]), axis=0).max() + np.max(problem.range_m))


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_a_noise_free_network_of_each_model_is_recovered_exactly(model):
    problem, truth = random_network(np.random.default_rng(7), REFERENCE_RANGES, LINKS, model=model)
    result = solve_network(problem, _serial(model))
    scene = _scene_size(problem)
    for name, (rot, trans) in truth.items():
        agent = result.agents[name]
        assert agent.status == Status.OK, (model, name, agent.status_reason)
        assert (agent.model, agent.dof) == (model, get_model(model).dof)
        assert geodesic_angle_rad(agent.world_R_local, rot) < NOISE_FREE_ROTATION_RAD, (model, name)
        assert np.linalg.norm(agent.world_t_local - trans) < NOISE_FREE_TRANSLATION_REL * scene, (model, name)
    # the model's counting rule (min_unique ranges to the localized framework: 7, 5, 4): B has 4 to the
    # reference and 9 to A; C has 5 to A and 5 to B
    assert [result.localization[n].round for n in "SABC"] == EXPECTED_ROUNDS[model]


def _pose_of(model: str, rot0, t0, delta):
    """(R, T) of the model's parameters: a right-tangent step (omega, v) from (R0, T0) for 6 DOF;
    the absolute [yaw, T] for 4 DOF and [yaw, t_x, t_y] for the planar model."""
    if model == "6dof":
        return rot0 @ exp_map(delta[:3][None])[0], t0 + rot0 @ delta[3:]
    if model == "4dof":
        return rz(delta[0]), delta[1:4]
    return rz(delta[0]), np.array([delta[1], delta[2], 0.0])


def _numerical_covariance(problem, poses, model, names):
    """sigma^2 (J^T J)^-1 over every agent's parameters, J by central differences of the whitened
    residuals |p_a - p_b| - d written out here (independent of the factors)."""
    dof = get_model(model).dof
    index = {name: k for k, name in enumerate(problem.agents)}
    start = {name: (np.zeros(6) if model == "6dof" else get_model(model).parameter_values(*poses[name])) for name in names}

    def residuals(params):
        def ends(agents, points):
            out = points.copy()
            for name in names:
                sel = agents == index[name]
                rot, trans = _pose_of(model, *poses[name], params[name])
                out[sel] = points[sel] @ rot.T + trans
            return out

        diff = ends(problem.a_index, problem.a_point_m) - ends(problem.b_index, problem.b_point_m)
        return (np.linalg.norm(diff, axis=1) - problem.range_m) / problem.sigma_m

    columns = []
    for name in names:
        for j in range(dof):
            step = np.zeros(dof)
            step[j] = NUMERICAL_STEP
            up, down = dict(start), dict(start)
            up[name], down[name] = start[name] + step, start[name] - step
            columns.append((residuals(up) - residuals(down)) / (2 * NUMERICAL_STEP))
    jac = np.column_stack(columns)
    return np.linalg.inv(jac.T @ jac)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_the_joint_covariance_is_sigma2_inverse_jtj_in_the_models_parameters(model):
    problem, _ = random_network(np.random.default_rng(11), {"A": 10, "B": 5}, {("A", "B"): 8}, sigma_m=2.0, model=model)
    result = solve_network(problem, dataclasses.replace(_serial(model), region=None))
    names = ["A", "B"]
    poses = {n: (result.agents[n].world_R_local, result.agents[n].world_t_local) for n in names}
    expected = _numerical_covariance(problem, poses, model, names)
    dof = get_model(model).dof
    for k, name in enumerate(names):
        block = expected[k * dof:(k + 1) * dof, k * dof:(k + 1) * dof]
        got = result.agents[name].covariance if model == "6dof" else result.agents[name].model_covariance
        assert np.linalg.norm(got - block) < COVARIANCE_REL * np.linalg.norm(block), (model, name)
        if model != "6dof":  # the reported 6x6 is that one mapped as one agent's solve maps it
            np.testing.assert_allclose(result.agents[name].covariance, get_model(model).pose_covariance(poses[name][0], got), rtol=1e-12, atol=0)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_a_star_networks_agents_equal_each_agent_solved_alone(model):
    problem, _ = random_network(np.random.default_rng(5), {"A": 12, "B": 15}, sigma_m=1.0, model=model)
    result = solve_network(problem, _serial(model))
    for name, single_problem in problem.star().items():
        single = solve_agent(single_problem, SolveParams(model=model))
        joint = result.agents[name]
        assert joint.status == single.status, (name, joint.status_reason, single.status_reason)
        # both are LM minima to a 1e-12 relative cost tolerance, which leaves ~1e-9 in the parameters
        assert geodesic_angle_rad(joint.world_R_local, single.world_R_local) < 1e-8
        np.testing.assert_allclose(joint.world_t_local, single.world_t_local, atol=1e-5)
        assert np.linalg.norm(joint.covariance - single.covariance) < COVARIANCE_REL * np.linalg.norm(single.covariance)
        assert np.linalg.norm(joint.model_covariance - single.model_covariance) < COVARIANCE_REL * np.linalg.norm(single.model_covariance)
        assert joint.region is not None and joint.region.waypoint_dims == single.region.waypoint_dims == get_model(model).waypoint_dims
        np.testing.assert_allclose(joint.region.waypoint_shapes, single.region.waypoint_shapes, rtol=1e-4)


@pytest.mark.parametrize("model", ["4dof", "planar"])
def test_linked_agents_of_the_yaw_models_get_the_joint_profile_region(model):
    problem, truth = random_network(np.random.default_rng(3), {"A": 10}, {("A", "B"): 9}, sigma_m=1.0, model=model)
    result = solve_network(problem, _serial(model))
    region = result.agents["B"].region
    assert region is not None and region.method.endswith("+joint_profile") and region.waypoint_dims == get_model(model).waypoint_dims
    assert all(abs(geodesic_angle_rad(m["rot"], rz(np.arctan2(m["rot"][1, 0], m["rot"][0, 0])))) < 1e-12 for m in region.minima)  # yaw only
    assert np.all(np.isfinite(region.waypoint_shapes))


def test_the_models_link_factor_is_the_pose3_link_for_6dof(rng):
    import gtsam

    a_local, b_local = rng.normal(size=(5, 3)) * 100, rng.normal(size=(5, 3)) * 100
    ranges = rng.uniform(500, 900, size=5)
    values = gtsam.Values()
    values.insert(1, gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3) * 300))
    values.insert(2, gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3) * 300))
    generic = model_link_range_factor("6dof", 1, 2, ranges, 1.5, a_local, b_local)
    pose3 = batch_pose_pose_range_factor(1, 2, ranges, 1.5, a_local, b_local)
    assert abs(generic.error(values) - pose3.error(values)) < FACTOR_ERROR_M
    np.testing.assert_allclose(generic.linearize(values).jacobian()[0], pose3.linearize(values).jacobian()[0], rtol=1e-12, atol=1e-12)


def test_network_model_and_position_noise_refusals_name_the_field(rng):
    with pytest.raises(InputError, match="model must be one of"):
        NetworkParams(model="5dof")
    problem, _ = random_network(rng, {"A": 10}, sigma_m=1.0, model="4dof")
    with pytest.raises(InputError, match="6-DOF poses without a range calibration or robust loss only"):
        solve_network(problem.with_position_noise(1.0, None), _serial("4dof"))
    with pytest.raises(InputError, match="offset_m"):
        random_network(rng, {"A": 10}, model="planar", offset_m=(0.0, 0.0, 10.0))


#: Each radio's (bias [m], scale [-]); C's radio is exact.
RADIOS = {"S": (0.7, 3e-4), "A": (3.0, 2e-4), "B": (-1.5, -1e-4), "C": (0.0, 0.0)}
CALIBRATED_REFERENCE = {"S": 12, "A": 14, "B": 6}
CALIBRATED_LINKS = {("A", "B"): 12, ("A", "C"): 8, ("B", "C"): 8}
#: Bias [m] and scale [-] recovered without noise (the scale's column |p - x| ~ 1e3 m makes LM stop ~1e-12 from it).
NOISE_FREE_BIAS_M = 1e-6
NOISE_FREE_SCALE = 1e-9


@pytest.mark.parametrize("model", MODEL_NAMES)
@pytest.mark.parametrize("bias, scale", [(True, False), (False, True), (True, True)])
def test_a_noise_free_network_with_radio_calibration_is_recovered_exactly(model, bias, scale):
    radios = {n: (b if bias else 0.0, k if scale else 0.0) for n, (b, k) in RADIOS.items()}
    problem, truth = random_network(np.random.default_rng(3), CALIBRATED_REFERENCE, CALIBRATED_LINKS, model=model, radios=radios)
    result = solve_network(problem, NetworkParams(workers=1, model=model, estimate_bias=bias, estimate_scale=scale))
    scene = _scene_size(problem)
    for name, (rot, trans) in truth.items():
        agent = result.agents[name]
        assert agent.status == Status.OK, (name, agent.status_reason)
        assert agent.dof == get_model(model).dof + bias + scale
        assert geodesic_angle_rad(agent.world_R_local, rot) < NOISE_FREE_ROTATION_RAD, name
        assert np.linalg.norm(agent.world_t_local - trans) < NOISE_FREE_TRANSLATION_REL * scene, name
        assert (agent.range_bias_m is None) != bias and (agent.range_scale is None) != scale
        if bias:
            assert abs(agent.range_bias_m - radios[name][0]) < NOISE_FREE_BIAS_M, name
        if scale:
            assert abs(agent.range_scale - radios[name][1]) < NOISE_FREE_SCALE, name
    assert any("no region_95 with the range" in w for w in result.warnings)


def _calibrated_residuals(problem, names, model, poses, params):
    """Whitened (1 + k_a + k_b) |p_a - p_b| + b_a + b_b - d over every range, written out here;
    ``params[name]`` = the model's parameters then [b, k]."""
    dof = get_model(model).dof
    index = {name: k for k, name in enumerate(problem.agents)}
    a_world, b_world = problem.a_point_m.copy(), problem.b_point_m.copy()
    offset, gain = np.zeros(problem.num_ranges), np.zeros(problem.num_ranges)
    for name in names:
        rot, trans = _pose_of(model, *poses[name], params[name][:dof])
        for ends, world in ((problem.a_index, a_world), (problem.b_index, b_world)):
            sel = ends == index[name]
            world[sel] = world[sel] @ rot.T + trans
            offset[sel] += params[name][dof]
            gain[sel] += params[name][dof + 1]
    dist = np.linalg.norm(a_world - b_world, axis=1)
    return (dist + gain * dist + offset - problem.range_m) / problem.sigma_m


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_the_covariance_with_radio_calibration_is_sigma2_inverse_jtj(model):
    problem, _ = random_network(np.random.default_rng(11), {"A": 12, "B": 8}, {("A", "B"): 12}, sigma_m=2.0, model=model, radios=RADIOS)
    result = solve_network(problem, NetworkParams(workers=1, model=model, estimate_bias=True, estimate_scale=True, region=None))
    names, dof = ["A", "B"], get_model(model).dof
    agents = {n: result.agents[n] for n in names}
    poses = {n: (a.world_R_local, a.world_t_local) for n, a in agents.items()}
    start = {n: np.concatenate([np.zeros(6) if model == "6dof" else get_model(model).parameter_values(*poses[n]),
                                [agents[n].range_bias_m, agents[n].range_scale]]) for n in names}
    columns = []
    for name in names:
        for j in range(dof + 2):
            step = np.zeros(dof + 2)
            step[j] = NUMERICAL_STEP if j < dof + 1 else NUMERICAL_STEP * 1e-3  # k is ~1e-4: a smaller step
            up, down = dict(start), dict(start)
            up[name], down[name] = start[name] + step, start[name] - step
            columns.append((_calibrated_residuals(problem, names, model, poses, up) - _calibrated_residuals(problem, names, model, poses, down))
                           / (2 * step[j]))
    jac = np.column_stack(columns)
    expected = np.linalg.inv(jac.T @ jac)
    width = dof + 2
    for k, name in enumerate(names):
        block = expected[k * width:(k + 1) * width, k * width:(k + 1) * width]
        got = agents[name].covariance if model == "6dof" else agents[name].model_covariance
        assert np.linalg.norm(got - block[:dof, :dof]) < COVARIANCE_REL * np.linalg.norm(block[:dof, :dof]), name
        assert agents[name].range_bias_sigma_m == pytest.approx(np.sqrt(block[dof, dof]), rel=COVARIANCE_REL)
        assert agents[name].range_scale_sigma == pytest.approx(np.sqrt(block[dof + 1, dof + 1]), rel=COVARIANCE_REL)


def test_calibration_with_position_noise_is_refused(rng):
    problem, _ = random_network(rng, {"A": 10}, sigma_m=1.0)
    with pytest.raises(InputError, match="without a range calibration or robust loss only"):
        solve_network(problem.with_position_noise(1.0, None), NetworkParams(workers=1, estimate_bias=True))


@pytest.mark.parametrize("model", MODEL_NAMES)
@pytest.mark.parametrize("calibration", [dict(estimate_bias=True), dict(estimate_bias=True, estimate_scale=True)])
def test_a_star_agents_calibrated_region_is_its_single_agent_region(model, calibration):
    """With the radio calibration estimated, a star agent (no links) still gets region_95: its
    ranges and unknowns are one agent's, so its region is solve_agent's with the calibration
    profiled out (the waypoint ellipsoids to a relative 1e-4)."""
    problem, _ = random_network(np.random.default_rng(5), {"A": 12, "B": 15}, sigma_m=1.0, model=model)
    result = solve_network(problem, dataclasses.replace(_serial(model), **calibration))
    for name, single_problem in problem.star().items():
        single = solve_agent(single_problem, SolveParams(model=model, **calibration))
        joint = result.agents[name]
        assert joint.region is not None and single.region is not None, name
        np.testing.assert_allclose(joint.region.waypoint_shapes, single.region.waypoint_shapes, rtol=1e-4)
