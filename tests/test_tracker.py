"""fglocal.RangeTracker: buffering, the first full solve, surprises, honest status, several agents, final = batch."""

import dataclasses
import json
from pathlib import Path

import gtsam
import numpy as np
import pytest

import fglocal
from fglocal.core.so3 import geodesic_angle_rad
from tests.tolerances import ENGINES_CHI2_UNITS, FINAL_ROTATION_RAD, FINAL_TRANSLATION_M, TRACKER_CHI2_UNITS, TRACKER_MIN_SHARE

BATCH = fglocal.SolveParams(region=None)
FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"


def _sequence(n=30, snr_db=30.0, seed=0):
    return fglocal.simulate(n, snr_db=snr_db, seed=seed).problem()


def _feed(tracker, problem, upto=None, agent="agent"):
    sigma = problem.sigma_m if problem.sigma_m is not None else [None] * problem.num_measurements
    times = problem.time_s if problem.time_s is not None else [None] * problem.num_measurements
    return [tracker.add(problem.ref_position_m[k], problem.local_position_m[k], problem.range_m[k], t=times[k], sigma_m=sigma[k], agent=agent)
            for k in range(upto or problem.num_measurements)]


def test_buffers_until_the_pipeline_can_solve_then_solves_fully():
    problem = _sequence(10)
    steps = _feed(fglocal.RangeTracker(), problem)
    params = fglocal.SolveParams()
    for step in steps[:params.min_solvable - 1]:
        assert step.buffering and not step.full_solve and step.world_T_local is None and step.trigger == "buffering"
        assert step.status == fglocal.Status.BUFFERING and "buffering" in step.status_reason
        assert f"{step.num_measurements} measurements" in step.status_reason  # its own count, not an earlier row's
    first = steps[params.min_solvable - 1]
    assert first.full_solve and first.trigger == "first" and not first.buffering
    assert first.result is not None and first.result.num_measurements == params.min_solvable
    batch = fglocal.solve_agent(problem.subset(np.arange(params.min_solvable)), BATCH)
    assert first.status == batch.status
    assert [s.num_measurements for s in steps] == list(range(1, 11)) and [s.row for s in steps] == list(range(10))


def test_cheap_steps_follow_the_best_cost_on_seeded_sequences():
    """Statistical: over 5 seeded sequences at 30 dB, the share of steps from the 8th range on within
    one chi-square unit of the batch cost of the same prefix is at least TRACKER_MIN_SHARE."""
    hits = total = cheap = 0
    for seed in range(5):
        problem = _sequence(22, 30.0, seed)
        steps = _feed(fglocal.RangeTracker(), problem)
        for n in range(8, problem.num_measurements + 1):
            best = fglocal.solve_agent(problem.subset(np.arange(n)), BATCH).cost
            step = steps[n - 1]
            total += 1
            cheap += step.trigger == "cheap"
            hits += step.cost is not None and 2.0 * (step.cost - best) <= TRACKER_CHI2_UNITS
    assert hits / total >= TRACKER_MIN_SHARE, (hits, total)
    assert cheap / total >= 0.5  # most steps are cheap updates, not full solves


def test_a_conflicting_range_triggers_a_full_solve():
    problem = _sequence(20, 40.0, 3)
    tracker = fglocal.RangeTracker()
    steps = _feed(tracker, problem, 12)
    assert steps[-1].trigger == "cheap" and steps[-1].covariance is not None
    k = 12
    wrong = problem.range_m[k] + 50.0 * problem.sigma_m[k]  # 50 sigma off the prediction
    step = tracker.add(problem.ref_position_m[k], problem.local_position_m[k], wrong, sigma_m=problem.sigma_m[k])
    assert step.full_solve and step.trigger == "surprise" and step.innovation_sigma > tracker.surprise_sigma
    # an ordinary range does not
    quiet = fglocal.RangeTracker()
    _feed(quiet, problem, 12)
    ordinary = quiet.add(problem.ref_position_m[k], problem.local_position_m[k], problem.range_m[k], sigma_m=problem.sigma_m[k])
    assert ordinary.trigger == "cheap" and ordinary.innovation_sigma < quiet.surprise_sigma


