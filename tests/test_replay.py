"""Prioritised replay: sampling frequencies, stratification, importance weights, the ring, save/load."""

from __future__ import annotations

import numpy as np
import pytest

from dacoop.learning.replay import PrioritizedReplay, SumTree


def filled(n: int, capacity: int | None = None, width: int = 3, **kwargs) -> PrioritizedReplay:
    """A replay holding n transitions whose obs[:, 0] and reward are their insertion number."""
    replay = PrioritizedReplay(width, capacity or n, **kwargs)
    ids = np.arange(n, dtype=np.float32)
    obs = np.repeat(ids[:, None], width, axis=1)
    replay.add_batch(obs, np.arange(n) % 24, ids, obs + 0.5, np.zeros(n))
    return replay


def test_priority_is_abs_td_plus_offset_to_the_alpha():
    replay = filled(4)
    # (|-0.99| + 0.01)^0.6 = 1; (31.99 + 0.01)^0.6 = 32^0.6 = 2^3 = 8; 243^0.6 = 3^3 = 27.
    replay.update_priorities(np.arange(3), np.array([-0.99, 31.99, 242.99]))
    np.testing.assert_allclose(replay.priorities()[:3], [1.0, 8.0, 27.0], rtol=1e-12)
    assert replay.max_priority == pytest.approx(27.0)


def test_new_transitions_enter_at_the_largest_priority_seen():
    replay = filled(3, capacity=10)
    np.testing.assert_array_equal(replay.priorities(), [1.0, 1.0, 1.0])  # nothing seen yet: 1
    replay.update_priorities(np.array([0, 1]), np.array([31.99, 0.0]))  # priorities 8 and 0.01^0.6
    replay.update_priorities(np.array([0]), np.array([-0.99]))  # the 8 is gone, but it was seen
    replay.add_batch(np.zeros((2, 3)), np.zeros(2, int), np.zeros(2), np.zeros((2, 3)), np.zeros(2))
    np.testing.assert_allclose(replay.priorities()[3:], [8.0, 8.0])


def test_sampling_frequencies_match_priorities():
    replay = filled(8)
    td = np.array([0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 13.0])
    replay.update_priorities(np.arange(8), td)
    expected = (td + 0.01) ** 0.6 / ((td + 0.01) ** 0.6).sum()
    rng = np.random.default_rng(7)
    counts = np.zeros(8)
    for _ in range(1000):
        indices, _, _ = replay.sample(200, 0.4, rng)
        counts += np.bincount(indices, minlength=8)
    n = counts.sum()
    assert n == 200_000
    # Stratification makes the counts less spread than multinomial, so the multinomial
    # chi-square bound (7 degrees of freedom, p = 0.001: 24.3) is a loose one.
    chi_square = ((counts - n * expected) ** 2 / (n * expected)).sum()
    assert chi_square < 24.3
    np.testing.assert_allclose(counts / n, expected, atol=0.002)


def test_frequencies_on_a_deep_partly_filled_tree():
    replay = filled(33_000, capacity=50_000, width=2)
    assert len(replay.tree.levels) == 3  # 50,016 leaves -> 1,568 -> 64
    rng = np.random.default_rng(3)
    replay.update_priorities(np.arange(33_000), rng.exponential(size=33_000))
    p = replay.priorities()
    counts = np.zeros(33_000)
    for _ in range(400):
        indices, batch, _ = replay.sample(256, 1.0, rng)
        assert indices.max() < 33_000  # never the empty slots
        np.testing.assert_array_equal(batch.obs[:, 0], indices)  # rows match their indices
        counts += np.bincount(indices, minlength=33_000)
    # Ten blocks of 3,300 transitions: each block's share of draws is its share of mass.
    block_share = counts.reshape(10, -1).sum(axis=1) / counts.sum()
    np.testing.assert_allclose(block_share, p.reshape(10, -1).sum(axis=1) / p.sum(), atol=0.004)


def test_each_stratum_gets_one_sample():
    replay = filled(8)
    td = np.array([0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 13.0])
    replay.update_priorities(np.arange(8), td)
    p = replay.priorities()
    upper = np.cumsum(p)
    lower = upper - p
    edges = np.linspace(0.0, p.sum(), 65)
    rng = np.random.default_rng(1)
    for _ in range(50):
        indices, _, _ = replay.sample(64, 0.4, rng)
        # Sample i's mass interval [lower, upper) meets stratum i = [edges[i], edges[i+1]).
        assert np.all(lower[indices] < edges[1:]) and np.all(upper[indices] > edges[:-1])


