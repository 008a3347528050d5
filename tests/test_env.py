"""The environment: episode rules, capture, collisions, virtual obstacles, determinism."""

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.sim.params import N_ACTIONS
from tests.conftest import make_arena

STILL = (0.0, 0.0)


def held(env, steps, overrides, actions=None):
    """Step with overrides for every agent named; returns the last step's result."""
    actions = np.zeros(env.n, dtype=int) if actions is None else actions
    for _ in range(steps):
        out = env.step(actions, overrides)
    return out


def test_reset_spawns_a_row_facing_up():
    env = PursuitEnv("training", n_pursuers=3)
    obs, info = env.reset(seed=3)
    assert obs.shape == (3, 9) and obs.dtype == np.float32
    snap = env.snapshot()
    p = snap.pursuer_positions
    np.testing.assert_allclose(np.diff(p[:, 0]), [0.4, 0.4])
    np.testing.assert_allclose(p[:, 1], p[0, 1])
    assert 0.2 <= p[0, 0] <= 2.6 and 0.2 <= p[0, 1] <= 0.8
    assert 0.2 <= snap.evader_position[0] <= 3.4 and 4.2 <= snap.evader_position[1] <= 4.8
    np.testing.assert_array_equal(snap.pursuer_headings, [[0, 1]] * 3)
    assert info["outcome"] is None


def test_capture_at_0_2_then_0_3_and_virtual_obstacle():
    env = PursuitEnv(make_arena(), n_pursuers=2)
    evader = np.array([1.8, 2.5])
    env.reset(seed=0, options={"pursuers": [[1.8, 2.28], [2.15, 2.5]], "evader": evader})
    # Step 1: pursuer 0 closes from 0.22 m to 0.19 m: captured at 0.2 m. Pursuer 1: 0.35 -> 0.32 m.
    obs, rewards, terminated, truncated, info = env.step(
        np.zeros(2, dtype=int), {0: (0, 1), 1: (-1, 0), "evader": STILL})
    np.testing.assert_array_equal(info["newly_captured"], [True, False])
    assert rewards[0] == 20.0 and not terminated
    assert env.capture_distance_m == 0.3
    snap = env.snapshot()
    np.testing.assert_allclose(snap.virtual_obstacles, [[1.8, 2.31]], atol=1e-6)
    # The captured pursuer is the nearest obstacle point of pursuer 1, at hypot(0.32, 0.19) m.
    np.testing.assert_allclose(snap.nearest_obstacle_points[1], [1.8, 2.31], atol=1e-6)
    assert obs[1, 0] == pytest.approx(np.hypot(0.32, 0.19) / 5.0, abs=1e-5)
    assert obs[1, 4] == 1.0
    # Step 2: pursuer 1 reaches 0.29 m, which counts now. The evader has stopped for good.
    obs, rewards, terminated, truncated, info = env.step(np.zeros(2, dtype=int), {1: (-1, 0)})
    np.testing.assert_array_equal(info["newly_captured"], [False, True])
    assert info["outcome"] == "success" and terminated and not truncated
    np.testing.assert_array_equal(info["active"], [False, True])
    np.testing.assert_allclose(env.snapshot().evader_position, evader, atol=1e-9)
    assert rewards[0] == 0.0


def test_a_captured_pursuer_stays_an_obstacle_point_on_every_later_step():
    # Three pursuers: 0 captures in step 1; 2 heads away from it and stays its nearest obstacle
    # point on every step after (the real obstacles are more than 1 m away in this arena).
    env = PursuitEnv(make_arena(), n_pursuers=3)
    env.reset(seed=0, options={"pursuers": [[1.8, 2.28], [0.6, 0.6], [2.3, 2.5]], "evader": [1.8, 2.5]})
    env.step(np.zeros(3, dtype=int), {0: (0, 1), 1: STILL, 2: (1, 0), "evader": STILL})
    for k in range(5):
        obs, *_ = env.step(np.zeros(3, dtype=int), {1: STILL, 2: (1, 0)})
        x2 = 2.3 + 0.03 * (k + 2)
        np.testing.assert_allclose(env.snapshot().nearest_obstacle_points[2], [1.8, 2.31], atol=1e-6)
        assert obs[2, 0] == pytest.approx(np.hypot(x2 - 1.8, 2.5 - 2.31) / 5.0, abs=1e-5)


def test_no_capture_at_0_29_before_the_first():
    env = PursuitEnv(make_arena(), n_pursuers=1)
    env.reset(seed=0, options={"pursuers": [[1.8, 2.18]], "evader": [1.8, 2.5]})
    _, _, terminated, _, info = env.step(np.zeros(1, dtype=int), {0: (0, 1), "evader": STILL})
    assert not info["newly_captured"][0] and not terminated  # 0.29 m > 0.2 m


