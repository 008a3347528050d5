"""The Q-network against hand-computed values, the numpy path against torch, acting, checkpoints."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dacoop.control.policy import (
    CheckpointMismatch,
    NumpyWeights,
    Policy,
    PolicyController,
    PolicyMetadata,
    QNetwork,
    action_table,
    average_policies,
    dueling_combine,
    load_policy,
    read_metadata,
    save_checkpoint,
)
from dacoop.sim.observation import LAYOUT_VERSION

ROOT = Path(__file__).resolve().parents[1]


def metadata(action_space: str = "dacoop") -> PolicyMetadata:
    return PolicyMetadata.create(action_space, "a", 3, "test", 100, success_rate=0.5)


def random_network(seed: int = 0, n_actions: int = 24) -> QNetwork:
    torch.manual_seed(seed)
    return QNetwork(n_actions)


def hand_network() -> QNetwork:
    """Two actions; every weight zero except the few the comments of the test follow."""
    net = QNetwork(n_actions=2)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.teammate.weight[0] = torch.tensor([1.0, 0.0])  # feature 0 = relu(slot distance)
        net.trunk.weight[0, 0] = 1.0  # h0 = relu(obstacle distance)
        net.trunk.weight[1, 5] = 1.0  # h1 = relu(mean of feature 0)
        net.advantage[0].weight[0, 0] = 1.0  # g0 = h0
        net.advantage[0].weight[1, 1] = 1.0  # g1 = h1
        net.advantage[2].weight[0, 0] = 1.0  # A0 = g0
        net.advantage[2].weight[1, 1] = 2.0  # A1 = 2 g1
        net.value[0].weight[0, :2] = 1.0  # u = h0 + h1
        net.value[2].weight[0, 0] = 0.5  # V = 0.5 u + 1
        net.value[2].bias[0] = 1.0
    return net


def test_dueling_combine_hand_values():
    q = dueling_combine(torch.tensor([[1.0], [-2.0]]), torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 3.0]]))
    # Row 0: 1 + [1, 2, 3] - 2 = [0, 1, 2]. Row 1: -2 + [0, 0, 3] - 1 = [-3, -3, 0].
    torch.testing.assert_close(q, torch.tensor([[0.0, 1.0, 2.0], [-3.0, -3.0, 0.0]]))


def test_network_hand_computed():
    net = hand_network()
    obs = torch.tensor(
        [
            # Slots (0.6, 0.1), (-0.2, 0.5): features relu(0.6) = 0.6 and relu(-0.2) = 0, mean 0.3.
            # h = (0.5, 0.3); A = (0.5, 2 * 0.3) = (0.5, 0.6), mean 0.55; V = 0.5 * 0.8 + 1 = 1.4.
            # Q = 1.4 + (0.5 - 0.55, 0.6 - 0.55) = (1.35, 1.45).
            [0.5, 0.0, 0.0, 0.0, 0.0, 0.6, 0.1, -0.2, 0.5],
            # Slots (0.2, 0.3), (0.4, 0.0): mean 0.3 again; h0 = relu(-0.5) = 0; A = (0, 0.6),
            # mean 0.3; V = 0.5 * 0.3 + 1 = 1.15; Q = 1.15 + (-0.3, 0.3) = (0.85, 1.45).
            [-0.5, 0.0, 0.0, 0.0, 0.0, 0.2, 0.3, 0.4, 0.0],
        ]
    )
    expected = torch.tensor([[1.35, 1.45], [0.85, 1.45]])
    torch.testing.assert_close(net(obs), expected)
    np.testing.assert_allclose(NumpyWeights.of(net).forward(obs.numpy()), expected.numpy(), atol=1e-6)


def test_network_alone_uses_zero_teammate_features():
    net = hand_network()
    # No slots: features 0, h = (0.5, 0); A = (0.5, 0), mean 0.25; V = 0.5 * 0.5 + 1 = 1.25.
    obs = torch.tensor([[0.5, 0.0, 0.0, 0.0, 0.0]])
    torch.testing.assert_close(net(obs), torch.tensor([[1.5, 1.0]]))
    np.testing.assert_allclose(NumpyWeights.of(net).forward(obs.numpy()), [[1.5, 1.0]], atol=1e-6)


def test_network_takes_any_team_size_and_ignores_slot_order():
    net = random_network()
    rng = np.random.default_rng(0)
    for width in (5, 7, 9, 15):
        obs = torch.from_numpy(rng.random((4, width), dtype=np.float32))
        assert net(obs).shape == (4, 24)
    obs = torch.from_numpy(rng.random((4, 11), dtype=np.float32))
    swapped = torch.cat([obs[:, :5], obs[:, 9:11], obs[:, 5:9]], dim=1)  # last slot moved first
    torch.testing.assert_close(net(swapped), net(obs))
    with pytest.raises(ValueError, match="observation width 8"):
        net(torch.zeros(2, 8))


@pytest.mark.parametrize("width", [5, 7, 9, 13])
@pytest.mark.parametrize("batch", [1, 3, 64])
def test_numpy_forward_matches_torch(width, batch):
    net = random_network(seed=width)
    obs = np.random.default_rng(batch).normal(size=(batch, width)).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(obs)).numpy()
    got = NumpyWeights.of(net).forward(obs)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)


def test_policy_acts_greedily_and_explores_with_its_rng():
    net = random_network()
    obs = np.random.default_rng(0).random((50, 9), dtype=np.float32)
    policy, torch_policy = Policy(net, metadata()), Policy(net, metadata(), backend="torch")
    greedy = policy.act(obs)
    assert greedy.shape == (50,) and greedy.dtype == np.int64
    np.testing.assert_array_equal(greedy, policy.q_values(obs).argmax(axis=1))
    np.testing.assert_array_equal(torch_policy.act(obs), greedy)
    explored = policy.act(obs, epsilon=1.0, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(explored, policy.act(obs, epsilon=1.0, rng=np.random.default_rng(4)))
    assert explored.min() >= 0 and explored.max() < 24 and len(np.unique(explored)) > 10
    with pytest.raises(ValueError, match="needs an rng"):
        policy.act(obs, epsilon=0.1)
    with pytest.raises(ValueError, match=r"obs must be \(N, D\)"):
        policy.act(obs[0])


def test_policy_controller_steps_the_env_with_greedy_actions():
    class FakeEnv:
        action_space = "dacoop"
        layout_version = LAYOUT_VERSION

        def step(self, actions, overrides=None):
            self.actions, self.overrides = actions, overrides
            return "stepped"

    policy = Policy(random_network(), metadata())
    controller, env = PolicyController(policy), FakeEnv()
    obs = np.random.default_rng(1).random((3, 9), dtype=np.float32)
    assert controller.step(env, obs, {"teleop": 1}) == "stepped"
    np.testing.assert_array_equal(env.actions, policy.act(obs))
    np.testing.assert_array_equal(controller.q_values, policy.q_values(obs))
    assert env.overrides == {"teleop": 1}
    env.action_space = "heading"
    with pytest.raises(ValueError, match="acts in action space 'dacoop', the environment in 'heading'"):
        controller.step(env, obs)
    env.action_space, env.layout_version = "dacoop", "dacoop-scan-v1"
    with pytest.raises(CheckpointMismatch, match="reads observation layout dacoop-obs-v1, the environment gives dacoop-scan-v1"):
        controller.step(env, obs)


def test_policy_refresh_takes_new_weights():
    net = random_network()
    policy = Policy(net, metadata())
    obs = np.zeros((1, 9), dtype=np.float32)
    before = policy.q_values(obs)
    with torch.no_grad():
        net.value[2].bias += 1.0
    np.testing.assert_array_equal(policy.q_values(obs), before)  # a copy until refreshed
    policy.refresh()
    np.testing.assert_allclose(policy.q_values(obs), before + 1.0, atol=1e-5)


def test_action_tables():
    dacoop = action_table("dacoop")
    assert len(dacoop) == 24 and dacoop[0] == (0.0, 0.03) and dacoop[9] == (0.15, 0.10) and dacoop[23] == (0.3, 3.0)
    heading = np.array(action_table("heading"))
    np.testing.assert_allclose(heading[6], [0.0, 1.0], atol=1e-12)  # 6 / 24 of a turn: +y
    with pytest.raises(ValueError, match="action space must be one of"):
        action_table("velocity")


def test_checkpoint_round_trip(tmp_path):
    net, md = random_network(), metadata()
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, net, md)
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]  # no temporary left
    raw = torch.load(path, weights_only=True)
    assert raw["metadata"]["layout_version"] == LAYOUT_VERSION
    assert raw["metadata"]["success_rate"] == 0.5
    policy = load_policy(path, expect="dacoop")
    assert policy.metadata == md == read_metadata(path)
    obs = np.random.default_rng(0).random((3, 9), dtype=np.float32)
    np.testing.assert_array_equal(policy.q_values(obs), Policy(net, md).q_values(obs))


def test_a_failed_save_leaves_the_old_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, random_network(0), metadata())

    def broken_save(obj, f):
        f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, random_network(1), metadata())
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]
    torch.testing.assert_close(load_policy(path).network.trunk.weight, random_network(0).trunk.weight)


def test_averaged_weights_are_the_mean_and_say_so(tmp_path):
    paths = []
    for k, (value, episodes) in enumerate(((1.0, 1500), (3.0, 2000), (5.0, 1000))):
        net = random_network()
        with torch.no_grad():
            for p in net.parameters():
                p.fill_(value)
        paths.append(tmp_path / f"ep{k}.pt")
        save_checkpoint(paths[-1], net, dataclasses.replace(metadata(), episodes=episodes))
    policy = average_policies(paths)
    assert all(torch.equal(p, torch.full_like(p, 3.0)) for p in policy.network.parameters())
    md = policy.metadata
    assert (md.episodes, md.success_rate, md.action_space) == (2000, None, "dacoop")
    assert md.recipe == "test, mean of 3 checkpoints (episodes 1000-2000)"
    assert average_policies(paths[:1]).metadata.recipe == "test, mean of 1 checkpoint (episode 1500)"


def test_averaging_two_action_spaces_is_refused(tmp_path):
    save_checkpoint(tmp_path / "a.pt", random_network(), metadata("dacoop"))
    save_checkpoint(tmp_path / "b.pt", random_network(), metadata("heading"))
    with pytest.raises(CheckpointMismatch, match=r"b.pt: action space is 'heading', .*a.pt has 'dacoop'"):
        average_policies([tmp_path / "a.pt", tmp_path / "b.pt"])


def test_average_command_writes_a_checkpoint_that_loads(tmp_path, capsys):
    from dacoop.cli import main

    for seed in (0, 1):
        save_checkpoint(tmp_path / f"{seed}.pt", random_network(seed), metadata())
    out = tmp_path / "new-folder" / "mean.pt"
    assert main(["average", str(tmp_path / "0.pt"), str(tmp_path / "1.pt"), "--out", str(out)]) == 0
    assert "mean of 2 checkpoints" in capsys.readouterr().out
    mean = load_policy(out).network.trunk.weight
    torch.testing.assert_close(mean, (random_network(0).trunk.weight + random_network(1).trunk.weight) / 2)
    assert main(["average", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x.pt")]) == 1
    assert "none.pt: no such checkpoint" in capsys.readouterr().err


def save_with(tmp_path, net: QNetwork, md: PolicyMetadata) -> Path:
    path = tmp_path / "ckpt.pt"
    torch.save({"metadata": md.to_dict(), "network": net.state_dict()}, path)
    return path


def test_wrong_layout_is_refused_with_what_differs(tmp_path):
    path = save_with(tmp_path, random_network(), dataclasses.replace(metadata(), layout_version="dacoop-obs-v0"))
    with pytest.raises(CheckpointMismatch) as info:
        load_policy(path)
    assert str(info.value) == (f"{path}: observation layout 'dacoop-obs-v0' is not one this code reads "
                               f"({LAYOUT_VERSION}, dacoop-scan-v1)")


def test_wrong_action_space_is_refused(tmp_path):
    path = save_with(tmp_path, random_network(), metadata("heading"))
    load_policy(path, expect="heading")
    with pytest.raises(CheckpointMismatch, match="action space is 'heading', this environment uses 'dacoop'"):
        load_policy(path, expect="dacoop")


def test_changed_action_table_is_refused(tmp_path):
    table = list(action_table("dacoop"))
    table[10] = (0.15, 0.3)  # lambda changed for action 10
    path = save_with(tmp_path, random_network(), dataclasses.replace(metadata(), action_table=tuple(table)))
    with pytest.raises(CheckpointMismatch, match=r"table first at action 10: \(0.15, 0.3\) vs \(0.15, 0.25\)"):
        load_policy(path)


def test_wrong_number_of_actions_is_refused(tmp_path):
    md = dataclasses.replace(metadata(), action_table=action_table("dacoop")[:16])
    path = save_with(tmp_path, random_network(n_actions=16), md)
    with pytest.raises(CheckpointMismatch, match="16 actions, this environment's 'dacoop' has 24"):
        load_policy(path)


def test_weights_that_do_not_fit_are_refused(tmp_path):
    path = save_with(tmp_path, random_network(n_actions=16), metadata())
    with pytest.raises(CheckpointMismatch, match="weights do not fit the network"):
        load_policy(path)


def test_not_a_checkpoint_is_refused(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointMismatch, match="junk.pt: not a readable checkpoint"):
        load_policy(junk)
    text = tmp_path / "notes.txt"  # torch.load fails on text with an IndexError, on a folder with an OSError
    text.write_text("root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(CheckpointMismatch, match="notes.txt: not a readable checkpoint"):
        load_policy(text)
    with pytest.raises(CheckpointMismatch, match=r"not a readable checkpoint \(cannot read: is a folder"):
        load_policy(tmp_path)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(CheckpointMismatch, match="not a dacoop checkpoint"):
        load_policy(other)
    md = metadata().to_dict()
    del md["arena"]
    torch.save({"metadata": {**md, "colour": "red"}, "network": {}}, other)
    with pytest.raises(CheckpointMismatch, match=r"missing \['arena'\], unknown \['colour'\]"):
        load_policy(other)


def test_loading_a_policy_does_not_need_the_simulator(tmp_path):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, random_network(), metadata())
    script = (
        "import sys\n"
        "sys.modules['pymunk'] = None  # importing pymunk now fails\n"
        "import numpy as np\n"
        "from dacoop.control.policy import load_policy\n"
        f"policy = load_policy({str(path)!r}, expect='dacoop')\n"
        "print(policy.act(np.zeros((3, 9), dtype=np.float32)).shape)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "(3,)"


def test_the_authors_release_format_loads_with_the_same_q_values(tmp_path):
    # A bare state dict of the release's layout (saved from CUDA there; map_location takes it to the CPU).
    ours = QNetwork()
    layers = {"layer1": ours.teammate, "layer2": ours.trunk, "layer3": ours.advantage[0],
              "layer5": ours.advantage[2], "layer4": ours.value[0], "layer6": ours.value[2]}
    release = {f"{name}.{part}": getattr(layer, part).detach().clone() for name, layer in layers.items()
               for part in ("weight", "bias")}
    assert release["layer1.weight"].shape == (128, 2) and release["layer2.weight"].shape == (128, 133)
    assert release["layer5.weight"].shape == (24, 64) and release["layer6.weight"].shape == (1, 64)
    path = tmp_path / "6000.pt"
    torch.save(release, path)
    policy = load_policy(path, expect="dacoop")
    assert policy.metadata.recipe == "the authors' release (converted on load)"
    obs = np.random.default_rng(0).uniform(-1, 1, (7, 9)).astype(np.float32)
    with torch.no_grad():
        expected = ours(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(policy.q_values(obs), expected, rtol=1e-5, atol=1e-5)
    del release["layer6.bias"]
    torch.save(release, path)
    with pytest.raises(CheckpointMismatch, match="layer1 ... layer6"):
        load_policy(path)