def test_tracked_minima_that_merge_ask_for_a_full_solve():
    """Two tracked minima that have converged onto one pose are no ambiguity any more (and which of
    them is cheaper is round-off): a full solve gives the verdict."""
    problem = _sequence(20, 40.0, 3)
    tracker = fglocal.RangeTracker()
    _feed(tracker, problem, 12)
    track = tracker.agents["agent"]
    best = track.minima[0]
    track.minima = [best, dataclasses.replace(best)]
    assert tracker._cheap(track) == "verdict"
    track.minima = [best]
    assert tracker._cheap(track) == "cheap"


def test_schedule_resolves_at_every_doubling():
    steps = _feed(fglocal.RangeTracker(), _sequence(40, 50.0, 1))
    full = [s for s in steps if s.full_solve]
    scheduled = [(a.num_measurements, b.num_measurements) for a, b in zip(full, full[1:]) if b.trigger == "schedule" and a.world_T_local is not None]
    assert scheduled and all(after == 2 * before for before, after in scheduled)
    assert all(b.num_measurements <= 2 * a.num_measurements for a, b in zip(full, full[1:]))


def test_final_result_equals_the_batch_solve():
    problem = _sequence(25, 30.0, 2)
    tracker = fglocal.RangeTracker()
    steps = _feed(tracker, problem)
    final = tracker.finalize()["agent"]
    batch = fglocal.solve_agent(problem)
    assert final.status == batch.status and final.num_measurements == batch.num_measurements
    assert geodesic_angle_rad(final.world_R_local, batch.world_R_local) <= FINAL_ROTATION_RAD
    assert np.linalg.norm(final.world_t_local - batch.world_t_local) <= FINAL_TRANSLATION_M
    assert final.region is not None  # finalize uses the caller's params, region included
    assert 2.0 * (steps[-1].cost - batch.cost) <= TRACKER_CHI2_UNITS  # and the last add was already there


def test_an_ambiguous_solve_stays_ambiguous_on_cheap_steps():
    flight = fglocal.read_measurements_csv(FLIGHT).agents["uav2"]
    steps = _feed(fglocal.RangeTracker(), flight)
    last_full = None
    for step in steps:
        if step.full_solve:
            last_full = step
        elif last_full is not None:
            assert step.status == last_full.status
            # each row's own reason: which full solve's verdict it carries, and its own N
            assert f"row {last_full.row} (n = {last_full.num_measurements})" in step.status_reason
            assert f"n = {step.num_measurements}" in step.status_reason and step.status_reason != last_full.status_reason
    assert steps[-1].status == fglocal.Status.AMBIGUOUS  # the mirror: cheap updates never turn it ok
    assert fglocal.solve_agent(flight).status == fglocal.Status.AMBIGUOUS


def test_several_agents_are_tracked_apart():
    scenario = fglocal.simulate(16, snr_db=40.0, seed=4, agents=2)
    tracker = fglocal.RangeTracker()
    names = list(scenario.star.agents)
    for k in range(16):  # interleaved, as a star's ranges arrive
        for name in names:
            p = scenario.star.agents[name]
            step = tracker.add(p.ref_position_m[k], p.local_position_m[k], p.range_m[k], sigma_m=p.sigma_m[k], agent=name)
            assert step.agent == name and step.num_measurements == k + 1
    finals = tracker.finalize()
    assert set(finals) == set(names)
    for name in names:
        batch = fglocal.solve_agent(scenario.star.agents[name])
        assert geodesic_angle_rad(finals[name].world_R_local, batch.world_R_local) <= FINAL_ROTATION_RAD


def test_engines_reach_the_same_minimum():
    problem = _sequence(20, 30.0, 5)
    a = _feed(fglocal.RangeTracker(engine="numpy"), problem)
    b = _feed(fglocal.RangeTracker(engine="gtsam"), problem)
    for x, y in zip(a, b):
        if x.trigger == y.trigger == "cheap":  # gtsam's LM stops earlier along flat valleys: numpy's is never worse
            assert 2.0 * (x.cost - y.cost) <= ENGINES_CHI2_UNITS and abs(2.0 * (x.cost - y.cost)) <= TRACKER_CHI2_UNITS


def test_steps_serialise_as_json_and_poses_are_gtsam():
    steps = _feed(fglocal.RangeTracker(sigma_m=5.0), _sequence(10), None)
    for step in steps:
        record = json.loads(json.dumps(step.as_dict(), allow_nan=False))
        assert {"row", "t", "agent", "status", "rotation", "translation", "covariance", "update_ms", "full_solve"} <= set(record)
        assert step.world_T_local is None or isinstance(step.world_T_local, gtsam.Pose3)


