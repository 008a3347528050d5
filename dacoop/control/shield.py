"""A one-step safety shield for learned pursuers: the best safe action instead of the greedy one.

Not part of DACOOP (the spec has no such layer; ``--shield`` turns it on, off by default). The
learned policies fail mostly by collisions, and a collision is visible one step ahead: each
action maps to a known heading (the potential field's, or the D3QN baseline's turn), and a
pursuer moves 0.03 m a step. So each step, for every pursuer still hunting:

1. it predicts where each action would take the pursuer in one step, and where each teammate
   goes (below; a captured one stays where it is);
2. an action is *safe* when that position keeps more than ``margin_m`` of clearance from every
   wall and obstacle and from every teammate, or when it is within the capture distance of the
   evader (a capture counts before a contact, spec section 5);
3. the greedy action stands when it is safe; otherwise the pursuer takes its safe action of
   highest Q; when no action is safe, the heading of ``fan`` evenly spread directions that is
   safe and nearest the greedy heading replaces the field's (a *correction*), and when none of
   those is safe either, the one with the most clearance.

The pursuers are taken in index order, and each is checked against where the ones before it
will go (their actions after the shield) and the ones after it would go with their greedy
actions. So of two pursuers about to meet, the first swerves and the second, seeing that,
keeps its way, where both would swerve had each been checked against the other's greedy
move. In training (``dacoop train --shield``) the exploring actions take the greedy ones'
place, and the replay stores the actions taken.

    result = shield_actions(q_values, env.lookahead(), env.obstacle_clearance)
    env.step(result.actions, corrections=result.corrections)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dacoop.sim.lookahead import Clearance, Lookahead


@dataclass(frozen=True)
class ShieldParams:
    margin_m: float = 0.01
    """Clearance a predicted position must keep (surface to surface), metres."""
    fan: int = 72
    """Directions tried when no action is safe (every 5 degrees)."""

    def __post_init__(self):
        if not self.margin_m >= 0.0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        if self.fan < 1:
            raise ValueError(f"fan must be at least 1, got {self.fan}")


class ShieldResult(NamedTuple):
    actions: np.ndarray
    """(N,) the actions to take."""
    corrections: dict[int, tuple[float, float]]
    """Headings that replace the field's, for pursuers with no safe action (``env.step(corrections=...)``)."""
    shielded: np.ndarray
    """(N,) bool: the pursuer did not take its greedy action."""


def _gaps(points: np.ndarray, i: int, mates: np.ndarray, look: Lookahead, clearance: Clearance) -> np.ndarray:
    """Clearance of pursuer i at each of points (any shape) from obstacles and the teammates at mates."""
    gap = clearance(points.ravel()).reshape(points.shape)
    for j, mate in enumerate(mates):
        if j != i:
            gap = np.minimum(gap, np.abs(points - mate) - 2.0 * look.robot_radius_m)
    return gap


def _safe(points: np.ndarray, gap: np.ndarray, look: Lookahead, params: ShieldParams) -> np.ndarray:
    return (gap > params.margin_m) | (np.abs(points - look.evader) <= look.capture_distance_m)


def shield_actions(q_values: np.ndarray, look: Lookahead, clearance: Clearance,
                   params: ShieldParams = ShieldParams(), nominal: np.ndarray | None = None,
                   wanted: Mapping[int, complex] | None = None) -> ShieldResult:
    """The actions (and corrections) of the rule in the module docstring, for Q-values (N, A).

    nominal: the actions the pursuers would take without the shield, in place of the greedy
    ones (training's exploring actions); they stand where they are safe.
    wanted: unit headings that a planner (dacoop.control.endgame) wants for some pursuers in place of
    their actions; such a pursuer takes the safe fan heading nearest its wanted one (a
    correction, and the wanted one itself when it is safe).
    """
    q = np.asarray(q_values, dtype=float)
    n = len(look.positions)
    columns = np.arange(n)
    greedy = q.argmax(axis=1) if nominal is None else np.asarray(nominal)
    moves = look.step_m * look.headings * look.active  # (A, N); a captured pursuer does not move
    targets = look.positions + moves
    mates = targets[greedy, columns]
    wanted = {} if wanted is None else wanted
    for i, heading in wanted.items():
        mates[i] = look.positions[i] + look.step_m * heading
    actions, shielded, corrections = greedy.copy(), np.zeros(n, dtype=bool), {}
    for i in np.flatnonzero(look.active):
        if i in wanted:
            shielded[i] = True
            corrections[int(i)], mates[i] = _fan_heading(i, wanted[i], mates, look, clearance, params)
            continue
        points = targets[:, i]
        safe = _safe(points, _gaps(points, i, mates, look, clearance), look, params)
        if safe[greedy[i]]:
            continue
        shielded[i] = True
        if safe.any():
            actions[i] = np.where(safe, q[i], -np.inf).argmax()
            mates[i] = targets[actions[i], i]
            continue
        corrections[int(i)], mates[i] = _fan_heading(i, look.headings[greedy[i], i], mates, look, clearance, params)
    return ShieldResult(actions, corrections, shielded)


def _fan_heading(i: int, heading: complex, mates: np.ndarray, look: Lookahead, clearance: Clearance,
                 params: ShieldParams) -> tuple[tuple[float, float], complex]:
    """Of the fan of headings starting at heading, the safe one nearest it (the one with
    the most clearance when none is safe), and where it takes pursuer i."""
    fan = heading * np.exp(2j * np.pi * np.arange(params.fan) / params.fan)
    points = look.positions[i] + look.step_m * fan
    gap = _gaps(points, i, mates, look, clearance)
    ok = _safe(points, gap, look, params)
    # Nearest the heading: the largest cosine to it.
    best = np.where(ok, fan.real * heading.real + fan.imag * heading.imag, -np.inf).argmax() if ok.any() else gap.argmax()
    return (float(fan[best].real), float(fan[best].imag)), points[best]


def shielded_step(env, q_values: np.ndarray, params: ShieldParams, nominal: np.ndarray | None = None,
                  wanted: Mapping[int, complex] | None = None, overrides: Mapping | None = None,
                  look: Lookahead | None = None):
    """One ``env.step`` with the shield's actions and corrections: what training and
    ``PolicyController`` both do (look: the step's lookahead, if the caller has it already).
    Returns the ShieldResult and what env.step returned."""
    result = shield_actions(q_values, env.lookahead() if look is None else look, env.obstacle_clearance, params,
                            nominal, wanted)
    return result, env.step(result.actions, overrides, result.corrections)

