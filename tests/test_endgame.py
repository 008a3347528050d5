"""The endgame planner: its laws on hand-made grids and rings, the plan in a hand-made room, and
what it does to real episodes."""

import math

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.control.controllers import ControllerSpec
from dacoop.control.endgame import (
    GRID_SLICE_CELLS,
    EndgameParams,
    EndgamePlanner,
    descent_heading,
    distance_field,
    ring_capacity,
    sample_field,
    spots_leaving_room,
)
from dacoop.control.evaluate import episode_seed
from dacoop.control.shield import ShieldParams, shield_actions
from dacoop.sim.lookahead import Lookahead

R = 0.1
ROOM_M = (2.0, 2.0)
WHOLE_FIELD = EndgameParams(sweeps_per_step=1000)
"""Enough sweeps that one call completes the room's field (about 35 are needed)."""


def room_clearance(points):
    """Surface clearance of a robot from the walls of an empty 2 m x 2 m room."""
    x, y = points.real, points.imag
    return np.minimum.reduce([x, 2.0 - x, y, 2.0 - y]) - R


def look(positions, active, evader, capture_m=0.3, headings=None):
    n = len(positions)
    headings = np.ones((1, n), dtype=complex) if headings is None else np.array(headings, dtype=complex)
    return Lookahead(np.array(positions, dtype=complex), headings, np.array(active), 0.03, evader, capture_m, R)


def test_the_distance_field_counts_straight_and_diagonal_steps():
    free = np.ones((2, 4), dtype=bool)
    goals = np.zeros((2, 4), dtype=bool)
    goals[0, 0] = True
    field = distance_field(free, goals, 0.1)
    # Along the row 0.1 m a cell; the row above adds one diagonal (0.1 sqrt 2) in place of a straight step.
    assert field[0] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert field[1] == pytest.approx([0.1, 0.1 * math.sqrt(2), 0.1 + 0.1 * math.sqrt(2), 0.2 + 0.1 * math.sqrt(2)])


def test_the_distance_field_goes_around_a_wall_and_not_through_it():
    # A wall in column 2 with a gap in the bottom row: from (row 0, col 4) to the goal at
    # (row 0, col 0) the way dips to the gap at (row 2, col 2) and back up, two diagonal steps
    # each way: 4 sqrt 2 cells.
    free = np.ones((3, 5), dtype=bool)
    free[:2, 2] = False
    goals = np.zeros((3, 5), dtype=bool)
    goals[0, 0] = True
    field = distance_field(free, goals, 1.0)
    assert field[0, 4] == pytest.approx(4 * math.sqrt(2))
    assert np.isinf(field[:2, 2]).all()


def test_cells_no_way_reaches_are_infinitely_far():
    free = np.ones((3, 3), dtype=bool)
    free[:, 1] = False
    goals = np.zeros((3, 3), dtype=bool)
    goals[1, 0] = True
    field = distance_field(free, goals, 0.5)
    assert np.isinf(field[:, 2]).all() and field[0, 0] == pytest.approx(0.5)


def test_ring_capacity_counts_robots_on_the_free_arcs():
    sixty = math.radians(60.0)
    assert ring_capacity(np.ones(360, dtype=bool), sixty) == 6
    # One free arc of 180 samples spans 179 degrees: robots at 0, 60 and 120 degrees.
    half = np.arange(360) < 180
    assert ring_capacity(half, sixty) == 3
    # Two arcs of 10 degrees each hold one robot each; a closed ring none.
    two = (np.arange(360) < 10) | ((np.arange(360) >= 180) & (np.arange(360) < 190))
    assert ring_capacity(two, sixty) == 2
    assert ring_capacity(np.zeros(360, dtype=bool), sixty) == 0


def test_a_capture_spot_must_leave_room_for_the_others():
    # Ring of radius 0.28 m; free from 0 to 60 degrees. A gap of 0.24 m is 2 asin(0.24 / 0.56)
    # = 50.75 degrees of ring, so with one pursuer to come a spot leaves room only within
    # 9.25 degrees of either end of the arc: 0-9 and 51-60 degrees.
    ring = 0.28 * np.exp(1j * np.radians(np.arange(360.0)))
    free = np.arange(360) <= 60
    allowed = spots_leaving_room(ring, free, others=1, gap_m=0.24)
    assert np.flatnonzero(allowed).tolist() == list(range(10)) + list(range(51, 61))
    assert spots_leaving_room(ring, free, others=0, gap_m=0.24).tolist() == free.tolist()
    assert not spots_leaving_room(ring, free, others=2, gap_m=0.24).any()