@pytest.mark.parametrize("make, field", [
    (lambda: fglocal.RangeTracker(params="fast"), "params"),
    (lambda: fglocal.RangeTracker(params=fglocal.SolveParams(ins_drift=fglocal.DriftSpec())), "ins_drift"),
    (lambda: fglocal.RangeTracker(engine="isam3"), "engine"),
    (lambda: fglocal.RangeTracker(sigma_m=-1.0), "sigma_m"),
    (lambda: fglocal.RangeTracker(resolve_growth=1.0), "resolve_growth"),
    (lambda: fglocal.RangeTracker().add([0, 0], [1, 2, 3], 10.0), "ref_position"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], "here", 10.0), "local_position"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], "far"), "range_m"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], 0.0), "range_m"),
    (lambda: fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], 10.0, agent=3), "agent"),
    (lambda: fglocal.RangeTracker().finalize("nobody"), "nobody"),
])
def test_bad_arguments_are_one_line_fglocal_errors(make, field):
    with pytest.raises(fglocal.InputError, match=field) as info:
        make()
    assert "\n" not in str(info.value)


def test_sigma_for_every_range_or_none():
    tracker = fglocal.RangeTracker()
    tracker.add([0, 0, 0], [1, 2, 3], 10.0, sigma_m=1.0)
    with pytest.raises(fglocal.InputError, match="sigma_m for every range or for none"):
        tracker.add([1, 0, 0], [1, 2, 4], 10.0)


def test_a_pose3_lever_arm_is_its_translation():
    problem = _sequence(8)
    a, b = fglocal.RangeTracker(), fglocal.RangeTracker()
    for k in range(8):
        ref, local = problem.ref_position_m[k], problem.local_position_m[k]
        sa = a.add(gtsam.Point3(ref), gtsam.Pose3(gtsam.Rot3.Rodrigues(0.3, 0.1, 0.2), local), problem.range_m[k], sigma_m=problem.sigma_m[k])
        sb = b.add(ref, local, problem.range_m[k], sigma_m=problem.sigma_m[k])
    assert sa.cost == sb.cost


def test_the_library_page_tracker_snippet_runs(monkeypatch):
    import re

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    page = (root / "docs" / "library.md").read_text()
    (snippet,) = re.findall(r"<!-- tracker-snippet -->\n```python\n(.*?)```", page, flags=re.S)
    scope: dict = {}
    exec(compile(snippet, "docs/library.md", "exec"), scope)
    assert scope["final"].status == fglocal.Status.AMBIGUOUS and scope["step"].status == fglocal.Status.AMBIGUOUS


def test_the_final_step_is_the_batch_solve_at_the_last_row():
    flight = fglocal.read_measurements_csv(FLIGHT).agents["uav2"]
    tracker = fglocal.RangeTracker()
    steps = _feed(tracker, flight)
    final = tracker.final_step("agent")
    assert final.final and final.trigger == "final" and final.full_solve and not any(s.final for s in steps)
    assert final.row == steps[-1].row == flight.num_measurements - 1 and final.t == steps[-1].t == flight.time_s[-1]
    assert final.result.status == final.status and final.num_measurements == flight.num_measurements
    assert json.loads(json.dumps(final.as_dict()))["final"] is True
    assert _buffering_final() is None  # still buffering: no final step


def _buffering_final():
    tracker = fglocal.RangeTracker()
    _feed(tracker, _sequence(10), upto=3)
    return tracker.final_step("agent")


def test_no_ok_step_is_far_outside_its_covariance_on_near_straight_flights():
    """Near-straight flights (1 m jitter, sigma 1 m, N = 25), 6 seeds: before, `ok` steps with NEES
    up to 5.6e5 (seed 2) where chi-square(6) stays under 22.5 at 99.9 %; now no `ok` step has a NEES
    beyond 100 against the truth."""
    from fglocal.simulation.crlb import nees
    from tests.sampling import near_straight_problem

    for seed in range(6):
        problem, rot, trans = near_straight_problem(np.random.default_rng(seed))
        truth = gtsam.Pose3(gtsam.Rot3(rot), trans)
        steps = _feed(fglocal.RangeTracker(), problem)
        for step in steps:
            if step.status == fglocal.Status.OK and step.covariance is not None:
                assert nees(gtsam.Pose3.Logmap(step.world_T_local.between(truth)), step.covariance) < 100.0, (seed, step.row)


