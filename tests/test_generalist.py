"""The variant that can see and choose (issue 28): the side actions, the scan layout, the
teammate encoder's symmetry, and training it on generated arenas."""

from __future__ import annotations

import dataclasses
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


def test_a_widened_policy_chooses_as_the_paper_policy_does():
    from dacoop.control.policy import SIDE_DISCOUNT, widen

    paper = load_policy("default")
    wide = widen(paper, "scan", "dacoop-side")
    assert wide.metadata.layout_version == "dacoop-scan-v1" and wide.network.n_actions == 72
    for n in (3, 6):
        obs_paper, _ = PursuitEnv("training", n).reset(seed=4)
        obs_scan, _ = PursuitEnv("training", n, observation="scan", action_space="dacoop-side").reset(seed=4)
        q, q_wide = paper.q_values(obs_paper), wide.q_values(obs_scan)
        # The 48 side actions lie SIDE_DISCOUNT below their pairs, which lowers the dueling mean
        # by 48 / 72 of it: the rule's 24 gain 2/3 SIDE_DISCOUNT, the sides lose 1/3.
        np.testing.assert_allclose(q_wide[:, :24] - q, 2 / 3 * SIDE_DISCOUNT, atol=1e-5)
        np.testing.assert_allclose(q_wide[:, 24:] - np.tile(q, 2), -SIDE_DISCOUNT / 3, atol=1e-5)
        assert np.array_equal(q_wide.argmax(axis=1), q.argmax(axis=1))


def test_widening_goes_only_from_the_paper_layout_to_the_scan_and_from_pairs_to_sides():
    from dacoop.control.policy import CheckpointMismatch, widen

    wide = widen(load_policy("default"), "scan", "dacoop-side")
    with pytest.raises(CheckpointMismatch, match="'scan'-layout policy cannot be widened to the 'paper' layout"):
        widen(wide, "paper", "dacoop-side")
    with pytest.raises(CheckpointMismatch, match="'heading' actions cannot be widened to 'dacoop-side'"):
        widen(load_policy("d3qn"), "scan", "dacoop-side")


def _generalist_config(out, **changes) -> TrainConfig:
    recipe = RECIPES["smoke"]
    return TrainConfig(out=str(out), recipe=recipe.__class__(**{**recipe.__dict__, "episodes": 4, **changes}),
                       action_space="dacoop-side", observation="scan", teams=(3, 5), generated_arenas=3,
                       checkpoint_every=4, state_every=2, eval_episodes=2)


def test_a_generalist_run_can_start_from_the_paper_policy(tmp_path):
    from dacoop.control.policy import widen

    # Learning never starts, so the run ends with the weights it began with: the widened policy's.
    config = dataclasses.replace(_generalist_config(tmp_path / "run", learning_starts=10**9), init="default")
    run = train(config, progress=False, compile=False)
    expected = widen(load_policy("default"), "scan", "dacoop-side").network.state_dict()
    saved = torch.load(run / "last.pt", weights_only=True)["network"]
    assert all(torch.equal(saved[k], expected[k]) for k in expected)


def test_a_resumed_generalist_run_plays_the_same_arenas_and_ends_with_the_same_weights(tmp_path):
    straight = train(_generalist_config(tmp_path / "a", learning_starts=200), progress=False, compile=False)
    halted = tmp_path / "b"
    train(_generalist_config(halted, learning_starts=200), progress=False, compile=False, stop_after_episodes=2)
    assert json.loads((halted / "state" / "loop.json").read_text())["episodes"] == 2
    train(_generalist_config(halted, learning_starts=200), resume=True, progress=False, compile=False)
    a, b = (json.loads((p / "state" / "loop.json").read_text()) for p in (straight, halted))
    assert a["episodes"] == b["episodes"] == 4 and a["env_steps"] == b["env_steps"]
    wa, wb = (torch.load(p / "last.pt", weights_only=True)["network"] for p in (straight, halted))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