def test_descent_heads_down_the_field():
    x = (np.arange(50) + 0.5) * 0.02
    field = np.tile(x, (50, 1))  # grows with x: downhill is -x
    assert descent_heading(field, 0.02, 0.5 + 0.5j) == pytest.approx(-1.0 + 0.0j)
    assert descent_heading(np.full((50, 50), np.inf), 0.02, 0.5 + 0.5j) is None


def test_no_plan_before_the_first_capture():
    planner = EndgamePlanner()
    situation = look([0.5 + 0.5j, 1.5 + 0.5j], [True, True], evader=1 + 1j, capture_m=0.2)
    assert planner.headings(situation, ROOM_M, room_clearance) == {}


def test_with_the_way_open_the_plan_heads_straight_for_the_ring():
    # Captured teammate west of the evader, the hunter 0.8 m east: nothing between them.
    planner = EndgamePlanner(WHOLE_FIELD)
    situation = look([0.8 + 1j, 1.8 + 1j], [False, True], evader=1.0 + 1j)
    wanted = planner.headings(situation, ROOM_M, room_clearance)
    assert wanted.keys() == {1}
    assert abs(np.angle(wanted[1] / -1.0)) <= math.radians(10.0)


def test_the_plan_goes_around_a_captured_teammate_in_the_way():
    # The captured teammate sits 0.2 m east of the evader, on the hunter's straight line in,
    # 0.35 m from the hunter. The plan keeps 0.22 m from its centre, so the way in leaves the
    # line, at asin(0.22 / 0.35) = 39 degrees for the exact tangent (the grid's 8-neighbour
    # distances and a look 0.05 m ahead make it less, and the turn grows on the way), to go
    # round it: the field, pulled straight at the evader, would run the hunter into it.
    planner = EndgamePlanner(WHOLE_FIELD)
    situation = look([1.2 + 1j, 1.55 + 1j], [False, True], evader=1.0 + 1j)
    heading = planner.headings(situation, ROOM_M, room_clearance)[1]
    assert abs(np.angle(heading / -1.0)) >= math.radians(25.0)


def test_nobody_follows_a_field_still_being_worked_out():
    # One sweep a step: the field spreads a cell a step from the ring, and the hunter, 0.5 m
    # off it, waits for the whole field before it gets a heading: the room's far corners are
    # about 1.26 - 0.28 = 0.98 m from the ring, 35 diagonal cell steps of 0.028 m.
    planner = EndgamePlanner(EndgameParams(sweeps_per_step=1))
    situation = look([0.8 + 1j, 1.8 + 1j], [False, True], evader=1.0 + 1j)
    calls = 1
    while not planner.headings(situation, ROOM_M, room_clearance):
        calls += 1
    assert 33 <= calls <= 38


def test_a_time_budget_bounds_the_work_of_each_step():
    # A budget no step can keep still does one slice of the grid or one sweep a step: the
    # room's 100 x 100 cells take 20 slices of GRID_SLICE_CELLS, the plan waits for them, and
    # then needs as many steps as with one sweep a step. A budget of seconds completes the
    # grid and the field in one step, with the same heading as the whole field.
    situation = look([0.8 + 1j, 1.8 + 1j], [False, True], evader=1.0 + 1j)
    one_sweep = EndgamePlanner(EndgameParams(sweeps_per_step=1))
    sweeps = 1
    while not one_sweep.headings(situation, ROOM_M, room_clearance):
        sweeps += 1
    starved = EndgamePlanner(EndgameParams(step_budget_s=1e-9))
    hunting = look([0.8 + 1j, 1.8 + 1j], [True, True], evader=1.0 + 1j)
    assert starved.headings(hunting, ROOM_M, room_clearance) == {} and starved._built == GRID_SLICE_CELLS
    calls = 1
    while not starved.headings(situation, ROOM_M, room_clearance):
        calls += 1
    assert calls == 100 * 100 // GRID_SLICE_CELLS - 1 + sweeps - 1
    ample = EndgamePlanner(EndgameParams(step_budget_s=10.0)).headings(situation, ROOM_M, room_clearance)
    assert ample[1] == pytest.approx(EndgamePlanner(WHOLE_FIELD).headings(situation, ROOM_M, room_clearance)[1])


