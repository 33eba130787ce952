"""INS drift: an agent's trajectory as a chain of waypoint variables (``--ins-drift [SPEC]``).

:mod:`fglocal.drift.spec` holds the settings and their parser, :mod:`fglocal.drift.factors` the
between-factors of the chain, :mod:`fglocal.drift.chain` the solve (seeded by the rigid pipeline,
grown window by window). The chain modules are imported when used, so that the pipeline's
parameters can hold a :class:`DriftSpec` without importing gtsam graphs.
"""

from fglocal.drift.spec import DriftSpec

__all__ = ["DriftSpec"]
