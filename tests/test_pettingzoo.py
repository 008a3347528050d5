"""The PettingZoo adapter passes PettingZoo's own conformance test."""

import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test  # noqa: E402

from dacoop.sim.pettingzoo_env import PursuitParallelEnv  # noqa: E402


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_parallel_api(mode):
    parallel_api_test(PursuitParallelEnv(arena="training", n_pursuers=3, mode=mode), num_cycles=1000)


def test_agents_leave_when_they_capture():
    env = PursuitParallelEnv(arena="training", n_pursuers=2)
    obs, _ = env.reset(seed=0, options={"pursuers": [[1.8, 2.0], [2.2, 2.0]], "evader": [1.8, 2.18]})
    _, rewards, terminated, truncated, _ = env.step({"pursuer_0": 0, "pursuer_1": 0})
    assert terminated["pursuer_0"] and rewards["pursuer_0"] == 20.0
    assert env.agents == ["pursuer_1"]
