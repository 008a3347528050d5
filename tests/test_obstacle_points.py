"""The release's sampled boundary (spec section 1, "Obstacle points"): the sampling rule, exact
nearest-point queries, and the evader's 10-point average beside an outer wall, worked by hand."""

import math

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.sim.arena import load_arena
from dacoop.sim.evader import EvaderState, evader_step
from dacoop.sim.obstacle_points import (
    NearestPoints,
    arena_index,
    arena_points,
    arena_runs,
    box_runs,
    circle_run,
    polygon_runs,
)
from dacoop.sim.params import EvaderParams
from tests.conftest import make_arena


def _points(runs) -> np.ndarray:
    return np.concatenate([run.points() for run in runs])


def test_a_box_is_sampled_as_the_release_does():
    # x 0 to 0.1 in steps of 0.03: 0, 0.03, 0.06, 0.09 (the last step short of the corner);
    # y 0 to 0.05: 0, 0.03. Counter-clockwise from the lower-left corner; the top edge takes the
    # bottom's x values reversed, the left edge the right's y values reversed.
    expected = [(0, 0), (0.03, 0), (0.06, 0), (0.09, 0),
                (0.1, 0), (0.1, 0.03),
                (0.09, 0.05), (0.06, 0.05), (0.03, 0.05), (0, 0.05),
                (0, 0.03), (0, 0)]
    np.testing.assert_allclose(_points(box_runs((0.0, 0.1), (0.0, 0.05), 0.03)), expected, atol=1e-12)


def test_the_training_arena_has_the_release_counts():
    # Outer walls at 51 mm: 3.6 m gives 71 x values (0 ... 3.570), 5.0 m gives 99 y values; each twice.
    # Obstacles at 11 mm: o1 0.65 x 0.10 m gives 60 and 10, o3 0.80 x 0.10 m gives 73 and 10.
    walls = 2 * (71 + 99)
    boxes = 4 * 2 * (60 + 10) + 2 * (73 + 10)
    points = arena_points(load_arena("training"))
    assert len(points) == walls + boxes
    np.testing.assert_allclose(points[70], (3.57, 0.0), atol=1e-12)  # the bottom wall's last, 30 mm short


def test_circles_and_polygons_are_sampled_along_their_outline_at_11_mm():
    circle = circle_run((1.0, 2.0), 0.2, 0.011).points()
    assert len(circle) == math.ceil(2 * math.pi * 0.2 / 0.011)
    np.testing.assert_allclose(np.hypot(circle[:, 0] - 1.0, circle[:, 1] - 2.0), 0.2, atol=1e-12)
    triangle = _points(polygon_runs([(0.0, 0.0), (0.1, 0.0), (0.0, 0.1)], 0.011))
    # Edges of 0.1, 0.1414 and 0.1 m: 10, 13 and 10 samples, each edge from its first vertex.
    assert len(triangle) == 10 + 13 + 10
    np.testing.assert_allclose(triangle[[0, 10, 23]], [(0.0, 0.0), (0.1, 0.0), (0.0, 0.1)], atol=1e-12)


