"""A pursuer's per-step reward (spec section 5) as named terms summed in one place.

Reward code only reads the state before and after a step; it never moves a robot (the
environment applies the training rule that sends a colliding pursuer back to its spawn).

The law is written for one pursuer on plain floats (``_score``) and applied to each row:
for a handful of pursuers that costs a third of the same rules as a dozen numpy calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from dacoop.sim.params import RewardParams

TERMS = ("capture", "turn", "obstacle", "teammate", "potential", "approach")


def phi(distance_m: float, params: RewardParams) -> float:
    """Phi of one distance to the evader: 15 below 0.4 m, 10 below 0.6 m, 5 below 0.8 m, else 0."""
    for limit_m, value in params.potential_levels:
        if distance_m < limit_m:
            return value
    return 0.0


class StepReward(NamedTuple):
    """One step's rewards for N pursuers; arrays are (N,)."""

    terms: dict[str, np.ndarray]
    """Each term of TERMS by name; all zero for a pursuer that was done before the step."""
    total: np.ndarray
    """The reward: the sum of the terms."""
    hit_obstacle: np.ndarray
    """A wall or obstacle contact, or a centre distance to the nearest real obstacle point below 0.10 m."""
    hit_teammate: np.ndarray
    """A teammate contact, or a centre distance to the nearest other pursuer below 0.2 m."""
    collided: np.ndarray
    """Hit something while still hunting: active, not capturing in this step, and a hit."""


_IDLE = (0.0,) * len(TERMS) + (0.0, False, False, False)


def _score(capturing, old_heading, new_heading, obstacle_m, obstacle_contact, mate_m, mate_contact, old_m, new_m,
           params: RewardParams, approach_gain_per_m: float) -> tuple:
    """(terms..., total, hit_obstacle, hit_teammate, collided) of one active pursuer."""
    p = params
    # Solid bodies keep distances near the thresholds, so the contact is what usually fires.
    hit_obstacle = obstacle_contact or obstacle_m < p.collision_distance_m
    hit_teammate = mate_contact or mate_m < p.teammate_collision_distance_m
    if capturing:
        return (p.capture, 0.0, 0.0, 0.0, 0.0, 0.0, p.capture, hit_obstacle, hit_teammate, False)
    (ox, oy), (nx, ny) = old_heading, new_heading
    turn = p.turn_penalty if ox * nx + oy * ny < math.cos(p.turn_threshold_rad) else 0.0
    obstacle = p.collision if hit_obstacle else (p.near_obstacle if obstacle_m < p.near_obstacle_distance_m else 0.0)
    teammate = p.collision if hit_teammate else 0.0
    shaping = p.gamma * phi(new_m, p) - phi(old_m, p)
    approach = approach_gain_per_m * (old_m - new_m)
    total = turn + obstacle + teammate + shaping + approach
    return (0.0, turn, obstacle, teammate, shaping, approach, total, hit_obstacle, hit_teammate,
            hit_obstacle or hit_teammate)


def step_reward(
    active: Sequence,
    captured: Sequence,
    old_headings: Sequence,
    new_headings: Sequence,
    obstacle_distance_m: Sequence,
    obstacle_contact: Sequence,
    teammate_distance_m: Sequence,
    teammate_contact: Sequence,
    old_evader_distance_m: Sequence,
    new_evader_distance_m: Sequence,
    params: RewardParams,
    approach_gain_per_m: float = 0.0,
) -> StepReward:
    """The rewards of N pursuers for one step, from the state before and after it.

    Each argument holds one value per pursuer (headings one (x, y) pair each): arrays, or the
    plain lists the environment passes (which it does not convert, for speed).

    active: the pursuer had not captured before the step (a done pursuer gets nothing).
    captured: it captured in this step (it then gets the capture reward only).
    obstacle_distance_m: centre distance to the nearest real obstacle point (virtual ones excluded);
    teammate_distance_m: to the nearest other pursuer (inf when alone); the contacts are the physics'.
    approach_gain_per_m: the D3QN baseline's reward per metre of approach (0 for DACOOP).
    """
    rows = [
        _score(*row, params, approach_gain_per_m) if on else _IDLE
        for on, *row in zip(
            active, captured, old_headings, new_headings, obstacle_distance_m, obstacle_contact,
            teammate_distance_m, teammate_contact, old_evader_distance_m, new_evader_distance_m,
        )
    ]
    columns = np.array(rows, dtype=float).reshape(len(rows), len(TERMS) + 4).T
    k = len(TERMS)
    flags = columns[k + 1:] > 0.0
    return StepReward(dict(zip(TERMS, columns[:k])), columns[k], flags[0], flags[1], flags[2])
