"""The variant that can see and choose (issue 28): the side actions, the scan layout, the
teammate encoder's symmetry, and training it on generated arenas."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dacoop.control.policy import NumpyWeights, QNetwork, load_policy
from dacoop.learning.runs import RECIPES, TrainConfig
from dacoop.learning.train import train
from dacoop.sim.env import PursuitEnv
from dacoop.sim.forces import decide
from dacoop.sim.observation import LAYOUTS, observation_size
from dacoop.sim.params import ApfParams, action_count

# A pursuer at the origin heading +y, the evader ahead on +x, an obstacle point 0.25 m along +x:
# the sum F_a + F_r points back from the evader, so the wall-following rule fires. F_r points
# along -x; R90 F_r along -y. The rule takes the normal on the heading's side: +y.
WALL_CASE = dict(zs=[0j], hs=[1j], z_evader=2 + 0j, zo=[0.25 + 0j], etas=[0.3], lams=[0.5], params=ApfParams())


def test_the_side_choice_overrides_the_rule_only_when_asked():
    def heading(sides, zo=WALL_CASE["zo"]):
        return decide(**{**WALL_CASE, "zo": zo}, sides=sides)[0]

    assert heading(None).wall_following and heading(None).heading == 1j  # the rule: +y
    assert heading([0]).heading == 1j  # side 0 is the rule
    assert heading([1]).heading == -1j  # left: R90 F_r, the obstacle on the pursuer's left
    assert heading([-1]).heading == 1j  # right
    # Where the rule does not wall-follow (the obstacle behind), no side changes anything.
    for sides in (None, [1], [-1]):
        assert not heading(sides, zo=[-0.25 + 0j]).wall_following
        assert heading(sides, zo=[-0.25 + 0j]).heading == 1 + 0j


def test_side_actions_are_the_pairs_three_times_with_a_side_each():
    env = PursuitEnv("training", 3, action_space="dacoop-side")
    assert env.n_actions == action_count("dacoop-side") == 72
    env.reset(seed=0)
    assert env.lookahead().headings.shape == (72, 3)
    with pytest.raises(ValueError, match=r"actions must be in 0..71"):
        env.step(np.array([0, 0, 72]))
    # From the start nobody wall-follows: pair k plays the same whatever its side.
    steps = []
    for base in (0, 24, 48):
        env.reset(seed=0)
        obs, *_ = env.step(np.array([base + 5] * 3))
        steps.append(obs)
    np.testing.assert_array_equal(steps[0], steps[1])
    np.testing.assert_array_equal(steps[0], steps[2])


@pytest.mark.parametrize("n", [3, 6])
def test_the_scan_layout_adds_the_scan_and_the_team_size(n):
    paper = PursuitEnv("training", n).reset(seed=4)[0]
    env = PursuitEnv("training", n, observation="scan")
    scan = env.reset(seed=4)[0]
    assert scan.shape == (n, observation_size(n, "scan")) == (n, 22 + 2 * (n - 1))
    np.testing.assert_array_equal(scan[:, :5], paper[:, :5])
    np.testing.assert_array_equal(scan[:, 22:], paper[:, 5:])
    assert ((scan[:, 5:21] > 0) & (scan[:, 5:21] <= 1)).all()
    np.testing.assert_allclose(scan[:, 21], (n - 1) / 5)
    # Everybody starts in the spawn row facing +y: ray 8 looks straight back, to the wall y = 0.
    y = env.physics.positions[:n, 1]
    np.testing.assert_allclose(scan[:, 5 + 8], y / 2.0, rtol=1e-6)


def test_the_teammate_encoder_does_not_see_the_teammates_order():
    torch.manual_seed(0)
    net = QNetwork(72, LAYOUTS["scan"].n_local)
    obs = torch.rand(4, observation_size(6, "scan"))
    slots = obs[:, 22:].reshape(4, 5, 2)
    permuted = torch.cat([obs[:, :22], slots[:, [3, 0, 4, 2, 1]].reshape(4, 10)], dim=1)
    with torch.no_grad():
        torch.testing.assert_close(net(permuted), net(obs))
    numpy = NumpyWeights.of(net)
    np.testing.assert_allclose(numpy.forward(permuted.numpy()), numpy.forward(obs.numpy()), atol=1e-5)


def test_a_generalist_run_trains_on_generated_arenas_and_its_policy_loads_with_its_layout(tmp_path):
    recipe = RECIPES["smoke"]
    config = TrainConfig(out=str(tmp_path / "run"), recipe=recipe.__class__(**{**recipe.__dict__, "episodes": 4}),
                         action_space="dacoop-side", observation="scan", teams=(3, 5), generated_arenas=3,
                         checkpoint_every=4, eval_episodes=2)
    run = train(config, progress=False, compile=False)
    policy = load_policy(run / "best.pt", expect="dacoop-side")
    assert policy.metadata.layout_version == "dacoop-scan-v1" and policy.metadata.arena == "generated"
    assert policy.network.n_actions == 72
    evals = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if '"eval"' in line]
    assert len(evals) == 1 and sum(evals[0]["eval"][k] for k in ("success", "collision", "timeout")) == pytest.approx(1)
    # In the paper's environment the policy refuses to play, naming both layouts.
    from dacoop.control.policy import CheckpointMismatch, PolicyController

    env = PursuitEnv("training", 3, action_space="dacoop-side")
    obs, _ = env.reset(seed=0)
    with pytest.raises(CheckpointMismatch, match="reads observation layout dacoop-scan-v1, the environment gives dacoop-obs-v1"):
        PolicyController(policy).step(env, obs)
