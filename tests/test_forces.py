"""Pursuer force laws and wall following (dacoop.sim.forces) against the authors' vectors and by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dacoop.sim.forces import ApfResult, apf_step, attractive, inter_individual, repulsion_gain, repulsive, wall_follow
from dacoop.sim.params import ApfParams
from tests.conftest import reference_cases

PARAMS = ApfParams()


def _scene_inputs(case: dict) -> tuple[np.ndarray, ...]:
    return tuple(
        np.array(case[k], dtype=float)
        for k in ("pursuers", "headings", "evader", "nearest_obstacle_points", "eta", "lam")
    )


@pytest.fixture(scope="module")
def scenes() -> list[dict]:
    return reference_cases("apf_vectors.json")


def test_reference_vectors_reproduced(scenes):
    decisions = wall_following = by_teammates = 0
    for k, case in enumerate(scenes):
        positions, headings, evader, obstacles, eta, lam = _scene_inputs(case)
        result = apf_step(positions, headings, evader, obstacles, eta, lam, PARAMS)
        expected = case["expected"]
        got_by_name = {"F_a": result.F_a, "F_r": result.F_r, "F_in": result.F_in, "heading_out": result.heading}
        for name, got in got_by_name.items():
            want = np.array([e[name] for e in expected])
            # F_r reaches a few hundred close to walls: relative 1e-9 there, absolute 1e-9 near 0.
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=f"scene {k}: {name}")
        want_wf = np.array([e["wall_following"] for e in expected])
        np.testing.assert_array_equal(result.wall_following, want_wf, err_msg=f"scene {k}: wall_following")
        decisions += len(expected)
        wall_following += int(want_wf.sum())
        by_teammates += int((want_wf & result.by_teammates).sum())
    # The counts the vectors' README states: 1134 decisions, 243 wall following, 74 by teammates.
    assert (decisions, wall_following, by_teammates) == (1134, 243, 74)


def test_apf_step_is_the_composition_of_the_laws(scenes):
    for case in scenes[:50]:
        positions, headings, evader, obstacles, eta, lam = _scene_inputs(case)
        result = apf_step(positions, headings, evader, obstacles, eta, lam, PARAMS)
        f_a = attractive(positions, evader)
        f_r = repulsive(positions, obstacles, eta, PARAMS)
        f_in = inter_individual(positions, lam, PARAMS)
        f, wf, bt = wall_follow(f_a, f_r, f_in, headings, PARAMS)
        np.testing.assert_array_equal(result.F_a, f_a)
        np.testing.assert_array_equal(result.F_r, f_r)
        np.testing.assert_array_equal(result.F_in, f_in)
        np.testing.assert_array_equal(result.F, f)
        np.testing.assert_array_equal(result.wall_following, wf)
        np.testing.assert_array_equal(result.by_teammates, bt)
        np.testing.assert_allclose(np.linalg.norm(result.heading, axis=1), 1.0, atol=1e-12)


def test_single_pursuer_obstacle_half_a_metre_away():
    # d = 0.5, s = 0.5 - 0.1 = 0.4, eta = 0.15:
    # |F_r| = 0.15 * (1/0.4 - 1/0.8) / 0.4^2 = 0.15 * 1.25 / 0.16 = 1.171875, pointing away (+x).
    # F_a = (0, 1) (evader straight up), no teammates: F = (1.171875, 1),
    # |F| = sqrt(1.171875^2 + 1) = 1.540547..., heading = (0.760687, 0.649119).
    result = apf_step(
        np.array([[1.0, 1.0]]), np.array([[0.0, 1.0]]), np.array([1.0, 3.0]),
        np.array([[0.5, 1.0]]), np.array([0.15]), np.array([0.5]), PARAMS,
    )
    np.testing.assert_allclose(result.F_a, [[0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(result.F_r, [[1.171875, 0.0]], rtol=1e-14)
    np.testing.assert_array_equal(result.F_in, [[0.0, 0.0]])
    np.testing.assert_allclose(result.F, [[1.171875, 1.0]], rtol=1e-14)
    np.testing.assert_allclose(result.heading, [[0.7606866453476397, 0.6491192706966527]], rtol=1e-12)
    assert not result.wall_following[0] and not result.by_teammates[0]


def test_obstacle_at_or_beyond_influence_range_exerts_nothing():
    positions = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    # Centre distances 0.8 (= rho0: the law is for d < rho0), 0.85 and 3.0.
    obstacles = np.array([[1.8, 1.0], [1.0, 1.85], [4.0, 1.0]])
    np.testing.assert_array_equal(repulsive(positions, obstacles, 0.3, PARAMS), np.zeros((3, 2)))
    # Just inside: d = 0.79, s = 0.69: 0.3 * (1/0.69 - 1/0.8) / 0.69^2 = 0.3 * 0.199275 / 0.4761 = 0.125567.
    inside = repulsive(np.array([[1.0, 1.0]]), np.array([[1.79, 1.0]]), 0.3, PARAMS)
    np.testing.assert_allclose(inside, [[-0.3 * (1 / 0.69 - 1 / 0.8) / 0.69**2, 0.0]], rtol=1e-12)


def test_eta_zero_ignores_obstacles_and_eta_may_be_a_scalar():
    positions = np.array([[1.0, 1.0], [2.0, 2.0]])
    obstacles = np.array([[1.0, 0.7], [2.0, 2.5]])
    np.testing.assert_array_equal(repulsive(positions, obstacles, 0.0, PARAMS), np.zeros((2, 2)))
    np.testing.assert_array_equal(
        repulsive(positions, obstacles, 0.15, PARAMS), repulsive(positions, obstacles, np.array([0.15, 0.15]), PARAMS)
    )


def test_no_teammate_in_range_gives_zero():
    # 2.5 m apart: beyond the 2.0 m sensing range.
    f_in = inter_individual(np.array([[0.5, 0.5], [0.5, 3.0]]), np.array([3.0, 3.0]), PARAMS)
    np.testing.assert_array_equal(f_in, np.zeros((2, 2)))
    # Alone: nothing to average.
    np.testing.assert_array_equal(inter_individual(np.array([[1.0, 1.0]]), np.array([1.0]), PARAMS), [[0.0, 0.0]])


def test_teammates_one_in_range_one_out():
    # P0 (0, 0), P1 (1, 0), P2 (0, 3). d01 = 1, d02 = 3 (out), d12 = sqrt(10) = 3.16 (out).
    # P0, lam 0.5: (0.5 - 0.5 / (1 - 0.2)) (1, 0) = (0.5 - 0.625) (1, 0) = (-0.125, 0); mean over 1.
    # P1, lam 0.1: (0.5 - 0.1 / 0.8) (-1, 0) = 0.375 (-1, 0) = (-0.375, 0).
    # P2 sees nobody: (0, 0).
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    f_in = inter_individual(positions, np.array([0.5, 0.1, 3.0]), PARAMS)
    np.testing.assert_allclose(f_in, [[-0.125, 0.0], [-0.375, 0.0], [0.0, 0.0]], atol=1e-15)


def test_teammate_force_is_a_mean_over_those_in_range():
    # P0 (0, 0), lam 0.3, teammates at (1, 0) and (0, 0.5):
    # j = 1: (0.5 - 0.3 / 0.8) (1, 0) = (0.125, 0); j = 2: (0.5 - 0.3 / 0.3) (0, 1) = (0, -0.5).
    # Mean: (0.0625, -0.25).
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]])
    f_in = inter_individual(positions, np.array([0.3, 1.0, 1.0]), PARAMS)
    np.testing.assert_allclose(f_in[0], [0.0625, -0.25], atol=1e-15)


def test_overlapping_teammates_and_obstacles_stay_finite_and_push_apart():
    # d_ij = 0.15 < 0.2 and an obstacle 0.05 m from a centre: the guarded laws push apart, finitely.
    positions = np.array([[1.0, 1.0], [1.15, 1.0]])
    f_in = inter_individual(positions, np.array([0.5, 0.5]), PARAMS)
    assert np.all(np.isfinite(f_in))
    assert f_in[0, 0] < -1.0 and f_in[1, 0] > 1.0
    np.testing.assert_allclose(f_in[0], -f_in[1])
    f_r = repulsive(np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([[1.0, 0.95], [1.0, 1.0]]), 0.15, PARAMS)
    assert np.all(np.isfinite(f_r))
    assert f_r[0, 1] > 1e3 and f_r[0, 0] == 0.0
    np.testing.assert_array_equal(f_r[1], [0.0, 0.0])  # no direction at the obstacle point itself
    assert repulsion_gain(0.05, 0.01, 0.8, 0.1) > 0.0
    assert repulsion_gain(0.8, 0.15, 0.8, 0.1) == 0.0


# Wall following: pursuer at (1, 0.3) going for the evader at (1, 2) with a wall point right
# above it at (1, 0.5). d = 0.2, s = 0.1: F_r = 0.15 (1/0.1 - 1/0.8) / 0.1^2 (0, -1) = (0, -131.25).
# (F_a + F_r) . F_a = 1 - 131.25 < 0: wall following. n1 = R90 F_r = (131.25, 0), n2 = (-131.25, 0).
WALL_PURSUER = [1.0, 0.3]
WALL_POINT = [1.0, 0.5]
FAR = [0.5, 2.5]  # obstacle point 2.2 m from the teammate at (0.5, 0.3): no F_r for it


def _wall_scene(heading, lam=None):
    """The wall scene alone, or with a teammate at (0.5, 0.3) when lam (the wall pursuer's) is given."""
    positions, headings, obstacles, lams = [WALL_PURSUER], [heading], [WALL_POINT], [1.0]
    if lam is not None:
        positions.append([0.5, 0.3])
        headings.append([0.0, 1.0])
        obstacles.append(FAR)
        lams = [lam, 1.0]
    return apf_step(
        np.array(positions), np.array(headings), np.array([1.0, 2.0]), np.array(obstacles),
        np.full(len(positions), 0.15), np.array(lams), PARAMS,
    )


def test_wall_following_by_heading():
    # Alone (F_in = 0 < B): the side with a positive dot product with the heading.
    left = _wall_scene([-0.6, 0.8])
    np.testing.assert_allclose(left.F_r[0], [0.0, -131.25], rtol=1e-12)
    assert left.wall_following[0] and not left.by_teammates[0]
    np.testing.assert_allclose(left.F[0], [-131.25, 0.0], rtol=1e-12)
    np.testing.assert_allclose(left.heading[0], [-1.0, 0.0], atol=1e-15)
    right = _wall_scene([0.6, 0.8])
    np.testing.assert_allclose(right.heading[0], [1.0, 0.0], atol=1e-15)


def test_wall_following_by_teammates_above_threshold():
    # Teammate at (0.5, 0.3), d = 0.5, lam 3: (0.5 - 3 / 0.3) (-1, 0) = (9.5, 0): |F_in| = 9.5 >= B = 1,
    # so the side of F_in (+x) wins over the heading's (-x).
    result = _wall_scene([-0.6, 0.8], lam=3.0)
    np.testing.assert_allclose(result.F_in[0], [9.5, 0.0], rtol=1e-12, atol=1e-15)
    assert result.wall_following[0] and result.by_teammates[0]
    np.testing.assert_allclose(result.heading[0], [1.0, 0.0], atol=1e-15)


def test_wall_following_small_teammate_force_keeps_heading_side():
    # lam 0.1: (0.5 - 0.1 / 0.3) (-1, 0) = (-1/6, 0): |F_in| < B, so the heading (+x side) decides,
    # although F_in points to -x.
    result = _wall_scene([0.6, 0.8], lam=0.1)
    np.testing.assert_allclose(result.F_in[0], [-1.0 / 6.0, 0.0], rtol=1e-12, atol=1e-15)
    assert result.wall_following[0] and not result.by_teammates[0]
    np.testing.assert_allclose(result.heading[0], [1.0, 0.0], atol=1e-15)


def test_result_is_immutable_named_record():
    result = _wall_scene([0.6, 0.8])
    assert isinstance(result, ApfResult)
    assert result.heading.shape == (1, 2) and result.wall_following.dtype == bool
    with pytest.raises(AttributeError):
        result.heading = np.zeros((1, 2))


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="positions must have shape"):
        apf_step(np.zeros((3, 3)), np.zeros((3, 2)), np.zeros(2), np.zeros((3, 2)), np.zeros(3), np.zeros(3), PARAMS)
    with pytest.raises(ValueError, match="obstacle_points must have shape"):
        repulsive(np.zeros((2, 2)), np.zeros(2), 0.1, PARAMS)


def test_non_contiguous_and_integer_inputs_are_accepted():
    positions = np.array([[1, 0, 1], [0, 0, 0]]).T[:, :2]  # (3, 2) view, integer, not C-contiguous
    f_a = attractive(positions, np.array([5, 5]))
    want = np.array([[4.0, 5.0], [5.0, 5.0], [4.0, 5.0]])
    np.testing.assert_allclose(f_a, want / np.linalg.norm(want, axis=1, keepdims=True))
    assert math.isclose(float(np.linalg.norm(f_a[1])), 1.0)
