"""Prioritised experience replay (spec section 7), numpy only.

A ring of fixed capacity holds transitions (obs, action, reward, next_obs, done) in
preallocated arrays. Transitions are drawn with probability P(i) = p_i / sum p, where
p_i = (|TD_i| + 0.01) ** alpha, by stratified sampling: the priority mass is cut into
batch_size equal strata and one transition is drawn in each. Importance weights
(N P(i)) ** -beta are divided by the batch's largest. New transitions enter at the largest
priority seen so far, so each is replayed at least about once before its TD error is known.

The priority sums live in a 32-ary sum tree, one flat array per level, whose top level
(at most 1024 nodes) is searched whole. Every step of a sample or an update handles the
whole batch at once, level by level (a million transitions: a top of 977 nodes, then
two levels down), so no Python loop runs over transitions.

    replay = PrioritizedReplay(obs_size=9, capacity=1000)
    replay.add_batch(obs, actions, rewards, next_obs, dones)
    indices, batch, weights = replay.sample(128, beta=0.4, rng=np.random.default_rng(0))
    replay.update_priorities(indices, td_errors)
"""

from __future__ import annotations

import os
import zipfile
from typing import NamedTuple

import numpy as np

from dacoop.files import atomic_file, check_regular_file

BRANCHING = 32
"""Children per sum-tree node."""
TOP_SIZE = 1024
"""The tree stops growing upwards once a level is this small: that level is searched whole."""

REPLAY_FORMAT = 1


class Batch(NamedTuple):
    """Transitions as arrays with one row per transition."""

    obs: np.ndarray
    """(B, D) float32"""
    actions: np.ndarray
    """(B,) int64"""
    rewards: np.ndarray
    """(B,) float32; with n-step learning, the discounted n-step return"""
    next_obs: np.ndarray
    """(B, D) float32"""
    dones: np.ndarray
    """(B,) float32, 1.0 for a capture only (a time-out is not terminal)"""