# --- transactions (issue 23, item 3): a refused add changes nothing ------------------------------------


def _same_steps(a, b):
    assert (a.row, a.num_measurements, a.status, a.trigger, a.cost) == (b.row, b.num_measurements, b.status, b.trigger, b.cost)


@pytest.mark.parametrize("at", [3, 12])  # while buffering, and after the first full solve
@pytest.mark.parametrize("bad, field", [
    (dict(range_m=1e12), "range_m"),
    (dict(ref_position=[1e12, 0.0, 0.0]), "ref_position"),
    (dict(sigma_m=1e-12), "sigma_m"),
])
def test_a_refused_add_changes_nothing_and_the_tracker_goes_on(at, bad, field):
    """On the old code the bad row stayed in: every later add and finalize failed."""
    problem = _sequence(20, 30.0, 4)
    clean, hit = fglocal.RangeTracker(params=BATCH), fglocal.RangeTracker(params=BATCH)
    expected = _feed(clean, problem)
    steps = _feed(hit, problem, upto=at)
    args = dict(ref_position=problem.ref_position_m[at], local_position=problem.local_position_m[at], range_m=problem.range_m[at],
                sigma_m=problem.sigma_m[at]) | bad
    with pytest.raises(fglocal.InputError, match=field) as info:
        hit.add(**args)
    assert "\n" not in str(info.value)
    assert hit.rows == at and hit.problem().num_measurements == at
    for k in range(at, problem.num_measurements):
        steps.append(hit.add(problem.ref_position_m[k], problem.local_position_m[k], problem.range_m[k], sigma_m=problem.sigma_m[k]))
    for a, b in zip(steps, expected):
        _same_steps(a, b)
    final, batch = hit.finalize()["agent"], clean.finalize()["agent"]
    assert final.cost == batch.cost and final.status == batch.status


def test_the_first_range_of_a_new_agent_refused_leaves_no_agent():
    tracker = fglocal.RangeTracker()
    with pytest.raises(fglocal.InputError, match="range_m"):
        tracker.add([0, 0, 0], [1, 2, 3], 1e12, agent="b")
    assert "b" not in tracker.agents and tracker.rows == 0


def test_a_full_solve_that_fails_or_is_interrupted_rolls_the_add_back(monkeypatch):
    import fglocal.online.tracker as tracker_module

    problem = _sequence(12, 30.0, 5)
    tracker = fglocal.RangeTracker(params=BATCH)
    first = fglocal.SolveParams().min_solvable - 1  # the row whose add runs the first full solve
    _feed(tracker, problem, upto=first)
    real = tracker_module.solve_rigid
    for error in (fglocal.SolverError("no fallback"), KeyboardInterrupt()):
        def refuse(*args, error=error, **kwargs):
            raise error

        monkeypatch.setattr(tracker_module, "solve_rigid", refuse)
        with pytest.raises(type(error)):
            tracker.add(problem.ref_position_m[first], problem.local_position_m[first], problem.range_m[first], sigma_m=problem.sigma_m[first])
        assert tracker.rows == first and tracker.problem().num_measurements == first and tracker.agents["agent"].last is None
    monkeypatch.setattr(tracker_module, "solve_rigid", real)
    step = tracker.add(problem.ref_position_m[first], problem.local_position_m[first], problem.range_m[first], sigma_m=problem.sigma_m[first])
    assert step.row == first and step.trigger == "first"


@pytest.mark.parametrize("t", ["abc", True, [1.0], float("nan")])
def test_a_time_that_is_not_a_number_is_refused(t):
    with pytest.raises(fglocal.InputError, match="t must be a finite time") as info:
        fglocal.RangeTracker().add([0, 0, 0], [1, 2, 3], 10.0, t=t)
    assert "\n" not in str(info.value)


#: Central differences against the analytic predicted-range variance (relative).
INNOVATION_REL = 1e-4
#: Seeded NLOS flights for the robust tracker: N ranges, every OUTLIER_EVERY-th one 20-150 m long.
ROBUST_FLIGHTS, ROBUST_N, OUTLIER_EVERY = 4, 40, 8


