"""The evader's escape policy (spec section 6): a modified Janosov et al. (2017) escape.

Owns the evader's state record and its step function. Each step:

1. panic ``p = (e^(1 - d_min / 2) - 1) / (e - 1)`` from the nearest pursuer (0 beyond 2 m);
2. escape vector: zigzag while calm and clear of obstacles, otherwise flee (the normalised mean
   of ``(x_e - x_p) / |x_e - x_p|^2`` over the pursuers within 2 m);
3. obstacle repulsion with the pursuers' law (``forces.repulsion_gain``, eta 0.01), averaged
   over the obstacle points given (the release's 10 nearest samples); with
   ``EvaderParams.freeze_m`` set, the evader stops for good once that close to one;
4. wall following when the repulsion opposes the escape, with a side switch near a pursuer;
5. slipping between the two closest pursuers when both are within 0.5 m and slow to react.

What the caller does: it finds the evader's nearest obstacle sample points (the release's 10,
dacoop.sim.obstacle_points; spec section 1, "Obstacle points"), and it stops
calling ``evader_step`` (or ignores its velocity) once any pursuer has captured the evader: the
evader then stands still. The release's extra freeze within 0.03 m of an obstacle point (a guard
for walls without thickness) and its obstacle law without the floor are off by default
(``EvaderParams.freeze_m``, ``EvaderParams.floored_law``): with solid walls the evader's centre
stays at least a radius away from them.

Choices the spec leaves open (no reference case exercises them):

- Flee with no pursuer in range (only the obstacle clearance forced it) keeps the current
  heading; so does a flee sum that cancels exactly.
- Zigzag is interrupted by any other mode; the next zigzag step draws a fresh direction relative
  to the heading at that time.
- A slip that stops (timing test fails or the evader gets within 0.1 m of an obstacle) is not
  restarted on the same step; the next examined step may start a new one.

Findings from the authors' test vectors: the wall-following push "below 0.05 m from an obstacle"
is measured on the centre distance (on the surface distance, 6 of the 300 cases disagree), so
with solid walls it never fires; the carried slip direction is the one the slip started with
(not updated while the slip continues, kept when it stops).

Vectors are handled as Python floats: for one robot and a handful of pursuers this is several
times faster than numpy.

Example, two pursuers behind the evader, far from walls::

    >>> import numpy as np
    >>> from dacoop.sim.params import EvaderParams
    >>> v, state, decision = evader_step(
    ...     np.array([1.8, 2.5]), EvaderState.initial(), np.array([[1.5, 2.0], [2.1, 2.0]]),
    ...     [(0.0, 2.5)], EvaderParams(), np.random.default_rng(0))
    >>> decision.mode, v.round(3).tolist()
    ('flee', [0.0, 0.4])
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from dacoop.sim.forces import repulsion_gain
from dacoop.sim.params import EvaderParams

Vec = tuple[float, float]

MODES = ("zigzag", "flee", "wall-follow", "slip", "frozen")


class EvaderState(NamedTuple):
    """What the evader carries from one step to the next; vectors are (x, y) float tuples.

    (Named tuples rather than dataclasses, here and in EvaderDecision: two are made every
    step, and a frozen dataclass costs five times as much to build.)"""

    heading: Vec
    """Unit vector of the last commanded direction."""
    zigzag_direction: Vec
    zigzag_steps_left: int
    """Steps the zigzag direction is still held for after the current one."""
    slipping: bool
    slip_direction: Vec
    """The direction the current (or last) slip started with; (0, 0) before any slip."""
    frozen: bool = False
    """Stopped for good within EvaderParams.freeze_m of an obstacle point."""

    @classmethod
    def initial(cls, heading: Vec = (0.0, 1.0)) -> EvaderState:
        hx, hy = float(heading[0]), float(heading[1])
        length = math.hypot(hx, hy)
        if not length > 0.0:
            raise ValueError(f"EvaderState.initial: heading must be a non-zero vector, got {heading}")
        unit = (hx / length, hy / length)
        return cls(heading=unit, zigzag_direction=unit, zigzag_steps_left=0, slipping=False,
                   slip_direction=(0.0, 0.0))


class EvaderDecision(NamedTuple):
    """Why the evader moved as it did, for metrics and the viewer."""

    mode: str
    """One of MODES: what set the direction (frozen over slip over wall-follow over zigzag / flee)."""
    panic: float
    force: Vec
    """The vector followed before normalising: F_esc + F_r,e, the wall-following normal (plus
    F_r,e when pushed), or the slip direction."""
    wall_following: bool
    slipping: bool


def _unit(x: float, y: float, fallback: Vec) -> Vec:
    length = math.hypot(x, y)
    return (x / length, y / length) if length > 0.0 else fallback


def panic(nearest_pursuer_m: float, params: EvaderParams) -> float:
    """Panic in [0, 1]: 1 with a pursuer at the evader, 0 from the sensitivity range on."""
    if nearest_pursuer_m > params.sensitivity_range_m:
        return 0.0
    return math.expm1(1.0 - nearest_pursuer_m / params.sensitivity_range_m) / math.expm1(1.0)


def _zigzag(state: EvaderState, params: EvaderParams, rng: np.random.Generator) -> tuple[Vec, int]:
    """(direction, steps left after this one): hold the drawn direction, or draw a new one."""
    if state.zigzag_steps_left > 0:
        return state.zigzag_direction, state.zigzag_steps_left - 1
    # Uniform among the directions within 90 degrees of the heading.
    angle = math.atan2(state.heading[1], state.heading[0]) + rng.uniform(-0.5 * math.pi, 0.5 * math.pi)
    hold = int(rng.integers(params.zigzag_min_steps, params.zigzag_max_steps + 1))
    return (math.cos(angle), math.sin(angle)), hold - 1


def _slip_test(to_a: Vec, to_b: Vec, params: EvaderParams) -> tuple[Vec, bool]:
    """(e, timing test) for the two closest pursuers, given the vectors to them.

    e is the unit vector of their sum; the test holds when the evader reaches the projection of
    each pursuer on e sooner than that pursuer can. Pursuers exactly opposite (a zero sum) leave
    no gap to run through: the test fails.
    """
    e = _unit(to_a[0] + to_b[0], to_a[1] + to_b[1], (0.0, 0.0))
    if e == (0.0, 0.0):
        return e, False
    for rx, ry in (to_a, to_b):
        along = rx * e[0] + ry * e[1]
        evader_time_s = abs(along) / params.speed_mps
        to_line_m = math.hypot(along * e[0] - rx, along * e[1] - ry)
        if not evader_time_s < (to_line_m - params.slip_margin_m) / params.pursuer_speed_mps:
            return e, False
    return e, True


def evader_step(
    position: np.ndarray,
    state: EvaderState,
    pursuers: np.ndarray,
    obstacle_points: Sequence[Sequence[float]],
    params: EvaderParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, EvaderState, EvaderDecision]:
    """One decision of the evader at position (2,) against pursuers (N, 2).

    obstacle_points (K, 2), K >= 1: the obstacle sample points nearest the evader, in any
    order (the release's 10 nearest; spec section 6, step 3). The repulsion is the mean of
    their K repulsion vectors, and the obstacle distance o_min is that of the nearest. A
    caller may pass the nearest point alone when it lies beyond the influence range: the
    mean is zero either way. rng is used only for zigzag draws. Returns the velocity (2,)
    in m/s (magnitude params.speed_mps, or zero once frozen), the new state and the decision.
    """
    ex, ey = float(position[0]), float(position[1])
    pursuer_rows = np.asarray(pursuers, dtype=float)
    if pursuer_rows.ndim != 2 or pursuer_rows.shape[1] != 2 or len(pursuer_rows) == 0:
        raise ValueError(f"evader_step: pursuers must have shape (N, 2) with N >= 1, got {np.shape(pursuers)}")
    to_pursuers = [(px - ex, py - ey) for px, py in pursuer_rows.tolist()]
    distances = [math.hypot(rx, ry) for rx, ry in to_pursuers]
    nearest_m = min(distances)
    p = panic(nearest_m, params)

    # 3. (computed first: o_min decides step 2) Obstacle repulsion, the pursuers' law with the
    # evader's constants, averaged over the points.
    rep_x = rep_y = 0.0
    obstacle_m = math.inf
    floored = params.floored_law
    for ox, oy in obstacle_points:
        away_x, away_y = ex - ox, ey - oy
        d = math.hypot(away_x, away_y)
        obstacle_m = min(obstacle_m, d)
        gain = repulsion_gain(d, params.eta, params.influence_m, params.robot_radius_m, floored)
        rep_x += gain * away_x
        rep_y += gain * away_y
    if obstacle_m == math.inf:
        raise ValueError("evader_step: give at least one obstacle point")
    if state.frozen or obstacle_m < params.freeze_m:
        # Before any zigzag draw: a frozen evader leaves the random stream as it is.
        return np.zeros(2), state._replace(frozen=True), EvaderDecision("frozen", p, (0.0, 0.0), False, False)
    rep_x /= len(obstacle_points)
    rep_y /= len(obstacle_points)

    # 2. Escape vector (unit).
    zigzag_direction, zigzag_left = state.zigzag_direction, 0
    if p < params.panic_threshold and obstacle_m > params.zigzag_clearance_m:
        mode = "zigzag"
        zigzag_direction, zigzag_left = _zigzag(state, params, rng)
        esc = zigzag_direction
    else:
        mode = "flee"
        fx = fy = 0.0
        for (rx, ry), d in zip(to_pursuers, distances):
            if 0.0 < d <= params.sensitivity_range_m:
                fx -= rx / (d * d)
                fy -= ry / (d * d)
        esc = _unit(fx, fy, state.heading)

    # 4. Wall following when the repulsion outweighs the escape along it.
    esc_dot_rep = esc[0] * rep_x + esc[1] * rep_y
    wall_following = esc[0] * esc[0] + esc[1] * esc[1] + esc_dot_rep < 0.0
    if wall_following:
        mode = "wall-follow"
        n = (-rep_y, rep_x)  # n1 = R90 F_r,e
        if n[0] * state.heading[0] + n[1] * state.heading[1] < 0.0:
            n = (rep_y, -rep_x)
        # With a pursuer close, take the other side if it leads along the escape enough:
        # 1.5 (F_esc . other) > F_esc . (-F_r,e).
        other = (-n[0], -n[1])
        if (
            nearest_m < params.switch_distance_m
            and params.switch_gain * (esc[0] * other[0] + esc[1] * other[1]) > -esc_dot_rep
        ):
            n = other
        if obstacle_m < params.wall_push_distance_m:
            n = (n[0] + rep_x, n[1] + rep_y)
        force = n
    else:
        force = (esc[0] + rep_x, esc[1] + rep_y)

    # 5. Slip, examined only while two pursuers are within the slip range; the state is kept otherwise.
    slipping, slip_direction = state.slipping, state.slip_direction
    if sum(d < params.slip_range_m for d in distances) >= 2:
        a, b = sorted(range(len(distances)), key=distances.__getitem__)[:2]
        e, in_time = _slip_test(to_pursuers[a], to_pursuers[b], params)
        if slipping:
            slipping = in_time and obstacle_m > params.slip_keep_clearance_m
            if slipping:
                # Along e or -e, whichever keeps the sense the slip started with.
                if e[0] * slip_direction[0] + e[1] * slip_direction[1] < 0.0:
                    e = (-e[0], -e[1])
                mode, force = "slip", e
        elif in_time and obstacle_m < params.slip_obstacle_distance_m and rep_x * e[0] + rep_y * e[1] >= 0.0:
            # Near a wall, and the gap (along e) does not lead into it (F_r,e . e >= 0).
            slipping, slip_direction = True, e
            mode, force = "slip", e

    heading = _unit(force[0], force[1], state.heading)
    velocity = np.array([heading[0] * params.speed_mps, heading[1] * params.speed_mps])
    new_state = EvaderState(heading, zigzag_direction, zigzag_left, slipping, slip_direction)
    return velocity, new_state, EvaderDecision(mode, p, force, wall_following, slipping)
