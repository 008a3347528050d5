"""Reward terms (spec section 5) against values worked out by hand."""

import numpy as np
import pytest

from dacoop.params import RewardParams
from dacoop.rewards import collisions, potential, reward_terms, total

P = RewardParams()
UP = np.array([[0.0, 1.0]])


def terms(**kw):
    args = dict(
        captured=np.array([False]), old_headings=UP, new_headings=UP,
        obstacle_distance_m=np.array([1.0]), hit_obstacle=np.array([False]), hit_teammate=np.array([False]),
        old_evader_distance_m=np.array([2.0]), new_evader_distance_m=np.array([2.0]), params=P,
    )
    args.update(kw)
    return reward_terms(**args)


def test_potential_bands():
    d = np.array([0.1, 0.399, 0.4, 0.59, 0.6, 0.79, 0.8, 3.0])
    np.testing.assert_array_equal(potential(d, P), [15, 15, 10, 10, 5, 5, 0, 0])


def test_nothing_happening_gives_zero():
    assert total(terms())[0] == 0.0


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
    assert terms(obstacle_distance_m=np.array([0.12]), hit_obstacle=np.array([True]))["obstacle"][0] == -20.0


def test_collisions_from_contacts_or_distance():
    hit_o, hit_t = collisions(np.array([0.5, 0.099, 0.5]), np.array([True, False, False]),
                              np.array([1.0, 1.0, 0.19]), np.array([False, False, False]), P)
    np.testing.assert_array_equal(hit_o, [True, True, False])
    np.testing.assert_array_equal(hit_t, [False, False, True])


def test_potential_shaping():
    # 0.5 m (Phi 10) -> 0.35 m (Phi 15): 0.99 * 15 - 10 = 4.85.
    t = terms(old_evader_distance_m=np.array([0.5]), new_evader_distance_m=np.array([0.35]))
    assert t["potential"][0] == pytest.approx(4.85)
    # Moving away, 0.7 m (Phi 5) -> 0.9 m (Phi 0): -5.
    t = terms(old_evader_distance_m=np.array([0.7]), new_evader_distance_m=np.array([0.9]))
    assert t["potential"][0] == pytest.approx(-5.0)


def test_capture_replaces_every_other_term():
    t = terms(captured=np.array([True]), obstacle_distance_m=np.array([0.12]), hit_teammate=np.array([True]),
              old_evader_distance_m=np.array([0.5]), new_evader_distance_m=np.array([0.15]))
    assert total(t)[0] == 20.0


def test_approach_term_only_with_a_gain():
    kw = dict(old_evader_distance_m=np.array([2.0]), new_evader_distance_m=np.array([1.97]))
    assert terms(**kw)["approach"][0] == 0.0
    assert terms(**kw, approach_gain_per_m=5.0)["approach"][0] == pytest.approx(0.15)