@pytest.mark.parametrize("obstacles", [
    [],
    [{"type": "box", "x_m": [0.9, 1.55], "y_m": [1.0, 1.1]}, {"type": "box", "x_m": [1.4, 2.2], "y_m": [2.45, 2.55]}],
    [{"type": "circle", "center_m": [1.8, 2.5], "radius_m": 0.3},
     {"type": "polygon", "vertices_m": [[0.5, 3.0], [1.2, 3.1], [0.8, 3.8]]}],
])
def test_queries_give_what_measuring_every_sample_gives(obstacles):
    arena = make_arena(obstacles)
    index = NearestPoints(arena_runs(arena), arena.size_m, 10)
    points = arena_points(arena)
    queries = np.random.default_rng(0).uniform((0.1, 0.1), (3.5, 4.9), (2000, 2))
    distances = np.linalg.norm(queries[:, None, :] - points[None, :, :], axis=2)
    nearest = np.array([index.nearest(x, y) for x, y in queries])
    np.testing.assert_allclose(nearest[:, 2], distances.min(axis=1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(nearest[:, :2], points[distances.argmin(axis=1)], atol=1e-12)
    ten = np.array([sorted(math.dist(q, p) for p in index.k_nearest(*q)) for q in queries])
    np.testing.assert_allclose(ten, np.sort(distances, axis=1)[:, :10], rtol=0, atol=1e-12)


def test_an_arena_is_indexed_once():
    assert arena_index(load_arena("training")) is arena_index(load_arena("training"))


def _law(d: float) -> float:
    """The repulsion law's gain k (F = k (x - x_o)) with the evader's constants: eta 0.01, rho0 0.8, s = d - 0.1."""
    s = d - 0.1
    return 0.01 * (1 / s - 1 / 0.8) / (s * s * d)


def test_beside_an_outer_wall_the_average_is_far_weaker_than_the_nearest_point():
    # The evader at (1.8, 0.15), 0.15 m above the bottom wall, whose samples lie at x = 0.051 i.
    # 1.8 / 0.051 = 35.3: its 10 nearest are i = 31 ... 40 (|dx| 0.015, 0.036, 0.066, ... 0.240).
    arena = load_arena("training")
    evader = np.array([1.8, 0.15])
    ten = sorted(arena_index(arena).k_nearest(*evader))
    np.testing.assert_allclose(ten, [(0.051 * i, 0.0) for i in range(31, 41)], atol=1e-12)
    # Each repels with k (x - x_o): at the nearest sample (dx 0.015, d 0.150748) k = 475.4, so 71.3
    # along +y; the ten y components are 71.3, 56.7, 32.3, 19.9, 9.5, 5.7, 2.9, 1.8, 1.0, 0.7, whose
    # mean is 20.2. The nearest point of the wall, straight below at d = 0.15 (s = 0.05), would push
    # with 0.01 (20 - 1.25) / (0.05^2 x 0.15) x 0.15 = 75.0: the average is 0.27 of it.
    rep = np.mean([_law(math.dist(evader, p)) * (evader - p) for p in ten], axis=0)
    assert rep[1] == pytest.approx(20.2, abs=0.05)
    # A pursuer 1 m above: the evader flees straight down, F_esc = (0, -1), and F_esc + F_r,e points
    # against F_esc (20.2 > 1), so it wall-follows along n = R90 F_r,e or its opposite, the one along
    # its heading +x: n = (F_r,e_y, -F_r,e_x).
    state = EvaderState.initial((1.0, 0.0))
    _, _, decision = evader_step(evader, state, np.array([[1.8, 1.15]]), ten, EvaderParams(), np.random.default_rng(0))
    assert decision.wall_following
    np.testing.assert_allclose(decision.force, (rep[1], -rep[0]), rtol=1e-12)
    _, _, nearest = evader_step(evader, state, np.array([[1.8, 1.15]]), [(1.8, 0.0)], EvaderParams(),
                                np.random.default_rng(0))
    np.testing.assert_allclose(nearest.force, (75.0, 0.0), rtol=1e-9)


def test_the_environment_senses_the_samples():
    env = PursuitEnv("training", n_pursuers=1, mode="eval")
    # Pursuer at (1.8, 0.3): the bottom wall's nearest sample is x = 0.051 x 35 = 1.785.
    env.reset(seed=0, options={"pursuers": [[1.8, 0.3]], "evader": [1.8, 4.0]})
    np.testing.assert_allclose(env.snapshot().nearest_obstacle_points[0], (1.785, 0.0), atol=1e-12)
    obs, *_ = env.step(np.zeros(1, dtype=int), {"evader": (0.0, 0.0), 0: (0.0, 0.0)})
    # Observation 0: the centre distance to that sample over 5 m.
    assert obs[0, 0] == pytest.approx(math.hypot(0.015, 0.3) / 5.0, rel=1e-6)
