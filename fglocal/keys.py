"""The one place where fglocal names gtsam keys (DESIGN.md: keys come from ``gtsam.symbol``)."""

from __future__ import annotations

import gtsam

#: Symbol character of the GPS-denied agents' ``world_T_local`` poses.
POSE_SYMBOL = "x"


def pose_key(agent_index: int) -> int:
    """Key of agent ``agent_index``'s ``world_T_local`` pose: ``gtsam.symbol('x', i)``."""
    return gtsam.symbol(POSE_SYMBOL, agent_index)

#: Symbol character of the agents' range biases (1-vectors [m], ``--estimate-bias``).
BIAS_SYMBOL = "b"


def bias_key(agent_index: int) -> int:
    """Key of agent ``agent_index``'s range bias: ``gtsam.symbol('b', i)``."""
    return gtsam.symbol(BIAS_SYMBOL, agent_index)
