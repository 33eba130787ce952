"""The one place where fglocal names gtsam keys (DESIGN.md: keys come from ``gtsam.symbol``)."""

from __future__ import annotations

import gtsam

#: Symbol character of the GPS-denied agents' ``world_T_local`` poses.
POSE_SYMBOL = "x"


def pose_key(agent_index: int) -> int:
    """Key of agent ``agent_index``'s ``world_T_local`` pose: ``gtsam.symbol('x', i)``."""
    return gtsam.symbol(POSE_SYMBOL, agent_index)
