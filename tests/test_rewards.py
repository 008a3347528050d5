"""Reward terms (spec section 5) against values worked out by hand."""

import numpy as np
import pytest

from dacoop.sim.params import RewardParams
from dacoop.sim.rewards import TERMS, phi, step_reward

P = RewardParams()
UP = np.array([[0.0, 1.0]])


def reward(**kw):
    args = dict(
        active=np.array([True]), captured=np.array([False]), old_headings=UP, new_headings=UP,
        obstacle_distance_m=np.array([1.0]), obstacle_contact=np.array([False]),
        teammate_distance_m=np.array([np.inf]), teammate_contact=np.array([False]),
        old_evader_distance_m=np.array([2.0]), new_evader_distance_m=np.array([2.0]), params=P,
    )
    args.update(kw)
    return step_reward(**args)


def terms(**kw):
    return reward(**kw).terms


def test_potential_bands():
    d = np.array([0.1, 0.399, 0.4, 0.59, 0.6, 0.79, 0.8, 3.0])
    assert [phi(x, P) for x in d.tolist()] == [15, 15, 10, 10, 5, 5, 0, 0]


def test_nothing_happening_gives_zero():
    r = reward()
    assert r.total[0] == 0.0 and not (r.hit_obstacle[0] or r.hit_teammate[0] or r.collided[0])


def test_turn_penalty_threshold_45_degrees():
    def turned(deg):
        a = np.radians(90 + deg)
        return terms(new_headings=np.array([[np.cos(a), np.sin(a)]]))["turn"][0]

    assert turned(44) == 0.0
    assert turned(46) == -5.0
    assert turned(-120) == -5.0


def test_obstacle_bands():
    assert terms(obstacle_distance_m=np.array([0.12]))["obstacle"][0] == -2.0
    assert terms(obstacle_distance_m=np.array([0.16]))["obstacle"][0] == 0.0
    assert terms(obstacle_distance_m=np.array([0.12]), obstacle_contact=np.array([True]))["obstacle"][0] == -20.0


def test_collisions_from_contacts_or_distance():
    r = reward(active=np.ones(3, bool), captured=np.zeros(3, bool), old_headings=np.tile(UP, (3, 1)),
               new_headings=np.tile(UP, (3, 1)), obstacle_distance_m=np.array([0.5, 0.099, 0.5]),
               obstacle_contact=np.array([True, False, False]), teammate_distance_m=np.array([1.0, 1.0, 0.19]),
               teammate_contact=np.zeros(3, bool), old_evader_distance_m=np.full(3, 2.0),
               new_evader_distance_m=np.full(3, 2.0))
    np.testing.assert_array_equal(r.hit_obstacle, [True, True, False])
    np.testing.assert_array_equal(r.hit_teammate, [False, False, True])
    np.testing.assert_array_equal(r.collided, [True, True, True])
    np.testing.assert_array_equal(r.terms["obstacle"], [-20.0, -20.0, 0.0])
    np.testing.assert_array_equal(r.terms["teammate"], [0.0, 0.0, -20.0])
    np.testing.assert_array_equal(r.total, [-20.0, -20.0, -20.0])


def test_a_pursuer_done_before_the_step_gets_nothing_and_a_capture_is_no_collision():
    two = dict(old_headings=np.tile(UP, (2, 1)), new_headings=np.array([[1.0, 0.0], [0.0, 1.0]]),
               obstacle_distance_m=np.array([0.12, 0.12]), obstacle_contact=np.array([False, False]),
               teammate_distance_m=np.array([0.15, 0.15]), teammate_contact=np.array([True, True]),
               old_evader_distance_m=np.array([0.5, 0.5]), new_evader_distance_m=np.array([0.35, 0.15]))
    r = reward(active=np.array([False, True]), captured=np.array([False, True]), **two)
    assert all(r.terms[t][0] == 0.0 for t in TERMS) and r.total[0] == 0.0 and not r.collided[0]
    assert r.total[1] == 20.0 and r.hit_teammate[1] and not r.collided[1]


def test_potential_shaping():
    # 0.5 m (Phi 10) -> 0.35 m (Phi 15): 0.99 * 15 - 10 = 4.85.
    t = terms(old_evader_distance_m=np.array([0.5]), new_evader_distance_m=np.array([0.35]))
    assert t["potential"][0] == pytest.approx(4.85)
    # Moving away, 0.7 m (Phi 5) -> 0.9 m (Phi 0): -5.
    t = terms(old_evader_distance_m=np.array([0.7]), new_evader_distance_m=np.array([0.9]))
    assert t["potential"][0] == pytest.approx(-5.0)


def test_capture_replaces_every_other_term():
    t = terms(captured=np.array([True]), obstacle_distance_m=np.array([0.12]), teammate_contact=np.array([True]),
              old_evader_distance_m=np.array([0.5]), new_evader_distance_m=np.array([0.15]))
    assert t["capture"][0] == 20.0 and all(t[k][0] == 0.0 for k in TERMS if k != "capture")


def test_approach_term_only_with_a_gain():
    kw = dict(old_evader_distance_m=np.array([2.0]), new_evader_distance_m=np.array([1.97]))
    assert terms(**kw)["approach"][0] == 0.0
    assert terms(**kw, approach_gain_per_m=5.0)["approach"][0] == pytest.approx(0.15)
