"""The evader's escape policy (dacoop.sim.evader) against the authors' vectors and by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dacoop.sim.evader import MODES, EvaderDecision, EvaderState, evader_step, panic
from dacoop.sim.params import EvaderParams
from tests.conftest import reference_cases

PARAMS = EvaderParams()
FAR_POINT = np.array([50.0, 50.0])  # an obstacle point far beyond every influence range


def wall_samples(a: np.ndarray, b: np.ndarray, step_m: float = 0.001) -> np.ndarray:
    """A segment sampled from a every step_m while within it, as the vectors' wall was (1 mm)."""
    length = float(np.linalg.norm(b - a))
    t = np.arange(int(length / step_m + 1e-9) + 1) * step_m
    return a + np.outer(t / length, b - a)


def ten_nearest(p: np.ndarray, samples: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(samples - p, axis=1)
    return samples[np.argsort(d, kind="stable")[:10]]


def step(position, pursuers, obstacle_point=FAR_POINT, state=None, rng=None):
    return evader_step(
        np.array(position, dtype=float),
        state if state is not None else EvaderState.initial(),
        np.array(pursuers, dtype=float),
        [tuple(obstacle_point)],
        PARAMS,
        rng if rng is not None else np.random.default_rng(0),
    )


@pytest.fixture(scope="module")
def cases() -> list[dict]:
    return reference_cases("evader_vectors.json")


def test_reference_vectors_reproduced(cases):
    started = carried = 0
    for k, case in enumerate(cases):
        evader = np.array(case["evader"])
        wall = np.array(case["wall"])
        obstacle = ten_nearest(evader, wall_samples(wall[0], wall[1]))
        expected = case["expected"]
        # The release's 1 mm point cloud, started at the wall's first end as ours: the same nearest point.
        assert abs(np.linalg.norm(evader - obstacle[0]) - expected["nearest_obstacle_distance"]) < 1e-6, k
        heading = tuple(case["heading"])
        state = EvaderState(heading, heading, 0, case["slipping_before"], tuple(case["slip_direction_before"]))
        rng = np.random.default_rng(k)
        before = rng.bit_generator.state
        velocity, new_state, decision = evader_step(evader, state, np.array(case["pursuers"]), obstacle, PARAMS, rng)

        error = float(np.max(np.abs(velocity - expected["velocity"])))
        # With the release's 10-point average of the wall repulsion (spec section 6, step 3) on
        # the same 1 mm point cloud, every case agrees to rounding (the nearest point alone: 292 of 300 to 1e-3).
        assert error < 1e-9, f"case {k}: velocity {velocity} vs {expected['velocity']}"
        assert decision.wall_following == expected["wall_following"], k
        assert decision.slipping == new_state.slipping == expected["slipping"], k
        if expected["slip_direction"] == case["slip_direction_before"]:
            carried += 1
            assert new_state.slip_direction == tuple(expected["slip_direction"]), k
        else:
            # A slip that starts here: computed afresh (the release in millimetres), equal to rounding.
            started += 1
            np.testing.assert_allclose(new_state.slip_direction, expected["slip_direction"], atol=1e-12, err_msg=str(k))
        assert math.isclose(float(np.linalg.norm(velocity)), PARAMS.speed_mps, rel_tol=1e-12)
        assert decision.mode in ("flee", "wall-follow", "slip")  # every case panics: never zigzag
        assert rng.bit_generator.state == before, f"case {k}: rng used outside zigzag"
    assert (started, carried) == (1, 299)


def test_panic_by_hand():
    # d_min = 1.0: (e^(1 - 1/2) - 1) / (e - 1) = (1.6487212707 - 1) / 1.7182818285 = 0.3775406688.
    assert math.isclose(panic(1.0, PARAMS), 0.3775406687981455, rel_tol=1e-12)
    assert panic(0.0, PARAMS) == 1.0
    assert panic(2.0, PARAMS) == 0.0 and panic(2.5, PARAMS) == 0.0
    _, _, decision = step([1.0, 1.0], [[2.0, 1.0], [1.0, 3.5]])
    assert math.isclose(decision.panic, 0.3775406687981455, rel_tol=1e-12)


def test_flee_from_two_pursuers_by_hand():
    # Evader (0, 0); pursuers (1, 0) at 1 m, (0, -2/3) at 2/3 m, and (3, 0) beyond the 2 m range.
    # (x_e - x_p) / d^2: (-1, 0) / 1 = (-1, 0); (0, 2/3) / (4/9) = (0, 1.5). Mean (-0.5, 0.75),
    # direction (-2, 3) / sqrt(13); velocity 0.4 (-2, 3) / sqrt(13) = (-0.221880, 0.332820).
    # Panic at d_min = 2/3: (e^(2/3) - 1) / (e - 1) = 0.5516 >= 0.2, so it flees.
    velocity, state, decision = step([0.0, 0.0], [[1.0, 0.0], [0.0, -2.0 / 3.0], [3.0, 0.0]])
    np.testing.assert_allclose(velocity, [-0.22188007849009167, 0.33282011773513753], rtol=1e-12)
    assert decision.mode == "flee" and not decision.wall_following and not decision.slipping
    assert math.isclose(decision.panic, 0.5515591362009592, rel_tol=1e-12)
    np.testing.assert_allclose(state.heading, velocity / 0.4, rtol=1e-12)


def test_obstacle_clearance_forces_flee_without_pursuers_keeps_heading():
    # Nobody within 2 m (panic 0) but the wall is 0.25 m away (<= 0.3): flee, with nothing to flee
    # from, so the escape vector is the heading. The wall (0.25 m, s = 0.15) repels with
    # 0.01 (1/0.15 - 1/0.8) / 0.15^2 = 2.407 along +x, added to the heading (0, 1).
    state = EvaderState.initial((0.0, 1.0))
    velocity, _, decision = step([1.0, 2.0], [[3.5, 4.5]], obstacle_point=[0.75, 2.0], state=state)
    push = 0.01 * (1 / 0.15 - 1 / 0.8) / 0.15**2
    assert decision.mode == "flee" and decision.panic == 0.0
    np.testing.assert_allclose(decision.force, [push, 1.0], rtol=1e-12)
    np.testing.assert_allclose(velocity, 0.4 * np.array([push, 1.0]) / math.hypot(push, 1.0), rtol=1e-12)


def test_zigzag_holds_its_direction_then_turns_less_than_90_degrees():
    rng = np.random.default_rng(7)
    state = EvaderState.initial((0.0, 1.0))
    directions = []
    for _ in range(150):
        # Pursuers beyond 2 m, no obstacle in range: calm, zigzag; with no repulsion the velocity is
        # exactly the zigzag direction.
        velocity, new_state, decision = step([1.0, 1.0], [[4.0, 4.0]], state=state, rng=rng)
        assert decision.mode == "zigzag" and decision.panic == 0.0
        np.testing.assert_allclose(velocity / 0.4, new_state.zigzag_direction, rtol=1e-12)
        directions.append(new_state.zigzag_direction)
        state = new_state
    runs = [1]
    for previous, current in zip(directions, directions[1:]):
        if current == previous:
            runs[-1] += 1
        else:
            assert previous[0] * current[0] + previous[1] * current[1] > 0.0  # the old heading
            runs.append(1)
    assert all(10 <= n <= 14 for n in runs[:-1]), runs
    assert runs[-1] <= 14
    assert len(set(runs[:-1])) >= 3  # the hold is drawn, not fixed
    # Turns go both ways.
    turns = [a[0] * b[1] - a[1] * b[0] for a, b in zip(directions, directions[1:]) if a != b]
    assert min(turns) < 0.0 < max(turns)


def test_zigzag_is_reproducible_and_interrupted_by_flee():
    first = [step([1.0, 1.0], [[4.0, 4.0]], rng=np.random.default_rng(3))[1] for _ in range(2)]
    assert first[0] == first[1]
    held = first[0]
    assert 9 <= held.zigzag_steps_left <= 13  # drawn 10..14, this step being the first
    # A pursuer at 1 m: panic 0.378 >= 0.2, so it flees and the zigzag hold is dropped.
    _, fled, decision = step([1.0, 1.0], [[2.0, 1.0]], state=held)
    assert decision.mode == "flee" and fled.zigzag_steps_left == 0


# Wall-following side switch: wall along y = 0, evader at (1, 0.15): nearest point (1, 0), d = 0.15,
# s = 0.05, F_r,e = 0.01 (1/0.05 - 1/0.8) / 0.05^2 (0, 1) = (0, 75).
# One pursuer up and to the right at angle theta from +y, pushing the evader into the wall:
# F_esc = -(sin theta, cos theta); (F_esc + F_r) . F_esc = 1 - 75 cos theta < 0: wall following.
# n1 = R90 F_r = (-75, 0), n2 = (75, 0); heading (1, 0) picks n2. The other side n1 is taken when
# d_min < 0.4 and 1.5 F_esc . n1 = 1.5 * 75 sin theta > F_esc . (-F_r) = 75 cos theta, i.e.
# tan theta > 2/3 (theta > 33.7 degrees).
EVADER_AT_WALL = [1.0, 0.15]
WALL_BELOW = [1.0, 0.0]


def _pursuer_at(theta_deg: float, distance_m: float) -> list[float]:
    t = math.radians(theta_deg)
    return [EVADER_AT_WALL[0] + distance_m * math.sin(t), EVADER_AT_WALL[1] + distance_m * math.cos(t)]


@pytest.mark.parametrize(
    ("theta_deg", "distance_m", "vx"),
    [
        (45.0, 0.3, -0.4),  # close, tan 45 = 1 > 2/3: switch to n1, away from the pursuer's side
        (45.0, 0.5, 0.4),  # same direction but 0.5 m >= 0.4 m: no switch, keep the heading's side
        (30.0, 0.3, 0.4),  # close but tan 30 = 0.577 < 2/3: no switch
    ],
)
def test_wall_following_side_switch(theta_deg, distance_m, vx):
    state = EvaderState.initial((1.0, 0.0))
    velocity, _, decision = step(EVADER_AT_WALL, [_pursuer_at(theta_deg, distance_m)], WALL_BELOW, state)
    assert decision.wall_following and decision.mode == "wall-follow"
    np.testing.assert_allclose(decision.force, [math.copysign(75.0, vx), 0.0], rtol=1e-12)
    np.testing.assert_allclose(velocity, [vx, 0.0], atol=1e-15)


# Slip. Step A: wall along y = 0, evader at (1, 0.2) (d = 0.2 < 0.3, F_r,e = (0, 8.75)), pursuers
# at (0.6, 0.4) and (1.4, 0.4), both 0.447 m away. r1 + r2 = (0, 0.4): e = (0, 1), F_r,e . e > 0.
# Timing, for either: rp = (0, 0.2), evader 0.2 / 0.4 = 0.5 s < pursuer (|(0.4, 0)| - 0.2) / 0.3 =
# 0.667 s, so it slips up between them. (Without the slip it would wall-follow: F_esc = (0, -1),
# (F_esc + F_r) . F_esc = -7.75 < 0, along n2 = (8.75, 0) given its heading (0.6, 0.8).)
SLIP_A = dict(position=[1.0, 0.2], pursuers=[[0.6, 0.4], [1.4, 0.4]], obstacle_point=[1.0, 0.0])


def _start_slip():
    return step(**SLIP_A, state=EvaderState.initial((0.6, 0.8)))


def test_slip_starts_between_two_close_pursuers():
    velocity, state, decision = _start_slip()
    assert decision.mode == "slip" and decision.slipping and decision.wall_following
    np.testing.assert_allclose(velocity, [0.0, 0.4], atol=1e-15)
    assert state.slipping
    np.testing.assert_allclose(state.slip_direction, [0.0, 1.0], atol=1e-15)


def test_no_slip_far_from_obstacles_or_when_pursuers_can_cut_in():
    # Same pursuers' geometry 1 m from the wall: no slip starts (needs an obstacle within 0.3 m).
    _, state, decision = step([1.0, 1.2], [[0.6, 1.4], [1.4, 1.4]], [1.0, 0.0])
    assert decision.mode == "flee" and not state.slipping
    # Pursuers 0.1 m off the line: rp = (0, 0.3), 0.75 s against (0.1 - 0.2) / 0.3 < 0: no slip.
    _, state, decision = step([1.0, 0.2], [[0.9, 0.5], [1.1, 0.5]], [1.0, 0.0], EvaderState.initial((0.6, 0.8)))
    assert decision.mode != "slip" and not state.slipping


def test_slip_state_kept_across_a_step_with_one_pursuer_near():
    _, slipping_state, _ = _start_slip()
    # Step B: one pursuer 0.3 m to the right, the other 1 m below; the wall out of range. Not
    # examined: it flees, (-0.3, 0) / 0.09 + (0, 1) / 1 = (-3.333, 1), but keeps its slip state.
    velocity, state_b, decision = step([1.0, 1.5], [[1.3, 1.5], [1.0, 0.5]], [1.0, 0.0], slipping_state)
    assert decision.mode == "flee" and decision.slipping
    np.testing.assert_allclose(velocity, 0.4 * np.array([-10.0, 3.0]) / math.hypot(10.0, 3.0), rtol=1e-12)
    assert state_b.slipping and state_b.slip_direction == slipping_state.slip_direction

    # Step C: two pursuers near again, no obstacle needed to continue. Pursuers below:
    # e = (0, -1), opposite to the slip's sense (0, 1), so it runs along -e = (0, 1).
    below = [[0.6, 2.8], [1.4, 2.8]]
    velocity, state_c, decision = step([1.0, 3.0], below, [1.0, 0.0], state_b)
    assert decision.mode == "slip" and state_c.slipping
    np.testing.assert_allclose(velocity, [0.0, 0.4], atol=1e-15)
    assert state_c.slip_direction == slipping_state.slip_direction  # not updated while continuing
    # Pursuers above: e = (0, 1) keeps the sense; it slips up between them, where fleeing (as it
    # does from a state that is not slipping) goes down.
    above = [[0.6, 3.2], [1.4, 3.2]]
    velocity, _, decision = step([1.0, 3.0], above, [1.0, 0.0], state_b)
    assert decision.mode == "slip"
    np.testing.assert_allclose(velocity, [0.0, 0.4], atol=1e-15)
    velocity, fresh, decision = step([1.0, 3.0], above, [1.0, 0.0], EvaderState.initial((0.6, 0.8)))
    assert decision.mode == "flee" and not fresh.slipping
    np.testing.assert_allclose(velocity, [0.0, -0.4], atol=1e-15)


def test_slip_stops_when_pursuers_can_cut_in():
    _, slipping_state, _ = _start_slip()
    # Pursuers 0.1 m off the line ahead: the timing test fails, the slip ends and it flees.
    _, state, decision = step([1.0, 1.5], [[0.9, 1.8], [1.1, 1.8]], [1.0, 0.0], slipping_state)
    assert decision.mode == "flee" and not state.slipping and not decision.slipping
    assert state.slip_direction == slipping_state.slip_direction  # the last slip's direction is kept


def test_decision_and_state_records():
    velocity, state, decision = step([1.0, 1.0], [[1.5, 1.0]])
    assert isinstance(decision, EvaderDecision) and decision.mode in MODES
    assert velocity.shape == (2,)
    with pytest.raises(AttributeError):
        state.slipping = True  # frozen
    assert EvaderState.initial() == EvaderState((0.0, 1.0), (0.0, 1.0), 0, False, (0.0, 0.0))
    assert EvaderState.initial((3.0, 4.0)).heading == (0.6, 0.8)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="pursuers must have shape"):
        step([1.0, 1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="pursuers must have shape"):
        step([1.0, 1.0], np.zeros((0, 2)))
    with pytest.raises(ValueError, match="heading must be a non-zero vector"):
        EvaderState.initial((0.0, 0.0))
