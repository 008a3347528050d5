"""The safety shield: the rule on hand-made geometry, and the environment calls it relies on."""

import math

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import EnvSpec, evaluate
from dacoop.control.shield import ShieldParams, shield_actions
from dacoop.sim.lookahead import Lookahead

R = 0.1
STEP = 0.03


def wall_at_x0(points):
    """Surface clearance of a robot from a wall along x = 0."""
    return points.real - R


def look(positions, headings, evader=10 + 10j, active=None, capture_m=0.2):
    headings = np.array(headings, dtype=complex)
    headings /= np.abs(headings)
    active = np.ones(len(positions), dtype=bool) if active is None else np.array(active)
    return Lookahead(np.array(positions, dtype=complex), headings, active, STEP, evader, capture_m, R)


def test_a_safe_greedy_action_stands():
    # 0.5 m from the wall, heading at it: 0.47 - 0.1 = 0.37 m of clearance after the step.
    result = shield_actions([[2.0, 1.0]], look([0.5 + 1j], [[-1], [1j]]), wall_at_x0)
    assert result.actions.tolist() == [0] and not result.shielded.any() and result.corrections == {}


def test_an_unsafe_greedy_action_gives_way_to_the_best_safe_one():
    # 0.12 m from the wall: -x ends at 0.09 (clearance -0.01), +x at 0.15 (0.05), +y keeps 0.02.
    q = [[3.0, 1.0, 2.0]]
    result = shield_actions(q, look([0.12 + 1j], [[-1], [1], [1j]]), wall_at_x0)
    assert result.actions.tolist() == [2] and result.shielded.tolist() == [True] and result.corrections == {}


def test_the_margin_decides():
    # +y keeps the 0.02 m it has: safe with a 0.01 m margin, not with 0.03 m (then +x, 0.05 m).
    q = [[3.0, 1.0, 2.0]]
    situation = look([0.12 + 1j], [[-1], [1], [1j]])
    assert shield_actions(q, situation, wall_at_x0, ShieldParams(margin_m=0.03)).actions.tolist() == [1]


def test_with_no_safe_action_the_nearest_safe_heading_replaces_the_fields():
    # Both actions end within 0.1 m of the wall: -x at 0.09, (-1, -1)/sqrt 2 at 0.0988. Of the
    # 4 fan directions (-x, -y, +x, +y from the greedy -x) -y and +y keep 0.02 m and are at
    # 90 degrees, +x at 180: the first of the two nearest, -y, is taken.
    result = shield_actions([[2.0, 1.0]], look([0.12 + 1j], [[-1], [-1 - 1j]]), wall_at_x0, ShieldParams(fan=4))
    assert result.actions.tolist() == [0] and result.shielded.tolist() == [True]
    assert result.corrections.keys() == {0}
    assert result.corrections[0] == pytest.approx((0.0, -1.0), abs=1e-12)


def test_when_nothing_is_safe_the_most_clearance_wins():
    def boxed_in(points):
        return np.full(points.shape, -1.0) + 0.5 * points.imag  # more clearance upwards

    result = shield_actions([[2.0, 1.0]], look([1 + 1j], [[-1], [-1j]]), boxed_in, ShieldParams(fan=4))
    assert result.corrections[0] == pytest.approx((0.0, 1.0), abs=1e-12)


def test_of_two_pursuers_about_to_meet_the_first_swerves_and_the_second_keeps_its_way():
    # 0.25 m apart and heading at each other: 0.19 m after the step, a contact for both. Going
    # up instead, pursuer 0 ends sqrt(0.22^2 + 0.03^2) = 0.222 m from where pursuer 1's greedy
    # action takes it: 0.022 m of clearance. Pursuer 1, checked against where pursuer 0 now
    # goes, keeps the same 0.022 m on its greedy way.
    headings = [[1, -1], [1j, 1j]]
    q = [[2.0, 1.0], [2.0, 1.0]]
    result = shield_actions(q, look([1 + 1j, 1.25 + 1j], headings), lambda p: np.full(p.shape, 9.0))
    assert result.actions.tolist() == [1, 0] and result.shielded.tolist() == [True, False]
    apart = abs((1 + 1.03j) - (1.22 + 1j)) - 2 * R
    assert apart == pytest.approx(0.0220, abs=1e-4)


def test_a_captured_teammate_stays_put_and_is_not_shielded():
    # Pursuer 1 has captured 0.22 m away: pursuer 0 moving +x would end 0.19 m from it, and
    # moving +y 0.222 m, had pursuer 1's greedy +y moved it too, it would be 0.19 m again.
    headings = [[1, 1j], [1j, 1j]]
    q = [[2.0, 1.0], [2.0, 1.0]]
    result = shield_actions(q, look([1 + 1j, 1.22 + 1j], headings, active=[True, False]),
                            lambda p: np.full(p.shape, 9.0))
    assert result.actions.tolist() == [1, 0] and result.shielded.tolist() == [True, False]


