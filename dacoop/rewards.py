"""A pursuer's per-step reward (spec section 5) as named terms summed in one place.

Reward code only reads the state before and after a step; it never moves a robot (the
environment applies the training rule that sends a colliding pursuer back to its spawn).
"""

from __future__ import annotations

import functools

import numpy as np

from dacoop.geometry import dot
from dacoop.params import RewardParams

TERMS = ("capture", "turn", "obstacle", "teammate", "potential", "approach")


@functools.lru_cache(maxsize=8)
def _potential_table(levels: tuple[tuple[float, float], ...]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([limit for limit, _ in levels]), np.array([value for _, value in levels] + [0.0])


def potential(distance_m: np.ndarray, params: RewardParams) -> np.ndarray:
    """Phi of the distance to the evader: 15 below 0.4 m, 10 below 0.6 m, 5 below 0.8 m, else 0."""
    limits, values = _potential_table(params.potential_levels)
    return values[limits.searchsorted(distance_m, side="right")]


def collisions(
    obstacle_distance_m: np.ndarray,
    obstacle_contact: np.ndarray,
    teammate_distance_m: np.ndarray,
    teammate_contact: np.ndarray,
    params: RewardParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Which pursuers hit an obstacle and which hit a teammate, (N,) bool each.

    A contact seen by the physics or a centre distance below the threshold is a collision:
    solid bodies keep the distance near the threshold, so the contact is what usually fires.
    obstacle_distance_m: centre distance to the nearest real obstacle point (virtual ones excluded);
    teammate_distance_m: centre distance to the nearest other pursuer (inf when alone).
    """
    hit_obstacle = obstacle_contact | (obstacle_distance_m < params.collision_distance_m)
    hit_teammate = teammate_contact | (teammate_distance_m < params.teammate_collision_distance_m)
    return hit_obstacle, hit_teammate


def reward_terms(
    captured: np.ndarray,
    old_headings: np.ndarray,
    new_headings: np.ndarray,
    obstacle_distance_m: np.ndarray,
    hit_obstacle: np.ndarray,
    hit_teammate: np.ndarray,
    old_evader_distance_m: np.ndarray,
    new_evader_distance_m: np.ndarray,
    params: RewardParams,
    approach_gain_per_m: float = 0.0,
) -> dict[str, np.ndarray]:
    """Each term of the reward for N pursuers, as (N,) arrays keyed by TERMS.

    captured: the pursuer captured this step (it then gets the capture reward only).
    obstacle_distance_m: centre distance to the nearest real obstacle point, for the near band.
    hit_obstacle, hit_teammate: from ``collisions``.
    approach_gain_per_m: the D3QN baseline's reward per metre of approach (0 for DACOOP).
    """
    free = ~captured
    turned = dot(old_headings, new_headings) < np.cos(params.turn_threshold_rad)
    near_obstacle = ~hit_obstacle & (obstacle_distance_m < params.near_obstacle_distance_m)
    shaping = params.gamma * potential(new_evader_distance_m, params) - potential(old_evader_distance_m, params)
    return {
        "capture": captured * params.capture,
        "turn": (free & turned) * params.turn_penalty,
        "obstacle": (free & hit_obstacle) * params.collision + (free & near_obstacle) * params.near_obstacle,
        "teammate": (free & hit_teammate) * params.collision,
        "potential": free * shaping,
        "approach": free * (approach_gain_per_m * (old_evader_distance_m - new_evader_distance_m)),
    }


def total(terms: dict[str, np.ndarray]) -> np.ndarray:
    """The reward: the sum of its terms."""
    return sum(terms.values())
