"""What one step would do, for the layers that look ahead of the policy (the shield, the endgame
planner): ``PursuitEnv.lookahead()`` returns it, and ``PursuitEnv.obstacle_clearance`` is a
``Clearance``. Plain data, numpy only, so those layers load without the simulator."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np


class Lookahead(NamedTuple):
    """What one step would do: the state a shield needs (``PursuitEnv.lookahead``). Points are
    complex x + iy in metres."""

    positions: np.ndarray
    """(N,) the pursuers now."""
    headings: np.ndarray
    """(A, N) the unit heading that action a would give pursuer i."""
    active: np.ndarray
    """(N,) bool: still hunting (a captured pursuer stays where it is)."""
    step_m: float
    """How far a hunting pursuer moves in one step."""
    evader: complex
    capture_distance_m: float
    robot_radius_m: float


Clearance = Callable[[np.ndarray], np.ndarray]
"""Surface clearance (m) from complex points (M,) to the nearest wall or obstacle."""