def test_timeout_at_step_1000():
    env = PursuitEnv(make_arena(), n_pursuers=2)
    env.reset(seed=0, options={"pursuers": [[0.5, 0.5], [0.9, 0.5]], "evader": [1.8, 4.5]})
    still = {0: STILL, 1: STILL, "evader": STILL}
    _, _, terminated, truncated, info = held(env, 999, still)
    assert not truncated and info["outcome"] is None
    _, _, terminated, truncated, info = env.step(np.zeros(2, dtype=int), still)
    assert truncated and not terminated and info["outcome"] == "timeout" and info["step"] == 1000
    with pytest.raises(RuntimeError, match="ended"):
        env.step(np.zeros(2, dtype=int))


def test_eval_collision_ends_the_episode():
    env = PursuitEnv(make_arena(), n_pursuers=1, mode="eval")
    env.reset(seed=0, options={"pursuers": [[0.2, 0.5]], "evader": [1.8, 4.5]})
    for _ in range(10):
        _, rewards, terminated, _, info = env.step(np.zeros(1, dtype=int), {0: (-1, 0), "evader": STILL})
        if terminated:
            break
    assert info["outcome"] == "collision"
    assert info["reward_terms"]["obstacle"][0] == -20.0
    assert env.snapshot().collided[0]


def test_train_collision_sends_the_pursuer_back_to_its_spawn():
    env = PursuitEnv(make_arena(), n_pursuers=2, mode="train")
    env.reset(seed=0, options={"pursuers": [[0.2, 0.5], [1.5, 0.5]], "evader": [1.8, 4.5]})
    for _ in range(10):
        _, rewards, terminated, _, info = env.step(np.zeros(2, dtype=int), {0: (-1, 0), 1: (1, 0), "evader": STILL})
        if info["collided"][0]:
            break
    assert info["collided"][0] and not terminated and info["outcome"] is None
    assert rewards[0] <= -20.0
    np.testing.assert_allclose(env.snapshot().pursuer_positions[0], [0.2, 0.5])


def test_teammate_collision_in_eval():
    env = PursuitEnv(make_arena(), n_pursuers=2, mode="eval")
    env.reset(seed=0, options={"pursuers": [[1.0, 1.0], [1.3, 1.0]], "evader": [1.8, 4.5]})
    out = held(env, 1, {0: (1, 0), 1: (-1, 0), "evader": STILL})
    assert out[4]["outcome"] is None  # 0.3 m apart -> 0.24 m
    out = held(env, 1, {0: (1, 0), 1: (-1, 0), "evader": STILL})
    assert out[4]["outcome"] == "collision"  # 0.18 m: they touch
    np.testing.assert_array_equal(out[4]["reward_terms"]["teammate"], [-20.0, -20.0])


def test_heading_action_space_turns_from_the_heading_and_rewards_approach():
    env = PursuitEnv(make_arena(), n_pursuers=1, action_space="heading")
    env.reset(seed=0, options={"pursuers": [[1.8, 1.0]], "evader": [1.8, 4.0]})
    # Action 0 keeps the heading: straight up (+y, the start), toward the evader (held still).
    _, rewards, _, _, info = env.step(np.array([0]), {"evader": STILL})
    np.testing.assert_allclose(env.snapshot().pursuer_positions[0], [1.8, 1.03], atol=1e-9)
    assert info["reward_terms"]["approach"][0] == pytest.approx(0.03 * 5.0)
    assert info["reward_terms"]["turn"][0] == 0.0
    # Action 2 turns 30 degrees to the left (no penalty), twice: 60 degrees from +y.
    env.step(np.array([2]), {"evader": STILL})
    _, _, _, _, info = env.step(np.array([2]), {"evader": STILL})
    np.testing.assert_allclose(env.snapshot().pursuer_headings[0], [-np.sin(np.pi / 3), np.cos(np.pi / 3)], atol=1e-12)
    assert info["reward_terms"]["turn"][0] == 0.0
    # Action 18 (270 degrees) is a 90-degree turn to the right: penalised.
    _, _, _, _, info = env.step(np.array([18]), {"evader": STILL})
    np.testing.assert_allclose(env.snapshot().pursuer_headings[0], [np.cos(np.pi / 3), np.sin(np.pi / 3)], atol=1e-12)  # 150 - 90 degrees from +x
    assert info["reward_terms"]["turn"][0] == -5.0


