"""A PettingZoo ``ParallelEnv`` over ``PursuitEnv``, for users of other multi-agent RL libraries.

Agents are "pursuer_0" .. "pursuer_{N-1}". A pursuer that captures is terminated (and leaves
``agents``); when the episode ends every remaining pursuer is terminated (success,
collision) or truncated (time-out). Needs the optional ``pettingzoo`` and ``gymnasium``
packages (``pip install dacoop[pettingzoo]``).

>>> env = PursuitParallelEnv(arena="training", n_pursuers=3)
>>> observations, infos = env.reset(seed=0)
>>> sorted(observations)
['pursuer_0', 'pursuer_1', 'pursuer_2']
"""

from __future__ import annotations

import functools

import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover - depends on the installation
    raise ImportError("the PettingZoo adapter needs: pip install 'dacoop[pettingzoo]'") from e

from dacoop.sim.env import PursuitEnv
from dacoop.sim.params import N_ACTIONS


class PursuitParallelEnv(ParallelEnv):
    metadata = {"name": "dacoop_pursuit_v1", "render_modes": []}

    def __init__(self, **env_kwargs):
        self.env = PursuitEnv(**env_kwargs)
        self.possible_agents = [f"pursuer_{i}" for i in range(self.env.n)]
        self.agents: list[str] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        # Distances are at most the arena diagonal / 5 m (or 2.0 for an unseen teammate); bearings lie in [-1, 1].
        return spaces.Box(-np.inf, np.inf, shape=(self.env.observation_size,), dtype=np.float32)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(N_ACTIONS)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return self._per_agent(obs, self.agents), {agent: dict(info) for agent in self.agents}

    def step(self, actions: dict[str, int]):
        live = list(self.agents)
        indices = np.zeros(self.env.n, dtype=np.int64)
        for agent, action in actions.items():
            indices[self._index[agent]] = int(action)
        obs, rewards, terminated, truncated, info = self.env.step(indices)
        captured = info["captured"]
        term = {a: bool(terminated or captured[self._index[a]]) for a in live}
        trunc = {a: bool(truncated and not term[a]) for a in live}
        self.agents = [a for a in live if not (term[a] or trunc[a])]
        infos = {a: {"outcome": info["outcome"]} for a in live}
        return (
            self._per_agent(obs, live),
            {a: float(rewards[self._index[a]]) for a in live},
            term,
            trunc,
            infos,
        )

    def _per_agent(self, obs: np.ndarray, agents: list[str]) -> dict[str, np.ndarray]:
        return {a: obs[self._index[a]] for a in agents}
