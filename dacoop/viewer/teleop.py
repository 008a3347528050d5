"""Teleop: a user steers one agent (a pursuer or the evader) by clicked targets and keys.

`Teleop` is the state of the agent taken over, owned by the simulation thread: a heading it
drives along, an optional target point it steers to (set by a click; it stops on arrival),
and whether it moves. Its `override(env)` is the heading vector for `env.step(...,
overrides={agent: vector})`; a zero vector stands still. Turning replaces a target by the
turned heading. `click_point` turns a browser click (a ray) into the point on the floor.

    >>> t = Teleop(agent=0, heading=np.array([0.0, 1.0]))
    >>> t.turn(+1)  # TURN_STEP_RAD to the left
    >>> t.heading.round(3).tolist()
    [-0.259, 0.966]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dacoop.sim.geometry import norm, normalize

TURN_STEP_RAD = math.radians(15.0)
"""One key press (or one key auto-repeat) turns the agent this much."""
ARRIVAL_M = 0.05
"""An agent this close to its target has arrived and stops."""
HOTKEYS = {"left": "J", "right": "L", "stop_go": "K"}
"""Not W/A/S/D/Q/E or the arrows: the browser's camera controls own those."""


def click_point(origin, direction) -> np.ndarray | None:
    """Where a click ray meets the floor z = 0, or None if it runs parallel or away."""
    origin, direction = np.asarray(origin, dtype=float), np.asarray(direction, dtype=float)
    if abs(direction[2]) < 1e-9:
        return None
    t = -origin[2] / direction[2]
    if t < 0.0:
        return None
    return (origin + t * direction)[:2]


@dataclass
class Teleop:
    """The agent a user drives: "evader" or a pursuer index."""

    agent: int | str
    heading: np.ndarray
    target: np.ndarray | None = None
    moving: bool = True

    def steer_to(self, point: np.ndarray) -> None:
        self.target = np.asarray(point, dtype=float).reshape(2)
        self.moving = True

    def turn(self, sense: int) -> None:
        """Turn left (+1) or right (-1) by TURN_STEP_RAD; the target is dropped."""
        c, s = math.cos(sense * TURN_STEP_RAD), math.sin(sense * TURN_STEP_RAD)
        x, y = self.heading
        self.heading = np.array([c * x - s * y, s * x + c * y])
        self.target = None

    def toggle(self) -> None:
        self.moving = not self.moving

    def override(self, position: np.ndarray) -> np.ndarray:
        """Heading vector for this step from the agent's position; zero to stand still."""
        if self.target is not None:
            to_target = self.target - position
            if norm(to_target) <= ARRIVAL_M:
                self.target, self.moving = None, False
            else:
                self.heading = normalize(to_target)
        return self.heading if self.moving else np.zeros(2)