def test_snapshot_records_the_decision():
    env = PursuitEnv("training", n_pursuers=3)
    env.reset(seed=1)
    env.step(np.array([10, 10, 10]))  # eta 0.15, lambda 0.25
    snap = env.snapshot()
    np.testing.assert_allclose(snap.eta, 0.15)
    np.testing.assert_allclose(snap.lam, 0.25)
    norms = np.linalg.norm(snap.F_a, axis=1)
    np.testing.assert_allclose(norms, 1.0)
    assert snap.evader_mode in ("zigzag", "flee", "wall-follow", "slip")
    assert snap.step == 1 and snap.time_s == pytest.approx(0.1)


def test_bad_actions_are_refused():
    env = PursuitEnv("training", n_pursuers=3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, dtype=int))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 integers"):
        env.step(np.zeros(2, dtype=int))
    with pytest.raises(ValueError, match="0..23"):
        env.step(np.array([0, 1, N_ACTIONS]))
    with pytest.raises(ValueError, match="override"):
        env.step(np.zeros(3, dtype=int), {7: (1, 0)})


def trajectory(seed, steps=1000, env=None):
    env = env or PursuitEnv("training", n_pursuers=3, mode="train")
    env.reset(seed=seed)
    actions = np.random.default_rng(123)
    out = []
    for _ in range(steps):
        obs, rewards, terminated, truncated, _ = env.step(actions.integers(0, N_ACTIONS, 3))
        out.append(np.concatenate([env.physics.positions.ravel(), obs.ravel(), rewards]))
        if terminated or truncated:
            break
    return np.array(out)


def test_same_seed_same_actions_bit_identical_and_seeds_differ():
    a, b = trajectory(5), trajectory(5)
    assert a.shape == b.shape and a.shape[0] > 100
    assert np.array_equal(a, b)
    c = trajectory(6)
    assert not (a.shape == c.shape and np.array_equal(a, c))


def test_an_episode_does_not_depend_on_the_ones_before_it():
    # Random-action episodes end with robots against walls and teammates; seed 4, after
    # seeds 0-3, is one that a body's leftover contact correction used to change.
    env = PursuitEnv("training", n_pursuers=3, mode="train")
    for seed in range(4):
        trajectory(seed, steps=400, env=env)
    assert np.array_equal(trajectory(4, steps=400, env=env), trajectory(4, steps=400))


def test_too_many_pursuers_for_the_row():
    with pytest.raises(ValueError, match="pursuers"):
        PursuitEnv("training", n_pursuers=12)


def test_two_obstacles_in_range_the_nearest_one_pushes():
    # Pursuer at (0.995, 1.5) between a box top 0.3 m below (centre distance) and a circle 0.805 m
    # right. 0.995 = 0.5 + 45 x 0.011 is the x of one of the box's sample points (spec section 1).
    arena = make_arena([{"type": "box", "x_m": [0.5, 1.5], "y_m": [1.0, 1.2]},
                        {"type": "circle", "center_m": [1.8, 1.5], "radius_m": 0.2}])
    env = PursuitEnv(arena, n_pursuers=1)
    env.reset(seed=0, options={"pursuers": [[0.995, 1.5]], "evader": [1.0, 4.5]})
    env.step(np.array([8]), {"evader": STILL})  # eta 0.15, lambda 0.03
    snap = env.snapshot()
    # The decision used the box's nearest sample (0.995, 1.2): F_r = 0.15 (1/0.2 - 1/0.8) / 0.2^2 = 14.0625, straight up.
    np.testing.assert_allclose(snap.F_r[0], [0.0, 14.0625], atol=1e-9)


def test_captured_teammate_repels_as_an_obstacle():
    env = PursuitEnv(make_arena(), n_pursuers=2)
    env.reset(seed=0, options={"pursuers": [[1.8, 2.28], [2.3, 2.28]], "evader": [1.8, 2.5]})
    env.step(np.zeros(2, dtype=int), {0: (0, 1), 1: STILL, "evader": STILL})  # pursuer 0 captures
    env.step(np.array([0, 16]), {0: STILL, "evader": STILL})  # pursuer 1: eta 0.3
    snap = env.snapshot()
    # Pursuer 1 was 0.5 m right of the captured pursuer at (1.8, 2.31) (less its small y offset):
    # F_r points away from it, along +x mostly, with magnitude 0.3 (1/s - 1/0.8) / s^2, s = d - 0.1.
    d = np.hypot(0.5, 0.03)
    s = d - 0.1
    expected = 0.3 * (1 / s - 1 / 0.8) / s**2 * np.array([0.5, -0.03]) / d
    np.testing.assert_allclose(snap.F_r[1], expected, rtol=1e-6)