def test_a_capturing_move_is_safe_even_into_contact():
    # Everything is too close, but +y ends 0.17 m from the evader: within the capture distance.
    result = shield_actions([[1.0, 2.0]], look([1 + 1j], [[1j], [-1j]], evader=1 + 1.2j),
                            lambda p: np.zeros(p.shape))
    assert result.actions.tolist() == [0] and result.shielded.tolist() == [True]


@pytest.mark.parametrize("bad, message", [({"margin_m": -0.1}, "margin_m"), ({"fan": 0}, "fan")])
def test_bad_shield_parameters_are_named(bad, message):
    with pytest.raises(ValueError, match=message):
        ShieldParams(**bad)


# -- the environment's side ---------------------------------------------------------------------


@pytest.mark.parametrize("action_space", ["dacoop", "heading"])
def test_lookahead_headings_are_the_headings_a_step_takes(action_space):
    env = PursuitEnv("training", 3, action_space=action_space)
    env.reset(seed=4)
    for _ in range(5):
        env.step(np.array([3, 11, 20]))
    ahead = env.lookahead()
    assert ahead.headings.shape == (24, 3) and ahead.step_m == pytest.approx(0.03)
    state = env.snapshot()
    for a in (0, 7, 13, 23):
        env.reset(seed=4)
        for _ in range(5):
            env.step(np.array([3, 11, 20]))
        env.step(np.full(3, a))
        after = env.snapshot()
        np.testing.assert_allclose(after.pursuer_headings[:, 0] + 1j * after.pursuer_headings[:, 1],
                                   ahead.headings[a], atol=1e-12)
    np.testing.assert_allclose(ahead.positions, state.pursuer_positions[:, 0] + 1j * state.pursuer_positions[:, 1])


def test_obstacle_clearance_is_the_surface_gap():
    env = PursuitEnv("training", 3)
    env.reset(seed=0)
    # (0.5, 0.5): 0.5 m from the left and bottom walls, 0.64 m from o1's corner (0.9, 1.0).
    # (0.3, 2.0): 0.3 m from the left wall. (1.0, 1.2): 0.1 m above o1.
    gaps = env.obstacle_clearance(np.array([0.5 + 0.5j, 0.3 + 2.0j, 1.0 + 1.2j]))
    np.testing.assert_allclose(gaps, [0.4, 0.2, 0.0], atol=1e-9)


def test_a_correction_turns_the_pursuer_and_is_marked():
    env = PursuitEnv("training", 3)
    env.reset(seed=0, options={"pursuers": [[0.5, 0.5], [1.0, 0.5], [1.5, 0.5]], "evader": [1.8, 4.5]})
    env.step(np.zeros(3, dtype=int), corrections={1: (2.0, 0.0)})
    s = env.snapshot()
    np.testing.assert_allclose(s.pursuer_positions[1], [1.03, 0.5], atol=1e-6)
    np.testing.assert_allclose(s.pursuer_headings[1], [1.0, 0.0])
    assert s.corrected == (1,) and s.controlled == ()
    env.step(np.zeros(3, dtype=int))
    assert env.snapshot().corrected == ()
    with pytest.raises(ValueError, match="pursuer index 0..2"):
        env.step(np.zeros(3, dtype=int), corrections={"evader": (1.0, 0.0)})
    with pytest.raises(ValueError, match="non-zero heading"):
        env.step(np.zeros(3, dtype=int), corrections={0: (0.0, 0.0)})


def test_the_shield_only_ranks_learned_actions():
    with pytest.raises(ValueError, match="apf controller has none"):
        ControllerSpec("apf", shield=True)


def test_the_shielded_policy_collides_less_on_the_same_episodes():
    # In arena (b) the shipped policy collides in 35 of these 40 episodes; with the shield, in 8
    # (the 1000-episode figures are in docs/results.md).
    env = EnvSpec("validation", 3)
    plain = evaluate(env, ControllerSpec("policy"), 40, seed=1000)
    shielded = evaluate(env, ControllerSpec("policy", shield=True), 40, seed=1000)
    assert plain.count("collision") >= 20
    assert shielded.count("collision") < plain.count("collision") / 2
    assert "shield" in shielded.controller and math.isfinite(shielded.mean_capture_steps())


def test_eval_refuses_the_shield_for_an_apf_controller(capsys):
    from dacoop.cli import main

    assert main(["eval", "--controller", "apf", "--shield", "--episodes", "1", "--quiet"]) == 1
    assert "the safety shield ranks a learned policy's actions; the apf controller has none" in capsys.readouterr().err


def test_robots_shield_alone_means_the_shipped_policy_through_it():
    from dacoop.cli import build_parser
    from dacoop.robots.cli import _controller_spec

    assert _controller_spec(build_parser().parse_args(["robots", "--simulate"])) is None  # the loop's default
    spec = _controller_spec(build_parser().parse_args(["robots", "--simulate", "--shield"]))
    assert (spec.kind, spec.policy, spec.shield) == ("policy", "default", True)
