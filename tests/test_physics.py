"""The pymunk arena: solid walls, sliding, contacts, exact nearest points."""

import math

import numpy as np
import pytest

from dacoop.sim.physics import Physics
from tests.conftest import make_arena

BOX = {"type": "box", "name": "b", "x_m": [1.0, 2.0], "y_m": [2.0, 2.5]}
CIRCLE = {"type": "circle", "name": "c", "center_m": [3.0, 1.3], "radius_m": 0.2}
TRIANGLE = {"type": "polygon", "name": "t", "vertices_m": [[0.5, 3.5], [1.5, 3.5], [1.0, 4.0]]}


def world(n=1, obstacles=(BOX, CIRCLE, TRIANGLE)):
    return Physics(make_arena(obstacles), n_pursuers=n)


def run(w, velocities, steps):
    contacts = []
    for _ in range(steps):
        contacts.append(w.step(np.asarray(velocities, dtype=float), 0.1))
    return contacts


def test_free_motion_is_exact():
    w = world()
    w.reset(np.array([[0.5, 0.5]]), np.array([3.0, 4.5]))
    run(w, [[0.3, 0.0], [0.0, -0.4]], 10)
    np.testing.assert_allclose(w.positions, [[0.8, 0.5], [3.0, 4.1]], atol=1e-9)


def test_pursuer_slides_along_a_wall_without_passing_through():
    w = world()
    # Heading into the left wall at 45 degrees: the x part is blocked, the y part slides.
    w.reset(np.array([[0.3, 0.5]]), np.array([3.0, 4.5]))
    v = 0.3 / math.sqrt(2)
    contacts = run(w, [[-v, v], [0.0, 0.0]], 30)
    x, y = w.positions[0]
    assert x > 0.1 - 0.005, "the robot sank into the wall"
    assert x < 0.1 + 0.005
    assert y > 0.5 + 0.8 * 30 * 0.1 * v, "the robot did not slide along the wall"
    assert any(c.obstacle[0] for c in contacts)
    assert not contacts[0].obstacle[0]


def test_obstacle_stops_robot():
    w = world()
    w.reset(np.array([[1.5, 1.5]]), np.array([3.0, 4.5]))
    run(w, [[0.0, 0.3], [0.0, 0.0]], 40)
    assert 1.5 < w.positions[0, 1] < 2.0 - 0.1 + 0.005


def test_pursuers_collide_with_each_other_but_not_with_the_evader():
    w = world(n=2)
    w.reset(np.array([[1.0, 1.0], [1.5, 1.0]]), np.array([2.0, 1.0]))
    contacts = run(w, [[0.3, 0.0], [-0.3, 0.0], [-0.4, 0.0]], 30)
    assert any(c.teammate[0] and c.teammate[1] for c in contacts)
    assert w.positions[1, 0] - w.positions[0, 0] > 0.2 - 0.01
    # The evader went straight through the pursuers' row.
    assert w.positions[2, 0] < 1.0


def test_nearest_points_are_exact():
    w = world()
    points = np.array([[1.5, 1.5], [3.0, 1.8], [1.0, 3.2], [0.4, 2.0], [2.5, 2.25]])
    nearest, distance = w.nearest_obstacles(points)
    # Below the box; above the circle (centre 3, 1.3, radius 0.2); below the triangle's base;
    # the left wall is nearest at 0.4 m; right of the box.
    np.testing.assert_allclose(nearest, [[1.5, 2.0], [3.0, 1.5], [1.0, 3.5], [0.0, 2.0], [2.0, 2.25]], atol=1e-9)
    np.testing.assert_allclose(distance, [0.5, 0.3, 0.3, 0.4, 0.5], atol=1e-9)


def test_signed_distances_are_negative_outside_the_arena_and_inside_obstacles():
    w = world()
    # 0.3 m left of the left wall's face (inside the wall's 1 m slab); the box's centre, 0.25 m
    # inside it (from its faces y = 2 and y = 2.5); open floor, 0.5 m below the box.
    points = np.array([[-0.3, 2.0], [1.5, 2.25], [1.5, 1.5]])
    _, signed = w.nearest_obstacles(points, signed=True)
    _, unsigned = w.nearest_obstacles(points)
    np.testing.assert_allclose(signed, [-0.3, -0.25, 0.5], atol=1e-9)
    np.testing.assert_allclose(unsigned, [0.3, 0.25, 0.5], atol=1e-9)


def test_placed_robot_is_seen_by_queries_at_once():
    w = world(n=2, obstacles=())
    w.reset(np.array([[1.0, 1.0], [2.0, 1.0]]), np.array([3.0, 4.5]))
    w.place(0, np.array([1.9, 1.0]))
    contacts = w.step(np.zeros((3, 2)), 0.1)
    assert all(contacts.teammate)


def test_direct_query_equals_pymunks_public_query():
    import pymunk

    from dacoop.sim.physics import OBSTACLE_CATEGORY

    w = world()
    points = np.random.default_rng(0).uniform([0.05, 0.05], [3.55, 4.95], (200, 2))
    nearest, distance = w.nearest_obstacles(points)
    for p, q, d in zip(points, nearest, distance):
        info = w.space.point_query_nearest(tuple(p), math.inf, pymunk.ShapeFilter(mask=OBSTACLE_CATEGORY))
        np.testing.assert_allclose(q, tuple(info.point), atol=1e-12)
        assert d == pytest.approx(abs(info.distance), abs=1e-9) or info.distance < 0


def test_a_placed_robot_moves_as_if_it_had_always_been_there():
    # A robot pressed into a wall and then placed in the open must move exactly like one
    # that never touched anything: nothing of its last contact (chipmunk's position
    # correction) may carry over, or an episode would depend on how the one before it ended.
    pressed, fresh = world(), world()
    pressed.reset(np.array([[0.3, 0.5]]), np.array([3.0, 4.5]))
    run(pressed, [[-0.3, -0.3], [0.0, 0.4]], 20)  # into the lower-left corner; the evader into the top wall
    start = (np.array([[2.5, 1.0]]), np.array([3.0, 3.5]))
    pressed.reset(*start)
    fresh.reset(*start)
    velocities = [[0.0, 0.3], [-0.4, 0.0]]
    run(pressed, velocities, 1)
    run(fresh, velocities, 1)
    np.testing.assert_array_equal(pressed.positions, fresh.positions)
    np.testing.assert_allclose(fresh.positions, [[2.5, 1.03], [2.96, 3.5]], atol=1e-12)
