"""The range scan against distances worked out by hand in a small arena."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import make_arena

from dacoop.sim.scan import ScanGeometry, range_scan

BOX = {"type": "box", "x_m": [2.0, 2.5], "y_m": [1.0, 1.5]}
CIRCLE = {"type": "circle", "center_m": [1.0, 3.0], "radius_m": 0.3}
TRIANGLE = {"type": "polygon", "vertices_m": [[0.2, 2.0], [0.6, 2.0], [0.2, 2.4]]}
AT = 1.0 + 1.25j


def scan(heading_rad: float, at: complex = AT, **kwargs) -> np.ndarray:
    geometry = ScanGeometry.of(make_arena([BOX, CIRCLE, TRIANGLE]))
    return range_scan(geometry, np.array([at]), np.array([np.exp(1j * heading_rad)]), **kwargs)[0]


def test_the_four_axis_rays_reach_box_circle_and_walls():
    d = scan(0.0)
    assert d.shape == (16,)
    assert d[0] == pytest.approx(1.0)  # ahead (+x): the box's left face at x = 2.0
    assert d[4] == pytest.approx(3.0 - 0.3 - 1.25)  # left (+y): the circle's lowest point, y = 2.7
    assert d[8] == pytest.approx(1.0)  # behind: the wall x = 0
    assert d[12] == pytest.approx(1.25)  # right: the wall y = 0
    assert d[2] == 2.0  # 45 degrees: nothing within range (the wall x = 3.6 is 3.68 m away)


def test_rays_turn_with_the_heading():
    d = scan(math.pi / 2)
    assert d[0] == pytest.approx(1.45)  # now ahead: the circle
    assert d[4] == pytest.approx(1.0)  # left is -x: the wall
    assert d[12] == pytest.approx(1.0)  # right is +x: the box


def test_an_oblique_ray_and_a_polygon_edge():
    # Heading 10 degrees: ray 0 meets x = 2.0 at y = 1.25 + tan(10 deg) = 1.426, on the box's face.
    assert scan(math.radians(10.0))[0] == pytest.approx(1.0 / math.cos(math.radians(10.0)))
    # From (0.5, 2.5) straight down (-y): the triangle's hypotenuse x + y = 2.6 at y = 2.1.
    assert scan(-math.pi / 2, at=0.5 + 2.5j)[0] == pytest.approx(0.4)


def test_range_and_ray_count_are_settings():
    d = scan(0.0, n_rays=4, range_m=1.1)
    np.testing.assert_allclose(d, [1.0, 1.1, 1.0, 1.1])
