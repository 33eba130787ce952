"""A hypothesis fuzz of the public functions' argument types (issue 23, item 2): anything drawn
from strings, booleans, None, numbers, short lists and arrays of the wrong shape is either taken or
refused with one of fglocal's own errors, never a raw TypeError, ValueError or AttributeError."""

import gtsam
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fglocal

GARBAGE = st.one_of(
    st.none(), st.booleans(), st.text(max_size=6), st.integers(-3, 40), st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(-10, 10), max_size=4), st.sampled_from([np.zeros((5, 2)), np.eye(3), np.zeros(6), np.eye(6), np.ones((2, 3)),
                                                                 gtsam.Pose3(), gtsam.Values(), gtsam.NonlinearFactorGraph(), b"\x00"]),
)

CALLS = {
    "RangeProblem": (fglocal.RangeProblem, 3),
    "StarProblem": (fglocal.StarProblem, 1),
    "solve_agent": (fglocal.solve_agent, 1),
    "solve": (fglocal.solve, 1),
    "solve_network": (fglocal.solve_network, 1),
    "sdp_initialize": (fglocal.sdp_initialize, 1),
    "linear_initialize": (fglocal.linear_initialize, 1),
    "initial_pose": (fglocal.initial_pose, 1),
    "refine_lm": (fglocal.refine_lm, 2),
    "refine_gradient_flow": (fglocal.refine_gradient_flow, 2),
    "project_to_so3": (fglocal.project_to_so3, 1),
    "world_sigmas": (fglocal.world_sigmas, 3),
    "point_covariances_world": (fglocal.point_covariances_world, 3),
    "cramer_rao_bound": (fglocal.cramer_rao_bound, 5),
    "problem_crlb": (fglocal.problem_crlb, 3),
    "nees": (fglocal.nees, 2),
    "add_reference_ranges": (fglocal.add_reference_ranges, 4),
    "add_link_ranges": (fglocal.add_link_ranges, 7),
    "range_factor": (fglocal.range_factor, 5),
    "range_factor_to_point": (fglocal.range_factor_to_point, 5),
    "range_factor_to_pose": (fglocal.range_factor_to_pose, 5),
    "batch_range_factor": (fglocal.batch_range_factor, 5),
    "pose_pose_range_factor": (fglocal.pose_pose_range_factor, 6),
    "batch_pose_pose_range_factor": (fglocal.batch_pose_pose_range_factor, 6),
    "get_model": (fglocal.get_model, 1),
    "simulate": (lambda n, snr: fglocal.simulate(n, snr_db=snr), 2),
    "SolveParams": (lambda a, b, c, d: fglocal.SolveParams(model=a, robust=b, estimate_bias=c, robust_k=d), 4),
    "RangeTracker": (lambda a, b: fglocal.RangeTracker(sigma_m=a, model=b), 2),
    "RangeTracker.add": (lambda a, b, c, d, e: fglocal.RangeTracker().add(a, b, c, t=d, sigma_m=e), 5),
    "DriftSpec.parse": (fglocal.DriftSpec.parse, 1),
    "read_measurements_csv": (fglocal.read_measurements_csv, 1),
    "read_links_csv": (fglocal.read_links_csv, 1),
    "write_measurements_csv": (fglocal.write_measurements_csv, 2),
    "write_links_csv": (fglocal.write_links_csv, 2),
    "write_scenario": (lambda path: fglocal.write_scenario(path, fglocal.simulate(8, snr_db=30)), 1),
    "NetworkProblem.from_star": (fglocal.NetworkProblem.from_star, 1),
}


@pytest.mark.parametrize("name", sorted(CALLS))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_wrong_argument_types_are_refused_with_fglocal_errors(name, data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the readers and writers take the drawn strings as paths
    func, arity = CALLS[name]
    args = [data.draw(GARBAGE, label=f"arg{k}") for k in range(arity)]
    try:
        func(*args)
    except fglocal.FglocalError as exc:
        assert "\n" not in str(exc), str(exc)
