"""fglocal: factor-graph localization of GPS-denied agents from distance-only measurements.

Method: B. Jiang, B. D. O. Anderson, H. Hmam, "3D Mobile Localization Using Distance-only
Measurements" (SDP initialization, then maximum likelihood), with the refinement done by gtsam.

The user API is re-exported here; the subpackages show the stages (docs/design.md):
``core`` (data, normalisation, rotations, findings, keys, range calibration), ``factors`` (gtsam
factors and drop-in helpers), ``models`` (6-DOF, gravity-aligned 4-DOF, planar), ``initialization``
(SDP, yaw search, starts, consensus), ``pipeline`` (search, refine, robust, uncertainty,
observability, ambiguity, status: :func:`solve_agent`), ``online`` (:class:`RangeTracker`: ranges
one at a time), ``drift`` (the INS drift chain),
``network``, ``simulation`` (scenarios, CRLB, sweeps), ``planning``, ``io`` (CSV files, reports,
plots) and ``cli``.
"""

from fglocal.core.calibration import RangeCalibration
from fglocal.core.findings import Code, Finding
from fglocal.core.keys import bias_key, pose_key, scale_key, waypoint_key
from fglocal.core.problem import MIN_SOLVABLE_MEASUREMENTS, MIN_UNIQUE_MEASUREMENTS, RangeProblem, StarProblem
from fglocal.core.so3 import project_to_so3
from fglocal.drift import DriftSpec
from fglocal.errors import FglocalError, InputError, ProblemError, SolverError
from fglocal.factors.links import batch_pose_pose_range_factor, pose_pose_range_factor, range_factor_with_point_variables
from fglocal.factors.model import model_range_factor, model_range_factors
from fglocal.factors.range import batch_range_factor, range_factor, range_factor_to_point, range_factor_to_pose
from fglocal.initialization.sdp import ConstraintSet, InitialEstimate, SdpSettings, linear_initialize, sdp_initialize
from fglocal.io.csv_files import detect_csv_format, read_links_csv, read_measurements_csv, write_links_csv, write_measurements_csv
from fglocal.localize import solve, solve_agent
from fglocal.models import GravityAligned, Model, Planar, Pose6, get_model
from fglocal.network.problem import NetworkProblem
from fglocal.network.solver import NetworkParams, NetworkResult, solve_network
from fglocal.online.tracker import RangeTracker, TrackStep
from fglocal.pipeline.ambiguity import Alternative
from fglocal.pipeline.gradient_flow import refine_gradient_flow
from fglocal.pipeline.integration import PoseSeed, add_link_ranges, add_reference_ranges, initial_pose, seed_pose
from fglocal.pipeline.lm import RefineSettings
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.refine import refine_lm
from fglocal.pipeline.result import AgentResult, StarResult, Status
from fglocal.pipeline.search import SearchSettings
from fglocal.pipeline.uncertainty import PartialEstimate, point_covariances_world, world_sigmas
from fglocal.planning.propose import Proposal, ProposeParams, ReferencePlan, propose
from fglocal.simulation.crlb import CramerRaoBound, cramer_rao_bound, nees, problem_crlb
from fglocal.simulation.scenario import AgentTruth, Scenario, simulate, write_scenario

__version__ = "0.2.0"

__all__ = [
    # data and errors
    "FglocalError", "InputError", "ProblemError", "SolverError", "RangeProblem", "StarProblem",
    "MIN_SOLVABLE_MEASUREMENTS", "MIN_UNIQUE_MEASUREMENTS", "Code", "Finding",
    # the pipeline
    "solve_agent", "solve", "SolveParams", "SearchSettings", "RefineSettings", "SdpSettings", "ConstraintSet",
    "AgentResult", "StarResult", "Status", "Alternative", "InitialEstimate",
    "Model", "Pose6", "GravityAligned", "Planar", "get_model", "RangeCalibration", "DriftSpec", "PartialEstimate",
    "sdp_initialize", "linear_initialize", "refine_lm", "refine_gradient_flow", "project_to_so3",
    "world_sigmas", "point_covariances_world",
    # where to fly next
    "propose", "ProposeParams", "ReferencePlan", "Proposal",
    # online: ranges one at a time
    "RangeTracker", "TrackStep",
    # gtsam factors and drop-in helpers
    "range_factor", "range_factor_to_point", "range_factor_to_pose", "batch_range_factor", "model_range_factor", "model_range_factors", "pose_pose_range_factor",
    "batch_pose_pose_range_factor", "range_factor_with_point_variables", "add_reference_ranges", "add_link_ranges",
    "initial_pose", "seed_pose", "PoseSeed", "pose_key", "bias_key", "scale_key", "waypoint_key",
    # files
    "read_measurements_csv", "write_measurements_csv", "read_links_csv", "write_links_csv", "detect_csv_format",
    # networks
    "NetworkParams", "NetworkProblem", "NetworkResult", "solve_network",
    # simulation and the Cramer-Rao bound
    "AgentTruth", "CramerRaoBound", "Scenario", "cramer_rao_bound", "nees", "problem_crlb", "simulate", "write_scenario",
]
