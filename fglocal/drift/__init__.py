"""INS drift: an agent's trajectory as a chain of waypoint variables (``--ins-drift [SPEC]``).

:mod:`fglocal.core.drift_spec` holds the settings and their parser (pure data, which the
pipeline's parameters hold), :mod:`fglocal.drift.factors` the between-factors of the chain,
:mod:`fglocal.drift.chain` the solve (seeded by the rigid pipeline, grown window by window);
:func:`fglocal.localize.solve_agent` hands an agent here when its parameters carry a drift spec.
The pipeline never imports this package.
"""

from fglocal.core.drift_spec import DriftSpec

__all__ = ["DriftSpec"]
