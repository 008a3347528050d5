"""The settings that play the authors' release's rules (scripts/release_rules.py): each changes
what it says and nothing else, on small hand-worked cases."""

import math

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.sim.evader import EvaderState, evader_step
from dacoop.sim.forces import repulsion_gain
from dacoop.sim.params import ROBOT_RADIUS_M, CollisionRules, EvaderParams, WorldParams
from dacoop.sim.physics import KinematicPhysics, Physics
from tests.conftest import make_arena

STILL = (0.0, 0.0)
ETA, RHO0, R = 0.01, 0.8, 0.1
FAR = np.array([[3.0, 4.0]])
"""One pursuer 3.6 m from the evader below: out of its range, so no panic and no flee term."""


def kinematic_env(n: int, **settings) -> PursuitEnv:
    arena = make_arena()
    return PursuitEnv(arena, n, backend=KinematicPhysics(arena, n, ROBOT_RADIUS_M), **settings)


# -- the evader's obstacle law ----------------------------------------------------------------


def test_unfloored_law_equals_the_floored_one_clear_of_the_floor():
    # s = 0.05: 0.01 (1/0.05 - 1/0.8) / (0.05^2 0.15) = 500.
    assert repulsion_gain(0.15, ETA, RHO0, R) == pytest.approx(500.0)
    assert repulsion_gain(0.15, ETA, RHO0, R, floored=False) == repulsion_gain(0.15, ETA, RHO0, R)


def test_unfloored_law_attracts_inside_a_radius():
    # d = 0.05, s = -0.05: 0.01 (-20 - 1.25) / (0.0025 0.05) = -1700; floored, d = 0.101, s = 0.001.
    assert repulsion_gain(0.05, ETA, RHO0, R, floored=False) == pytest.approx(-1700.0)
    assert repulsion_gain(0.05, ETA, RHO0, R) == pytest.approx(0.01 * (1000.0 - 1.25) / (1e-6 * 0.101))


def test_evader_with_the_release_law_is_pulled_into_the_wall():
    # Heading +y, 0.04 m above an obstacle point, no pursuer in range: flee keeps the heading.
    # Floored, the repulsion pushes it up. Unfloored, gain 0.01 (1/-0.06 - 1.25) / (0.06^2 0.04)
    # = -1244: F_r,e = (0, -49.8) outweighs the escape, so it wall-follows along R90 F_r,e =
    # (49.8, 0), and below 0.05 m adds F_r,e back: along (1, -1), into the wall.
    def step(params):
        v, _, decision = evader_step(
            np.array([1.0, 1.0]), EvaderState.initial(), FAR, [(1.0, 0.96)], params, np.random.default_rng(0)
        )
        return v, decision.mode

    v, mode = step(EvaderParams())
    assert mode == "flee"
    np.testing.assert_allclose(v, [0.0, 0.4], atol=1e-12)
    v, mode = step(EvaderParams(floored_law=False))
    assert mode == "wall-follow"
    np.testing.assert_allclose(v, [0.4 / math.sqrt(2.0), -0.4 / math.sqrt(2.0)], atol=1e-12)


# -- the evader's freeze ----------------------------------------------------------------------


def freeze_step(params, state=None, point=(1.0, 0.98), rng=None):
    """A calm evader (zigzag) at (1, 1); its one obstacle point 0.02 m away by default."""
    return evader_step(
        np.array([1.0, 1.0]), state or EvaderState.initial(), FAR, [point], params, rng or np.random.default_rng(0)
    )


def test_evader_freezes_within_freeze_m_and_stays_frozen():
    params = EvaderParams(freeze_m=0.03)
    rng = np.random.default_rng(0)
    v, state, decision = freeze_step(params, rng=rng)
    assert decision.mode == "frozen" and state.frozen
    np.testing.assert_array_equal(v, [0.0, 0.0])
    assert state._replace(frozen=False) == EvaderState.initial()
    assert rng.random() == np.random.default_rng(0).random()  # no zigzag draw
    # For good: 0.5 m from the point on the next step, it still stands.
    v, state, decision = freeze_step(params, state, point=(1.0, 0.5))
    assert decision.mode == "frozen" and state.frozen and not v.any()


def test_no_freeze_beyond_freeze_m_or_by_default():
    for params, point in ((EvaderParams(freeze_m=0.03), (1.0, 0.96)), (EvaderParams(), (1.0, 0.98))):
        v, state, decision = freeze_step(params, point=point)
        assert decision.mode != "frozen" and not state.frozen
        assert math.hypot(*v) == pytest.approx(0.4)


def test_freeze_m_must_be_a_distance():
    for bad in (-0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="freeze_m"):
            EvaderParams(freeze_m=bad)