def _nlos_flight(seed: int):
    problem = fglocal.simulate(ROBUST_N, sigma_m=1.0, seed=seed).problem()
    rng = np.random.default_rng([seed, 7])
    ranges = problem.range_m.copy()
    rows = np.arange(OUTLIER_EVERY - 1, ROBUST_N, OUTLIER_EVERY)
    ranges[rows] += rng.uniform(20.0, 150.0, size=len(rows))
    return dataclasses.replace(problem, range_m=ranges), rows


def test_the_robust_tracker_leaves_flagged_ranges_out_and_ends_at_the_robust_batch():
    """--robust: full solves flag the NLOS ranges, cheap updates leave them out (their cost is the
    chi-square of the inliers, not of 20-150 m residuals), and the final result is the robust
    batch solve; the least-squares tracker on the same ranges says inconsistent."""
    from scipy import stats

    params = fglocal.SolveParams(robust="huber", region=None)
    for seed in range(ROBUST_FLIGHTS):
        problem, nlos = _nlos_flight(seed)
        tracker = fglocal.RangeTracker(params=params)
        steps = _feed(tracker, problem)
        final = tracker.finalize()["agent"]
        batch = fglocal.solve_agent(problem, params)
        assert final.status == batch.status == fglocal.Status.OK and np.array_equal(final.outliers, batch.outliers)
        assert set(np.flatnonzero(batch.outliers)) >= set(nlos.tolist())  # every NLOS range flagged
        assert geodesic_angle_rad(final.world_R_local, batch.world_R_local) <= FINAL_ROTATION_RAD
        cheap = [s for s in steps if s.trigger == "cheap"]
        assert cheap and all(2.0 * s.cost <= stats.chi2.ppf(0.999, s.num_measurements) for s in cheap)
        assert all(s.status == fglocal.Status.OK for s in steps[-8:])
        plain = _feed(fglocal.RangeTracker(params=BATCH), problem)[-1]
        assert plain.status == fglocal.Status.INCONSISTENT


def test_the_innovation_carries_the_range_calibrations_variance():
    """With --estimate-bias the innovation's predicted-range variance is j^T C j over the joint
    covariance of the pose and the bias: against an independent numerical form (central differences
    of every range in gtsam's right tangent of world_T_local and in b, C = (J^T W J)^-1), which is the
    same first-order quantity in other coordinates; the pose-only form differs by far there."""
    from fglocal.online.update import joint_covariance, range_prediction_variance

    problem = fglocal.simulate(14, sigma_m=1.0, seed=6).problem()
    params = fglocal.SolveParams(estimate_bias=True, region=None)
    tracker = fglocal.RangeTracker(params=params)
    _feed(tracker, problem, upto=12)
    track = tracker.agents["agent"]
    best = track.minima[0]
    ref, local, _, sigma = track.arrays()
    new_ref, new_local = problem.ref_position_m[12], problem.local_position_m[12]
    joint_c = joint_covariance(params.model, params.calibration, track.norm, best, ref, local, sigma, 1.0)
    np.testing.assert_allclose(track.joint, joint_c, rtol=1e-9)  # the step's own joint, kept for the next innovation
    predicted = range_prediction_variance(params.model, params.calibration, track.norm, best, joint_c, new_ref, new_local)
    pose = gtsam.Pose3(gtsam.Rot3(best.rotation), best.translation)
    step = 1e-6

    def ranges(x, refs, locals_):
        moved = pose.retract(x[:6])
        return np.linalg.norm(locals_ @ moved.rotation().matrix().T + moved.translation() - refs, axis=1) + best.bias_m + x[6]

    def jacobian(refs, locals_):
        return np.column_stack([(ranges(step * e, refs, locals_) - ranges(-step * e, refs, locals_)) / (2 * step) for e in np.eye(7)])

    jac = jacobian(ref, local) / sigma[:, None]
    row = jacobian(new_ref[None], new_local[None])[0]
    joint = np.linalg.inv(jac.T @ jac)
    assert predicted == pytest.approx(float(row @ joint @ row), rel=INNOVATION_REL)
    pose_only = float(row[:6] @ joint[:6, :6] @ row[:6])
    assert abs(pose_only - predicted) > 10 * INNOVATION_REL * predicted  # the bias's variance and correlation matter here
