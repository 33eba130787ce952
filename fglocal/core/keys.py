"""The one place where fglocal names gtsam keys (docs/design.md: keys come from ``gtsam.symbol``)."""

from __future__ import annotations

import gtsam

#: Symbol character of the GPS-denied agents' ``world_T_local`` poses ("T": not gtsam's usual robot-pose
#: "x", so fglocal's own keys do not collide with a caller's ``x0, x1, ...`` when graphs are merged).
POSE_SYMBOL = "T"


def pose_key(agent_index: int) -> int:
    """Key of agent ``agent_index``'s ``world_T_local`` pose: ``gtsam.symbol('T', i)``."""
    return gtsam.symbol(POSE_SYMBOL, agent_index)

#: Symbol character of reference (GPS) positions modelled as Point3 variables (GPS-noise option).
REFERENCE_POINT_SYMBOL = "r"
#: Symbol character of agents' INS points modelled as Point3 variables (INS-noise option).
LOCAL_POINT_SYMBOL = "l"


def reference_point_key(index: int) -> int:
    """Key of the ``index``-th distinct reference position variable: ``gtsam.symbol('r', i)``."""
    return gtsam.symbol(REFERENCE_POINT_SYMBOL, index)


def local_point_key(index: int) -> int:
    """Key of the ``index``-th distinct INS point variable (over all agents): ``gtsam.symbol('l', i)``."""
    return gtsam.symbol(LOCAL_POINT_SYMBOL, index)


#: Symbol character of the agents' range biases (1-vectors [m], ``--estimate-bias``).
BIAS_SYMBOL = "b"


def bias_key(agent_index: int) -> int:
    """Key of agent ``agent_index``'s range bias: ``gtsam.symbol('b', i)``."""
    return gtsam.symbol(BIAS_SYMBOL, agent_index)


#: Symbol character of the agents' range scale errors (1-vectors [-], ``--estimate-scale``).
SCALE_SYMBOL = "k"


def scale_key(agent_index: int) -> int:
    """Key of agent ``agent_index``'s range scale error k (d = (1 + k) |p - x| + b): ``gtsam.symbol('k', i)``."""
    return gtsam.symbol(SCALE_SYMBOL, agent_index)


#: Symbol character of the waypoint variables of an INS drift chain (``--ins-drift``).
WAYPOINT_SYMBOL = "w"


def waypoint_key(index: int) -> int:
    """Key of the ``index``-th waypoint of an agent's drift chain: ``gtsam.symbol('w', i)``."""
    return gtsam.symbol(WAYPOINT_SYMBOL, index)
