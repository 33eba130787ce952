"""fglocal: factor-graph localization of GPS-denied agents from distance-only measurements.

Method: B. Jiang, B. D. O. Anderson, H. Hmam, "3D Mobile Localization Using Distance-only
Measurements" (SDP initialization, then maximum likelihood), with the refinement done by gtsam.
"""

from fglocal.crlb import CramerRaoBound, cramer_rao_bound, nees, problem_crlb
from fglocal.errors import FglocalError, InputError, ProblemError, SolverError
from fglocal.factors import (
    batch_pose_pose_range_factor, batch_range_factor, pose_pose_range_factor, range_factor, range_factor_with_point_variables,
)
from fglocal.gtsam_integration import add_link_ranges, add_reference_ranges, initial_pose
from fglocal.initialization import ConstraintSet, InitialEstimate, SdpSettings, linear_initialize, sdp_initialize
from fglocal.keys import pose_key
from fglocal.network import NetworkProblem
from fglocal.network_solver import NetworkParams, NetworkResult, solve_network
from fglocal.problem import RangeProblem, StarProblem
from fglocal.refinement import RefineSettings, refine_gradient_flow, refine_lm
from fglocal.result import AgentResult, StarResult, Status
from fglocal.scenario_io import detect_csv_format, read_links_csv, read_measurements_csv, write_links_csv, write_measurements_csv
from fglocal.simulation import AgentTruth, Scenario, simulate, write_scenario
from fglocal.so3 import project_to_so3
from fglocal.solver import SolveParams, solve, solve_agent

__version__ = "0.1.0"

__all__ = [
    "AgentResult", "ConstraintSet", "FglocalError", "InitialEstimate", "InputError", "ProblemError",
    "RangeProblem", "RefineSettings", "SdpSettings", "SolveParams", "SolverError", "StarProblem",
    "StarResult", "Status", "batch_range_factor", "linear_initialize", "pose_key", "project_to_so3",
    "range_factor", "read_measurements_csv", "refine_gradient_flow", "refine_lm", "sdp_initialize",
    "solve", "solve_agent", "write_measurements_csv",
    # many agents in one graph (issue 5)
    "NetworkParams", "NetworkProblem", "NetworkResult", "add_link_ranges", "add_reference_ranges", "batch_pose_pose_range_factor",
    "detect_csv_format", "initial_pose", "pose_pose_range_factor", "range_factor_with_point_variables", "read_links_csv",
    "solve_network", "write_links_csv",
    # simulation and the Cramer-Rao bound (issue 4)
    "AgentTruth", "CramerRaoBound", "Scenario", "cramer_rao_bound", "nees", "problem_crlb", "simulate", "write_scenario",
]