def test_equal_priorities_and_one_stratum_per_item_draw_each_item_once():
    replay = filled(10)
    indices, batch, weights = replay.sample(10, 0.7, np.random.default_rng(0))
    np.testing.assert_array_equal(indices, np.arange(10))
    np.testing.assert_array_equal(weights, np.ones(10))
    np.testing.assert_array_equal(batch.rewards, np.arange(10))


def test_importance_weights_hand_computed():
    replay = filled(4, alpha=1.0, priority_offset=0.0)
    replay.update_priorities(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    # P = [0.1, 0.2, 0.3, 0.4], N = 4, beta = 0.5: (N P)^-beta = 0.4^-0.5, 0.8^-0.5, 1.2^-0.5, 1.6^-0.5
    raw = np.array([1.5811388, 1.1180340, 0.9128709, 0.7905694])
    rng = np.random.default_rng(5)
    seen = set()
    for _ in range(20):
        indices, _, weights = replay.sample(4, 0.5, rng)
        np.testing.assert_allclose(weights, raw[indices] / raw[indices].max(), rtol=1e-6)
        assert weights.dtype == np.float32 and weights.max() == 1.0
        seen.add(tuple(indices))
    assert len(seen) > 1  # the check ran over different batches


def test_ring_overwrites_the_oldest():
    replay = PrioritizedReplay(2, capacity=4)
    for start in (0, 3):  # 3 transitions, then 3 more: 0, 1, 2 then 3, 4, 5 over slots 3, 0, 1
        ids = np.arange(start, start + 3, dtype=np.float32)
        replay.add_batch(np.stack([ids, ids], 1), np.zeros(3, int), ids, np.zeros((3, 2)), np.zeros(3))
    assert len(replay) == 4 and replay.position == 2
    np.testing.assert_array_equal(replay.rewards, [4.0, 5.0, 2.0, 3.0])
    replay.add_batch(np.zeros((9, 2)), np.zeros(9, int), np.arange(9.0), np.zeros((9, 2)), np.zeros(9))
    # Only the newest 4 (5..8) fit; item j goes to slot (2 + j) % 4: 5 -> 3, 6 -> 0, 7 -> 1, 8 -> 2.
    np.testing.assert_array_equal(replay.rewards, [6.0, 7.0, 8.0, 5.0])
    assert replay.position == (2 + 9) % 4


def test_add_batch_rejects_wrong_shapes():
    replay = PrioritizedReplay(9, capacity=10)
    with pytest.raises(ValueError, match=r"obs has shape \(2, 7\), expected \(2, 9\)"):
        replay.add_batch(np.zeros((2, 7)), np.zeros(2), np.zeros(2), np.zeros((2, 9)), np.zeros(2))
    with pytest.raises(ValueError, match="dones has shape"):
        replay.add_batch(np.zeros((2, 9)), np.zeros(2), np.zeros(2), np.zeros((2, 9)), np.zeros(3))
    with pytest.raises(ValueError, match="empty"):
        replay.sample(4, 0.4, np.random.default_rng(0))


def test_the_very_top_of_the_mass_lands_on_the_last_filled_leaf():
    tree = SumTree(5000)
    tree.set(np.arange(3000), np.full(3000, 0.1))
    last = tree.find(np.array([np.nextafter(1.0, 0.0), 0.0]))
    np.testing.assert_array_equal(last, [2999, 0])


def test_save_load_round_trip_is_identical(tmp_path):
    replay = filled(3000, capacity=40_000, width=9)
    rng = np.random.default_rng(11)
    replay.update_priorities(np.arange(3000), rng.normal(size=3000))
    path = tmp_path / "replay.npz"
    replay.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["replay.npz"]  # no temporary left
    loaded = PrioritizedReplay.load(path)
    assert (len(loaded), loaded.position, loaded.capacity) == (3000, 3000, 40_000)
    assert loaded.max_priority == replay.max_priority
    for name in ("obs", "next_obs", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(replay, name))
    for ours, theirs in zip(loaded.tree.levels, replay.tree.levels):
        np.testing.assert_array_equal(ours, theirs)
    a, b = np.random.default_rng(2), np.random.default_rng(2)
    for _ in range(5):
        (i1, b1, w1), (i2, b2, w2) = replay.sample(128, 0.5, a), loaded.sample(128, 0.5, b)
        np.testing.assert_array_equal(i1, i2)
        np.testing.assert_array_equal(w1, w2)
        for x, y in zip(b1, b2):
            np.testing.assert_array_equal(x, y)
        td = a.normal(size=128)
        b.normal(size=128)
        replay.update_priorities(i1, td)
        loaded.update_priorities(i2, td)
