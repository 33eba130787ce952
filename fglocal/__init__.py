"""fglocal: factor-graph localization of GPS-denied agents from distance-only measurements.

Method: B. Jiang, B. D. O. Anderson, H. Hmam, "3D Mobile Localization Using Distance-only
Measurements" (SDP initialization, then maximum likelihood), with the refinement done by gtsam.
"""

from fglocal.crlb import CramerRaoBound, cramer_rao_bound, nees, problem_crlb
from fglocal.errors import FglocalError, InputError, ProblemError, SolverError
from fglocal.factors import batch_range_factor, range_factor
from fglocal.initialization import ConstraintSet, InitialEstimate, SdpSettings, linear_initialize, sdp_initialize
from fglocal.keys import pose_key
from fglocal.problem import RangeProblem, StarProblem
from fglocal.refinement import RefineSettings, refine_gradient_flow, refine_lm
from fglocal.result import AgentResult, StarResult, Status
from fglocal.scenario_io import read_measurements_csv, write_measurements_csv
from fglocal.simulation import AgentTruth, Scenario, simulate, write_scenario
from fglocal.so3 import project_to_so3
from fglocal.solver import SolveParams, solve, solve_agent

__version__ = "0.1.0"

__all__ = [
    "AgentResult", "AgentTruth", "ConstraintSet", "CramerRaoBound", "FglocalError",
    "InitialEstimate", "InputError", "ProblemError", "RangeProblem", "RefineSettings", "Scenario",
    "SdpSettings", "SolveParams", "SolverError", "StarProblem", "StarResult", "Status",
    "batch_range_factor", "cramer_rao_bound", "linear_initialize", "nees", "pose_key",
    "problem_crlb", "project_to_so3", "range_factor", "read_measurements_csv",
    "refine_gradient_flow", "refine_lm", "sdp_initialize", "simulate", "solve", "solve_agent",
    "write_measurements_csv", "write_scenario",
]
