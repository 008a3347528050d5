"""The reference system's constants (spec sections 1-6), as typed, frozen data.

Every number of the spec lives here once; the laws take what they need as arguments, so a
study that changes a speed or a range builds its own instance instead of editing code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Action table of DACOOP (spec section 3): a -> (ETAS[a // 8], LAMBDAS[a % 8]).
ETAS = (0.0, 0.15, 0.3)
LAMBDAS = (0.03, 0.10, 0.25, 0.50, 0.75, 1.0, 2.0, 3.0)
N_ACTIONS = len(ETAS) * len(LAMBDAS)


ACTION_TABLE = tuple((eta, lam) for eta in ETAS for lam in LAMBDAS)
"""(eta, lambda) of each action index."""
_ETA_OF_ACTION, _LAMBDA_OF_ACTION = np.array(ACTION_TABLE).T


SIDES = ("rule", "left", "right")
"""The wall-following side of a "dacoop-side" action a, SIDES[a // N_ACTIONS]: the rule's
(spec section 2), or the tangent that keeps the obstacle on the pursuer's left (R90 F_r) or
on its right (-R90 F_r)."""
SIDE_SIGNS = (0, 1, -1)
"""The sign of R90 F_r each side takes (0: the rule decides)."""


def action_count(action_space: str) -> int:
    """How many actions the action space has: 24, or 72 for "dacoop-side" (24 pairs x 3 sides)."""
    return len(SIDES) * N_ACTIONS if action_space == "dacoop-side" else N_ACTIONS


def check_actions(listed: list[int], count: int = N_ACTIONS) -> None:
    """ValueError unless every action index is in 0..count - 1."""
    # (min and max of a short list: cheaper than numpy's)
    if listed and (min(listed) < 0 or max(listed) >= count):
        raise ValueError(f"actions must be in 0..{count - 1}, got {listed}")


def action_parameters(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eta, lambda) arrays for DACOOP action indices 0..23."""
    actions = np.asarray(actions, dtype=np.int64)
    check_actions(actions.ravel().tolist())
    return _ETA_OF_ACTION[actions], _LAMBDA_OF_ACTION[actions]


def heading_table(n: int = N_ACTIONS) -> np.ndarray:
    """(n, 2) unit vectors evenly spread from +x, counter-clockwise: the D3QN baseline's turns
    (in a pursuer's own frame, +x its current heading)."""
    angles = 2.0 * math.pi * np.arange(n) / n
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


ACTION_SPACES = ("dacoop", "heading", "dacoop-side")
"""What an action index means: "dacoop", an (eta, lambda) pair of ACTION_TABLE; "heading", one of
the D3QN baseline's turns (heading_table); "dacoop-side" (issue 28), the pair ACTION_TABLE[a % 24]
and the wall-following side SIDES[a // 24]."""
ROBOT_RADIUS_M = 0.1
"""Pursuers and evader alike (spec section 1); every law that subtracts a radius uses this."""
PURSUER_SPEED_MPS = 0.3
EVADER_SPEED_MPS = 0.4
SENSING_RANGE_M = 2.0
"""The pursuers' range for teammates and the evader's sensitivity range (spec sections 1, 6)."""
INFLUENCE_M = 0.8
"""rho0 of the obstacle law, for pursuers and evader (spec sections 2, 6)."""


@dataclass(frozen=True)
class WorldParams:
    """Time, bodies and sensing (spec section 1)."""

    dt_s: float = 0.1
    max_steps: int = 1000
    robot_radius_m: float = ROBOT_RADIUS_M
    pursuer_speed_mps: float = PURSUER_SPEED_MPS
    capture_distance_m: float = 0.2
    """Centre-to-centre capture distance before any pursuer has captured."""
    capture_distance_after_first_m: float = 0.3
    """Capture distance for the others once one pursuer has captured."""
    sensing_range_m: float = SENSING_RANGE_M
    """Range within which a pursuer sees its teammates (the evader is always seen)."""
    observation_scale_m: float = 5.0
    """Lengths in observations are divided by this."""


@dataclass(frozen=True)
class ApfParams:
    """Pursuer potential field and wall following (spec section 2)."""

    influence_m: float = INFLUENCE_M
    """rho0: obstacles farther than this (centre distance) exert no force."""
    robot_radius_m: float = ROBOT_RADIUS_M
    """Subtracted from the centre distance to get the surface distance s."""
    teammate_gain: float = 0.5
    """The constant attraction term of F_in."""
    teammate_offset_m: float = 0.2
    """Subtracted from d_ij in the repulsive part of F_in."""
    sensing_range_m: float = SENSING_RANGE_M
    wall_follow_threshold: float = 1.0
    """B: below this |F_in| wall following keeps the heading's side, else follows F_in."""


@dataclass(frozen=True)
class EvaderParams:
    """The escape policy (spec section 6)."""

    speed_mps: float = EVADER_SPEED_MPS
    sensitivity_range_m: float = SENSING_RANGE_M
    panic_threshold: float = 0.2
    zigzag_clearance_m: float = 0.3
    zigzag_min_steps: int = 10
    zigzag_max_steps: int = 14
    eta: float = 0.01
    influence_m: float = INFLUENCE_M
    robot_radius_m: float = ROBOT_RADIUS_M
    switch_distance_m: float = 0.4
    """Wall following may switch side when the nearest pursuer is this close."""
    switch_gain: float = 1.5
    wall_push_distance_m: float = 0.05
    """Below this from an obstacle, wall following adds the repulsion back."""
    slip_range_m: float = 0.5
    slip_obstacle_distance_m: float = 0.3
    slip_keep_clearance_m: float = 0.1
    slip_margin_m: float = 0.2
    """Subtracted from the pursuers' distance in the slip timing test."""
    pursuer_speed_mps: float = PURSUER_SPEED_MPS
    floored_law: bool = True
    """The obstacle law with its floor on the surface gap (``forces.repulsion_gain``). False: the
    law as the authors' release computes it, which changes sign and pulls the evader in once its
    centre is within a robot radius of an obstacle point (for comparisons:
    scripts/release_rules.py)."""
    freeze_m: float = 0.0
    """The evader stops for the rest of the episode once its centre is this close to an obstacle
    point (the release: 0.03 m, a guard for its walls without thickness); 0: never. With solid
    walls a centre stays a radius away, so the default loses nothing."""

    def __post_init__(self):
        if not 0.0 <= self.freeze_m < math.inf:
            raise ValueError(f"EvaderParams.freeze_m must be a distance >= 0 m, got {self.freeze_m!r}")


@dataclass(frozen=True)
class CollisionRules:
    """How a pursuer's collision (spec section 5) counts. The defaults are the spec's; the
    variants are for comparisons with the authors' release and paper (scripts/release_rules.py)."""

    episode_goes_on: bool = False
    """A collision ends no episode, even in mode "eval": the pursuers that collided stand still
    for the next step (and again while they still collide), and the episode goes on to a success
    or the time-out, as the release's evaluation script (Codes/validation_batch.py) counts it."""
    captured_passable: bool = False
    """A pursuer that has captured is no teammate to collide with in the distance test (it stays
    an obstacle point for the others): one reading of the paper's runs with 4 to 6 pursuers, for
    which the release has no code. Solid robots (the default backend) still touch it, and those
    contacts still count."""


@dataclass(frozen=True)
class RewardParams:
    """Per-step reward terms of a pursuer (spec section 5)."""

    capture: float = 20.0
    turn_penalty: float = -5.0
    turn_threshold_rad: float = math.pi / 4
    collision: float = -20.0
    collision_distance_m: float = 0.10
    near_obstacle: float = -2.0
    near_obstacle_distance_m: float = 0.15
    teammate_collision_distance_m: float = 0.2
    gamma: float = 0.99
    potential_levels: tuple[tuple[float, float], ...] = ((0.4, 15.0), (0.6, 10.0), (0.8, 5.0))
    """(distance below which, Phi) from the nearest band out; Phi is 0 beyond the last."""
    approach_gain_per_m: float = 5.0
    """The D3QN baseline's extra reward per metre of approach (0 for DACOOP)."""