def test_the_plan_is_made_again_when_a_pursuer_captures():
    planner = EndgamePlanner(WHOLE_FIELD)
    first = look([0.8 + 1j, 1.8 + 1j, 1.0 + 1.8j], [False, True, True], evader=1.0 + 1j)
    planner.headings(first, ROOM_M, room_clearance)
    before = planner._wave.field.copy()
    second = look([0.8 + 1j, 1.28 + 1j, 1.0 + 1.8j], [False, False, True], evader=1.0 + 1j)
    planner.headings(second, ROOM_M, room_clearance)
    assert not np.array_equal(before, planner._wave.field)


@pytest.mark.parametrize("bad, message", [
    (dict(cell_m=0.0), "cell_m"), (dict(inset_m=-0.01), "inset_m"), (dict(margin_m=-1.0), "margin_m"),
    (dict(ring_samples=4), "ring_samples"), (dict(sweeps_per_step=0), "sweeps_per_step"),
    (dict(step_budget_s=0.0), "step_budget_s"),
])
def test_bad_endgame_parameters_are_named(bad, message):
    with pytest.raises(ValueError, match=message):
        EndgameParams(**bad)


def test_a_wanted_heading_stands_when_safe_and_bends_when_not():
    # Pursuer 0 wants -x, 0.5 m from the wall at x = 0: safe, taken as it is. Pursuer 1 wants
    # -x 0.12 m from the wall (0.09 after the step, in contact): of 4 fan headings from -x the
    # first of the two at 90 degrees that keep clearance, -y, is taken. Pursuer 2 has no
    # wanted heading and keeps its safe greedy action.
    def wall_at_x0(points):
        return points.real - R

    situation = Lookahead(np.array([0.5 + 1j, 0.12 + 3j, 1.0 + 5j]), np.ones((2, 3), dtype=complex),
                          np.ones(3, dtype=bool), 0.03, 10 + 10j, 0.2, R)
    result = shield_actions([[2.0, 1.0]] * 3, situation, wall_at_x0, ShieldParams(fan=4), wanted={0: -1 + 0j, 1: -1 + 0j})
    assert result.corrections[0] == pytest.approx((-1.0, 0.0))
    assert result.corrections[1] == pytest.approx((0.0, -1.0), abs=1e-12)
    assert 2 not in result.corrections and result.actions[2] == 0
    assert result.shielded.tolist() == [True, True, False]


def test_the_endgame_needs_a_learned_policy():
    with pytest.raises(ValueError, match="endgame"):
        ControllerSpec(kind="apf", endgame=True)


def play(controller, env, k):
    obs, _ = env.reset(seed=episode_seed(1000, k))
    while True:
        obs, _, terminated, truncated, info = controller.step(env, obs)
        if terminated or truncated:
            return info["outcome"]


def test_the_endgame_finishes_episodes_the_shield_alone_lets_time_out():
    # Episodes 153 and 191 of seed 1000 with the shipped policy: through the shield alone a pursuer
    # still hunting stalls until the time-out (`dacoop eval --shield --seed 1000 --json`).
    env = PursuitEnv("training", 3, mode="eval")
    shielded = ControllerSpec(kind="policy", shield=True).build()
    planned = ControllerSpec(kind="policy", shield=True, endgame=True).build()
    assert [play(shielded, env, k) for k in (153, 191)] == ["timeout", "timeout"]
    assert [play(planned, env, k) for k in (153, 191)] == ["success", "success"]


def test_the_field_is_read_between_cells_from_the_finite_ones():
    # Cell centres at 0.05 and 0.15 m; a point at their middle weighs the four cells alike, and
    # with one of them blocked the other three share its weight: (0 + 1 + 2) / 3.
    field = np.array([[0.0, 1.0], [2.0, np.inf]])
    middle = np.array([0.1 + 0.1j])
    assert sample_field(field, 0.1, middle)[0] == pytest.approx(1.0)
    assert sample_field(np.array([[0.0, 1.0], [2.0, 3.0]]), 0.1, middle)[0] == pytest.approx(1.5)
    assert np.isinf(sample_field(field, 0.1, np.array([0.3 + 0.1j, 0.1 - 0.2j]))).all()  # off the grid