class SumTree:
    """Leaf values in levels[0] and sums of BRANCHING consecutive nodes in each level above,
    up to a top level of at most TOP_SIZE nodes (levels[-1]).

    Levels are padded with zeros to a multiple of BRANCHING, so the children of node j of
    level l + 1 are levels[l][j * BRANCHING : (j + 1) * BRANCHING].
    """

    def __init__(self, size: int):
        padded = -(-size // BRANCHING) * BRANCHING
        self.levels = [np.zeros(padded)]
        while padded > TOP_SIZE:
            padded = -(-padded // BRANCHING**2) * BRANCHING
            self.levels.append(np.zeros(padded))

    @property
    def total(self) -> float:
        return float(self.levels[-1].sum())

    @property
    def leaves(self) -> np.ndarray:
        return self.levels[0]

    def set(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves and recompute the sums above them (whole sums, so no drift builds up)."""
        self.levels[0][indices] = values
        # Repeated parents are recomputed twice with the same result: cheaper than np.unique.
        for child, parent in zip(self.levels[:-1], self.levels[1:]):
            indices = indices // BRANCHING
            parent[indices] = child.reshape(-1, BRANCHING)[indices].sum(axis=1)

    def rebuild(self) -> None:
        """Recompute every sum from the leaves."""
        for child, parent in zip(self.levels[:-1], self.levels[1:]):
            sums = child.reshape(-1, BRANCHING).sum(axis=1)
            parent[: len(sums)] = sums

    def find(self, fractions: np.ndarray) -> np.ndarray:
        """Leaf index holding each fraction in [0, 1) of the total mass.

        Each step concatenates the children of all current nodes into one sequential cumsum
        (non-decreasing, flat where a child is zero) and finds every target in it with one
        searchsorted; a target kept below its node's end always lands on a child with mass.
        """
        top = self.levels[-1]
        cum = _cumsum0(top)
        t = np.minimum(fractions * cum[-1], np.nextafter(cum[-1], 0.0))
        nodes = np.searchsorted(cum, t, side="right") - 1
        t -= cum[nodes]
        row_offsets = np.arange(len(fractions)) * BRANCHING
        for child in reversed(self.levels[:-1]):
            cum = _cumsum0(child.reshape(-1, BRANCHING)[nodes])
            starts, ends = cum[:-1:BRANCHING], cum[BRANCHING::BRANCHING]
            t = np.minimum(starts + t, np.nextafter(ends, 0.0))
            flat = np.searchsorted(cum, t, side="right") - 1
            t -= cum[flat]
            nodes = nodes * BRANCHING + (flat - row_offsets)
        return nodes


def _cumsum0(values: np.ndarray) -> np.ndarray:
    """0 followed by the running sums of values (flattened), in float64."""
    cum = np.empty(values.size + 1)
    cum[0] = 0.0
    np.cumsum(values, out=cum[1:])
    return cum


class PrioritizedReplay:
    """Fixed-capacity prioritised replay of transitions with observations of width obs_size."""

    def __init__(
        self,
        obs_size: int,
        capacity: int = 1_000_000,
        alpha: float = 0.6,
        priority_offset: float = 0.01,
    ):
        if obs_size < 1 or capacity < 1:
            raise ValueError(f"obs_size and capacity must be positive, got {obs_size}, {capacity}")
        self.obs_size = obs_size
        self.capacity = capacity
        self.alpha = alpha
        self.priority_offset = priority_offset
        # One row per transition, so that a sample gathers each transition's numbers in one
        # read (one or two cache lines, where five arrays cost five); the fields are views.
        # An action index is exact in float32 (below 2 ** 24).
        d = obs_size
        self._rows = np.zeros((capacity, 2 * d + 3), dtype=np.float32)
        self.obs, self.next_obs = self._rows[:, :d], self._rows[:, d : 2 * d]
        self.actions, self.rewards, self.dones = (self._rows[:, 2 * d + k] for k in range(3))
        self.tree = SumTree(capacity)
        self.max_priority = 1.0
        self.position = 0
        """Where the next transition goes."""
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add_batch(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """Append n transitions (rows), overwriting the oldest once full."""
        obs = np.asarray(obs, dtype=np.float32)
        next_obs = np.asarray(next_obs, dtype=np.float32)
        actions, rewards, dones = np.asarray(actions), np.asarray(rewards), np.asarray(dones)
        n = len(obs)
        for name, value, shape in (
            ("obs", obs, (n, self.obs_size)),
            ("next_obs", next_obs, (n, self.obs_size)),
            ("actions", actions, (n,)),
            ("rewards", rewards, (n,)),
            ("dones", dones, (n,)),
        ):
            if value.shape != shape:
                raise ValueError(f"add_batch: {name} has shape {value.shape}, expected {shape}")
        if n == 0:
            return
        keep = slice(max(0, n - self.capacity), n)  # more than capacity: only the newest fit
        indices = (self.position + np.arange(n)[keep]) % self.capacity
        self.obs[indices] = obs[keep]
        self.next_obs[indices] = next_obs[keep]
        self.actions[indices] = actions[keep]
        self.rewards[indices] = rewards[keep]
        self.dones[indices] = dones[keep]
        self.tree.set(indices, np.full(len(indices), self.max_priority))
        self.position = (self.position + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(
        self, batch_size: int, beta: float, rng: np.random.Generator
    ) -> tuple[np.ndarray, Batch, np.ndarray]:
        """(indices (B,), transitions, importance weights (B,) float32 with max 1).

        Sample i is drawn from the i-th of batch_size equal strata of the priority mass.
        """
        if self.size == 0:
            raise ValueError("sample: the replay is empty")
        fractions = (np.arange(batch_size) + rng.random(batch_size)) / batch_size
        indices = self.tree.find(fractions)  # only filled slots have mass
        probabilities = self.tree.leaves[indices] / self.tree.total
        weights = (self.size * probabilities) ** -beta
        weights = (weights / weights.max()).astype(np.float32)
        rows = self._rows[indices]
        d = self.obs_size
        actions, rewards, dones = rows[:, 2 * d].astype(np.int64), rows[:, 2 * d + 1], rows[:, 2 * d + 2]
        batch = Batch(rows[:, :d], actions, rewards, rows[:, d : 2 * d], dones)
        return indices, batch, weights

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set the priorities of sampled transitions to (|TD| + offset) ** alpha."""
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size and (indices.min() < 0 or indices.max() >= self.size):
            raise ValueError(f"update_priorities: indices must be in 0..{self.size - 1}")
        priorities = (np.abs(np.asarray(td_errors, dtype=np.float64)) + self.priority_offset) ** self.alpha
        self.tree.set(indices, priorities)
        self.max_priority = max(self.max_priority, float(priorities.max(initial=0.0)))

    def priorities(self) -> np.ndarray:
        """Priorities of the stored transitions, in storage order (a copy)."""
        return self.tree.leaves[: self.size].copy()

    def save(self, path: str | os.PathLike) -> None:
        """Write the filled part and the ring's state to one .npz file, atomically."""
        n = self.size
        with atomic_file(path) as f:
            np.savez(
                f,
                format=REPLAY_FORMAT,
                capacity=self.capacity,
                alpha=self.alpha,
                priority_offset=self.priority_offset,
                max_priority=self.max_priority,
                position=self.position,
                obs=self.obs[:n],
                actions=self.actions[:n].astype(np.int64),
                rewards=self.rewards[:n],
                next_obs=self.next_obs[:n],
                dones=self.dones[:n],
                priorities=self.tree.leaves[:n],
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> PrioritizedReplay:
        """A replay as save() left it: same contents, priorities and ring position.
        A file that is not one (truncated, another format) gives a ValueError naming it."""
        check_regular_file(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if int(data["format"]) != REPLAY_FORMAT:
                    raise ValueError(f"replay format {int(data['format'])}, this code reads {REPLAY_FORMAT}")
                obs = data["obs"]
                replay = cls(
                    obs_size=obs.shape[1],
                    capacity=int(data["capacity"]),
                    alpha=float(data["alpha"]),
                    priority_offset=float(data["priority_offset"]),
                )
                n = len(obs)
                replay.obs[:n] = obs
                replay.next_obs[:n] = data["next_obs"]
                replay.actions[:n] = data["actions"]
                replay.rewards[:n] = data["rewards"]
                replay.dones[:n] = data["dones"]
                replay.tree.leaves[:n] = data["priorities"]
                replay.tree.rebuild()
                replay.max_priority = float(data["max_priority"])
                replay.position = int(data["position"])
                replay.size = n
        except (OSError, EOFError, KeyError, IndexError, TypeError, ValueError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path}: not a whole replay file ({type(error).__name__}: {error})") from None
        return replay
