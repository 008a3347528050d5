"""Observation layout (spec section 4) against values worked out by hand."""

import numpy as np
import pytest

from dacoop.sim.observation import observation_size, observe


def test_hand_computed_layout():
    positions = np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 4.0]])
    headings = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    evader = np.array([1.0, 2.0])
    obstacle_points = np.array([[0.0, 1.0], [2.0, 0.0], [1.0, 5.0]])
    obs = observe(positions, headings, evader, obstacle_points, False, sensing_range_m=2.0, scale_m=5.0)
    assert obs.dtype == np.float32 and obs.shape == (3, observation_size(3)) == (3, 9)
    # Pursuer 0 faces +y. Obstacle 1 m to its left: 1/5, bearing +90 deg -> +0.5.
    # Evader 1 m straight ahead: 1/5, bearing 0. Pursuer 1 is 1 m to its right: 0.2, -0.5.
    # Pursuer 2 is 3 m away, beyond the 2 m sensing range: (2.0, 0.0).
    np.testing.assert_allclose(obs[0], [0.2, 0.5, 0.2, 0.0, 0.0, 0.2, -0.5, 2.0, 0.0], atol=1e-7)
    # Pursuer 1 faces +x. Obstacle 1 m below: bearing -90 deg. Evader at (-1, 1): sqrt(2)/5, +135 deg.
    # Pursuer 0 at (-1, 0): 0.2, bearing 180 deg -> 1.0; pursuer 2 at sqrt(10) m: unseen.
    np.testing.assert_allclose(
        obs[1], [0.2, -0.5, np.sqrt(2) / 5, 0.75, 0.0, 0.2, 1.0, 2.0, 0.0], atol=1e-6
    )


def test_captured_flag_and_single_pursuer():
    obs = observe(np.array([[1.0, 1.0]]), np.array([[1.0, 0.0]]), np.array([2.0, 1.0]),
                  np.array([[1.0, 0.0]]), True, 2.0, 5.0)
    assert obs.shape == (1, 5)
    np.testing.assert_allclose(obs[0], [0.2, -0.5, 0.2, 0.0, 1.0], atol=1e-7)


def test_teammate_on_the_sensing_boundary_is_seen():
    obs = observe(np.array([[0.5, 0.5], [2.5, 0.5]]), np.array([[0.0, 1.0], [0.0, 1.0]]),
                  np.array([1.0, 3.0]), np.array([[0.0, 0.5], [3.6, 0.5]]), False, 2.0, 5.0)
    assert obs[0, 5] == pytest.approx(0.4)
    assert obs[0, 6] == pytest.approx(-0.5)
