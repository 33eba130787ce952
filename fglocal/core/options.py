"""The one table of every named option: each option is a string enum whose values are what the
CLI, the JSON reports and the parameter records accept (a member compares equal to its string).
:meth:`Option.parse` turns a string into the member or refuses it in one line naming the field."""

from __future__ import annotations

import enum

from fglocal.errors import InputError


class Option(str, enum.Enum):
    """A named option: ``Option.parse(value, field)`` or a one-line error naming ``field``.
    (``enum.StrEnum`` from Python 3.11; this is its 3.10 form: printed and formatted as its value.)"""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted strings, in the table's order (argparse ``choices``)."""
        return tuple(member.value for member in cls)

    @classmethod
    def parse(cls, value, field: str, fix: str = ""):
        """``value`` as a member of this option; InputError naming ``field`` otherwise."""
        if isinstance(value, cls):
            return value
        try:
            return cls(value)
        except ValueError:
            shown = repr(value) if isinstance(value, str) else type(value).__name__
            raise InputError(f"{field} must be one of {', '.join(cls.names())}{fix}, got {shown[:60]}") from None


class Initializer(Option):
    """6 DOF starts: the paper's SDP (III-A/B), the unconstrained lifted least squares, or SDP with the linear fallback."""

    AUTO = "auto"
    SDP = "sdp"
    LINEAR = "linear"


class Refiner(Option):
    """The refinement: gtsam's Levenberg-Marquardt, or the paper's gradient flow (a comparison)."""

    LM = "lm"
    GRADIENT_FLOW = "gradient_flow"


class PolishEngine(Option):
    """Where the search's basins are polished: the compiled batch LM, or gtsam (a comparison)."""

    COMPILED = "compiled"
    GTSAM = "gtsam"


class RobustLoss(Option):
    """The m-estimators against NLOS outliers."""

    HUBER = "huber"
    CAUCHY = "cauchy"
    TUKEY = "tukey"


class RegionMethod(Option):
    """How the 95 % region is explored: profile walks (the default), straight rays (a comparison), the linearised ellipsoid."""

    PROFILE_RAYS = "profile_rays"
    RAYS = "rays"
    GAUSSIAN = "gaussian"


class SdpSolver(Option):
    """The SDP's solver: fglocal's interior-point method, or cvxpy + Clarabel (the reference)."""

    IPM = "ipm"
    CVXPY = "cvxpy"


class TrackerEngine(Option):
    """The tracker's cheap update: the numpy warm-started LM, or gtsam's (a comparison)."""

    NUMPY = "numpy"
    GTSAM = "gtsam"


class CompileMode(Option):
    """When the kernels run compiled (``FGLOCAL_COMPILED``)."""

    AUTO = "auto"
    ALWAYS = "always"
    NEVER = "never"


class ProposeMove(Option):
    """Who flies a proposal (``fglocal plan --propose``): the agent in its local frame, or the reference in the world frame."""

    AGENT = "agent"
    REFERENCE = "reference"