def test_env_freezes_the_evader_at_a_wall_sample():
    # (0, 2.499) is a sample of the left wall (every 0.051 m); the evader starts 0.02 m from it.
    for params, frozen in ((EvaderParams(freeze_m=0.03), True), (EvaderParams(), False)):
        env = kinematic_env(1, evader=params)
        env.reset(seed=0, options={"pursuers": [[1.8, 0.5]], "evader": [0.02, 2.499]})
        env.step(np.zeros(1, dtype=int), {0: STILL})
        snap = env.snapshot()
        assert env.evader_state.frozen == frozen and (snap.evader_mode == "frozen") == frozen
        moved_m = math.dist(snap.evader_position, (0.02, 2.499))
        assert moved_m == pytest.approx(0.0 if frozen else 0.04)


# -- the kinematic backend ---------------------------------------------------------------------


def test_kinematic_robots_move_by_velocity_times_dt_into_a_wall():
    # Pursuer 0 drives 0.06 m at the left wall from 0.15 m, to 0.01 m inside a radius of it: solid
    # robots report the contact; kinematic ones report none.
    start = np.array([[0.15, 1.0], [1.0, 1.0], [1.8, 4.0]])
    velocities = np.array([[-0.3, 0.0], [0.0, 0.3], [0.4, 0.0]])

    def step(kind):
        world = kind(make_arena(), 2, ROBOT_RADIUS_M)
        world.reset(start[:2], start[2])
        contacts = world.step(velocities, 0.2)
        return contacts, world.positions

    contacts, positions = step(KinematicPhysics)
    np.testing.assert_allclose(positions, start + 0.2 * velocities, atol=1e-15)
    assert contacts == ([False, False], [False, False])
    contacts, _ = step(Physics)
    assert contacts == ([True, False], [False, False])


# -- collisions -------------------------------------------------------------------------------


def wall_env(**settings) -> PursuitEnv:
    """Pursuer 0 starts 0.03 m from the left wall: after any 0.03 m step it is within 0.1 m of a
    wall sample (0.051 m apart), so it collides; 1 and 2 are clear of everything."""
    env = kinematic_env(3, **settings)
    env.reset(seed=0, options={"pursuers": [[0.03, 2.5], [1.8, 0.6], [2.6, 0.6]], "evader": [1.8, 4.5]})
    return env


def step_wall_env(env):
    return env.step(np.zeros(3, dtype=int), {1: (0, 1), 2: STILL, "evader": STILL})


def test_a_collision_ends_an_eval_episode_by_default():
    _, _, terminated, _, info = step_wall_env(wall_env())
    assert info["outcome"] == "collision" and terminated
    np.testing.assert_array_equal(info["collided"], [True, False, False])


def test_episode_goes_on_holds_the_pursuer_that_collided():
    env = wall_env(collisions=CollisionRules(episode_goes_on=True), world=WorldParams(max_steps=3))
    _, _, terminated, truncated, info = step_wall_env(env)
    assert info["outcome"] is None and not terminated and not truncated
    np.testing.assert_array_equal(info["collided"], [True, False, False])
    assert info["reward_terms"]["obstacle"][0] == -20.0
    for step in (2, 3):
        before = env.snapshot().pursuer_positions
        _, _, terminated, truncated, info = step_wall_env(env)
        after = env.snapshot().pursuer_positions
        # Pursuer 0 stands (still colliding, again in the next step); 1 drives on 0.03 m.
        np.testing.assert_array_equal(after[0], before[0])
        np.testing.assert_allclose(after[1], before[1] + [0.0, 0.03], atol=1e-12)
        assert info["collided"][0]
    assert info["outcome"] == "timeout" and truncated and not terminated


def passing_env(**settings) -> PursuitEnv:
    """Pursuer 0 captures in step 1 (0.15 m from the evader); in step 2 pursuer 1 drives from
    0.22 m to 0.19 m of it, still 0.34 m from the evader (no capture at 0.3 m)."""
    env = kinematic_env(3, **settings)
    env.reset(seed=0, options={"pursuers": [[1.8, 3.45], [1.8, 3.23], [0.6, 0.6]], "evader": [1.8, 3.6]})
    _, _, _, _, info = env.step(np.zeros(3, dtype=int), {0: STILL, 1: STILL, 2: STILL, "evader": STILL})
    assert info["newly_captured"].tolist() == [True, False, False] and not info["collided"].any()
    return env


def test_captured_pursuers_are_teammates_to_collide_with_by_default():
    _, _, terminated, _, info = passing_env().step(np.zeros(3, dtype=int), {1: (0, 1), 2: STILL})
    assert info["outcome"] == "collision" and terminated
    np.testing.assert_array_equal(info["collided"], [False, True, False])


def test_captured_passable_leaves_them_out_of_the_teammate_test():
    env = passing_env(collisions=CollisionRules(captured_passable=True))
    obs, _, terminated, _, info = env.step(np.zeros(3, dtype=int), {1: (0, 1), 2: STILL})
    assert info["outcome"] is None and not terminated and not info["collided"].any()
    assert info["reward_terms"]["teammate"][1] == 0.0
    # Still an obstacle point for pursuer 1, 0.19 m away.
    np.testing.assert_allclose(env.snapshot().nearest_obstacle_points[1], [1.8, 3.45], atol=1e-12)
    assert obs[1, 0] == pytest.approx(0.19 / 5.0, abs=1e-6)
