"""The drift chain where gtsam's undamped iSAM2 step meets a chain its ranges barely pin: the solve
is `unobservable` with one sentence naming what to change, never a gtsam traceback."""

from pathlib import Path

import numpy as np

import fglocal
from fglocal.core.drift_spec import DriftSpec
from fglocal.core.problem import RangeProblem
from fglocal.io.csv_files import read_trajectories_csv

GOOD = Path(__file__).resolve().parents[1] / "scenarios" / "plan_good.csv"


def test_an_indeterminate_chain_is_unobservable_in_one_sentence():
    traj = read_trajectories_csv(GOOD)["uav2"]
    ranges = np.linalg.norm(traj.local_position_m - traj.ref_position_m, axis=1)  # the identity frame
    rng = np.random.default_rng([0, 11])  # the draw first seen to raise (a 6-DOF waypoint per range, 10 s apart)
    problem = RangeProblem(traj.ref_position_m, traj.local_position_m, np.abs(ranges + 5.0 * rng.standard_normal(len(ranges))),
                           sigma_m=5.0, time_s=traj.time_s, agent="a")
    result = fglocal.solve_agent(problem, fglocal.SolveParams(ins_drift=DriftSpec(window_s=100.0)))
    assert result.status == fglocal.Status.UNOBSERVABLE and result.world_R_local is None
    assert "the drift chain's linear system is singular" in result.status_reason and "\n" not in result.status_reason
