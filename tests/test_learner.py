"""The D3QN update: the double-DQN target by hand, the hand-written gradient and Adam against
torch autograd and torch.optim.Adam, the target-network schedule, resuming, and a toy MDP."""

from __future__ import annotations

import copy
import shutil
import warnings

import numpy as np
import pytest
import torch
from torch import nn

from dacoop.control.policy import NumpyWeights, Policy, PolicyMetadata, QNetwork
from dacoop.learning.learner import D3QNLearner, autograd_loss, double_dqn_target
from dacoop.learning.replay import Batch


@pytest.fixture(autouse=True)
def one_thread():
    # Batches this small run slower on more threads, very much so on a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def random_batch(rng: np.random.Generator, n: int = 32, width: int = 9) -> tuple[Batch, np.ndarray]:
    batch = Batch(
        rng.normal(size=(n, width)).astype(np.float32),
        rng.integers(0, 24, n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, width)).astype(np.float32),
        (rng.random(n) < 0.3).astype(np.float32),
    )
    return batch, rng.random(n).astype(np.float32)


def test_double_dqn_target_hand_computed():
    rewards = torch.tensor([1.0, 2.0, -1.0])
    dones = torch.tensor([0.0, 1.0, 0.0])
    next_q_online = torch.tensor([[1.0, 3.0], [5.0, 0.0], [2.0, 1.0]])  # argmax: 1, 0, 0
    next_q_target = torch.tensor([[10.0, 20.0], [30.0, 40.0], [-5.0, 50.0]])  # valued: 20, 30, -5
    target = double_dqn_target(rewards, dones, next_q_online, next_q_target, 0.9)
    # 1 + 0.9 * 20 = 19; a capture does not bootstrap: 2; -1 + 0.9 * -5 = -5.5 (not the max, 50).
    torch.testing.assert_close(target, torch.tensor([19.0, 2.0, -5.5]))


class DeeperNetwork(QNetwork):
    """QNetwork with a layer added to every part, as a change of design would: the numpy copy
    and the hand-written gradient must follow from the parts alone."""

    def __init__(self):
        super().__init__()
        self.teammate = nn.Sequential(nn.Linear(2, 16), nn.ReLU(), nn.Linear(16, 32))
        self.trunk = nn.Sequential(nn.Linear(5 + 32, 48), nn.ReLU(), nn.Linear(48, 40))
        self.advantage = nn.Sequential(nn.Linear(40, 24), nn.ReLU(), nn.Linear(24, 20), nn.ReLU(), nn.Linear(20, 24))
        self.value = nn.Sequential(nn.Linear(40, 12), nn.ReLU(), nn.Linear(12, 8), nn.ReLU(), nn.Linear(8, 1))


NETWORKS = {"QNetwork": QNetwork, "deeper": DeeperNetwork}


@pytest.mark.parametrize("network", NETWORKS)
@pytest.mark.parametrize("width", [5, 9, 13])
def test_gradient_matches_autograd(width, network):
    torch.manual_seed(width)
    net = NETWORKS[network]()
    reference = copy.deepcopy(net)
    learner = D3QNLearner(net, gamma=0.95)
    batch, weights = random_batch(np.random.default_rng(width), width=width)
    td, loss = learner.compute_gradients(batch, weights)
    ref_loss, ref_td = autograd_loss(reference, reference, batch, weights, 0.95)
    ref_loss.backward()
    assert loss == pytest.approx(ref_loss.item(), rel=1e-6)
    np.testing.assert_allclose(td, ref_td.detach().numpy(), atol=1e-6)
    grads = learner.gradients()
    for name, p in reference.named_parameters():
        expected = p.grad if p.grad is not None else torch.zeros_like(p)  # no slots: no teammate grad
        torch.testing.assert_close(grads[name], expected, atol=1e-7, rtol=1e-5, msg=name)


@pytest.mark.parametrize("width", [5, 13])
def test_the_numpy_copy_of_a_deeper_network_is_the_same_function(width):
    torch.manual_seed(width)
    net = DeeperNetwork()
    obs = torch.randn(7, width)
    with torch.no_grad():
        expected = net(obs).numpy()
    np.testing.assert_allclose(NumpyWeights.of(net).forward(obs.numpy()), expected, atol=1e-5)


def test_updates_match_torch_adam_and_autograd():
    torch.manual_seed(1)
    net = QNetwork()
    reference, frozen_target = copy.deepcopy(net), copy.deepcopy(net)
    learner = D3QNLearner(net, lr=1e-3, gamma=0.99, target_every=1000)
    optimizer = torch.optim.Adam(reference.parameters(), lr=1e-3)
    rng = np.random.default_rng(1)
    for _ in range(5):
        batch, weights = random_batch(rng)
        td, loss = learner.update(batch, weights)
        ref_loss, ref_td = autograd_loss(reference, frozen_target, batch, weights, 0.99)
        optimizer.zero_grad()
        ref_loss.backward()
        optimizer.step()
        np.testing.assert_allclose(td, ref_td.detach().numpy(), atol=1e-5)
    assert learner.updates == 5
    for (name, ours), theirs in zip(learner.online.named_parameters(), reference.parameters()):
        torch.testing.assert_close(ours, theirs, atol=1e-6, rtol=1e-5, msg=name)


def test_a_new_learning_rate_sets_the_size_of_adams_next_step():
    # Adam's first step moves every weight by lr * g / (|g| + eps): by lr wherever |g| >> eps.
    torch.manual_seed(2)
    learner = D3QNLearner(lr=3e-4)
    learner.set_learning_rate(1e-3)
    before = [p.detach().clone() for p in learner.online.parameters()]
    learner.update(*random_batch(np.random.default_rng(2)))
    moved = torch.cat([(p.detach() - b).abs().flatten() for p, b in zip(learner.online.parameters(), before)])
    assert moved.max().item() == pytest.approx(1e-3, rel=1e-3)
    assert learner.lr == 3e-4  # the rate it was made with, which a resumed state must match


def test_value_only_updates_keep_the_advantage_stream_and_the_greedy_actions():
    torch.manual_seed(3)
    learner = D3QNLearner(lr=1e-3, value_only_updates=2)
    network, rng = learner.online, np.random.default_rng(3)
    value = {name for name, _ in network.named_parameters() if name.startswith("value.")}
    obs = torch.from_numpy(rng.normal(size=(64, 9)).astype(np.float32))

    def snapshot():
        with torch.no_grad():
            return {name: p.detach().clone() for name, p in network.named_parameters()}, network(obs).argmax(1)

    before, greedy = snapshot()
    for _ in range(2):
        learner.update(*random_batch(rng))
    during, greedy_during = snapshot()
    for name, p in during.items():
        assert torch.equal(p, before[name]) != (name in value), name  # only the value stream moved
    assert torch.equal(greedy_during, greedy)
    learner.update(*random_batch(rng))  # the warm-up is over: every layer learns
    after, _ = snapshot()
    assert all(not torch.equal(p, during[name]) for name, p in after.items())
    with pytest.raises(ValueError, match="value_only_updates must be >= 0"):
        D3QNLearner(value_only_updates=-1)


def test_target_network_is_copied_every_target_every_updates():
    learner = D3QNLearner(target_every=3)
    start = copy.deepcopy(learner.online.state_dict())
    rng = np.random.default_rng(0)

    def target_equals(state) -> bool:
        return all(torch.equal(t, state[name]) for name, t in learner.target.state_dict().items())

    for _ in range(2):
        learner.update(*random_batch(rng))
    assert target_equals(start) and not target_equals(learner.online.state_dict())
    learner.update(*random_batch(rng))
    assert target_equals(learner.online.state_dict())
    learner.update(*random_batch(rng))
    assert not target_equals(learner.online.state_dict())


def test_resume_from_state_dict_continues_identically(tmp_path):
    rng = np.random.default_rng(3)
    batches = [random_batch(rng) for _ in range(6)]
    torch.manual_seed(3)
    first = D3QNLearner(target_every=4)
    for batch in batches[:3]:
        first.update(*batch)
    path = tmp_path / "learner.pt"
    torch.save(first.state_dict(), path)
    resumed = D3QNLearner(target_every=4)
    resumed.load_state_dict(torch.load(path, weights_only=True))
    assert resumed.updates == 3
    for batch in batches[3:]:  # crosses the target copy at update 4
        (td1, loss1), (td2, loss2) = first.update(*batch), resumed.update(*batch)
        np.testing.assert_array_equal(td1, td2)
        assert loss1 == loss2
    for a, b in zip(first.online.parameters(), resumed.online.parameters()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="saved with"):
        D3QNLearner(target_every=5).load_state_dict(first.state_dict())


def test_learns_a_two_state_mdp():
    # State A: action 0 gives r = 1 and leads to B; any other action ends the episode with 0.
    # State B: action 1 captures (r = 2, done); any other action ends it with 0.
    # With gamma 0.9: Q(B, 1) = 2, Q(A, 0) = 1 + 0.9 * max_a Q(B, a) = 2.8, every other Q = 0.
    a_obs = np.array([0.5, 0.0, 0.5, 0.0, 0.0, 2.0, 0.0], dtype=np.float32)
    b_obs = np.array([0.5, 0.0, 0.2, 0.5, 1.0, 2.0, 0.0], dtype=np.float32)
    actions = np.tile(np.arange(24), 2)
    rewards = np.zeros(48, dtype=np.float32)
    rewards[0], rewards[24 + 1] = 1.0, 2.0
    dones = np.ones(48, dtype=np.float32)
    dones[0] = 0.0
    obs = np.repeat(np.stack([a_obs, b_obs]), 24, axis=0)
    batch = Batch(obs, actions, rewards, np.tile(b_obs, (48, 1)), dones)
    torch.manual_seed(0)
    learner = D3QNLearner(lr=1e-3, gamma=0.9, target_every=20)
    for _ in range(300):
        learner.update(batch, np.ones(48, dtype=np.float32))
    expected = np.zeros((2, 24))
    expected[0, 0], expected[1, 1] = 2.8, 2.0
    with torch.no_grad():
        q = learner.online(torch.from_numpy(np.stack([a_obs, b_obs]))).numpy()
    np.testing.assert_allclose(q, expected, atol=0.02)


def test_a_policy_on_the_online_network_sees_the_updates_after_refresh():
    learner = D3QNLearner()
    policy = Policy(learner.online, PolicyMetadata.create("dacoop", "a", 3, "test", 0))
    obs = np.random.default_rng(0).random((3, 9), dtype=np.float32)
    before = policy.q_values(obs)
    learner.update(*random_batch(np.random.default_rng(1)))
    policy.refresh()
    with torch.no_grad():
        now = learner.online(torch.from_numpy(obs)).numpy()
    assert np.abs(now - before).max() > 1e-4
    np.testing.assert_allclose(policy.q_values(obs), now, atol=1e-5)


def test_rejects_a_network_it_cannot_differentiate():
    with pytest.raises(TypeError, match="network must be a QNetwork"):
        D3QNLearner(torch.nn.Linear(9, 24))


def _has_cxx_compiler() -> bool:
    return any(shutil.which(c) for c in ("g++", "clang++", "c++"))


def _twin_learners(**settings) -> tuple[D3QNLearner, D3QNLearner]:
    torch.manual_seed(7)
    net = QNetwork()
    return D3QNLearner(copy.deepcopy(net), **settings), D3QNLearner(net, compile=True, **settings)


@pytest.mark.skipif(not _has_cxx_compiler(), reason="torch.compile needs a C++ compiler, and none is installed")
def test_the_compiled_update_follows_the_uncompiled_one():
    eager, compiled = _twin_learners(target_every=3)
    rng = np.random.default_rng(7)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", "torch.compile failed")  # a failed compile would only warn
        for _ in range(6):  # crosses two target copies; Adam's step count changes every time
            batch, weights = random_batch(rng, n=128)
            (td_e, loss_e), (td_c, loss_c) = eager.update(batch, weights), compiled.update(batch, weights)
            np.testing.assert_allclose(td_c, td_e, atol=1e-5)
            assert loss_c == pytest.approx(loss_e, rel=1e-5)
    for name, g in eager.gradients().items():
        torch.testing.assert_close(compiled.gradients()[name], g, atol=1e-6, rtol=1e-4, msg=name)
    for (name, a), b in zip(eager.online.named_parameters(), compiled.online.parameters()):
        torch.testing.assert_close(b, a, atol=1e-6, rtol=1e-5, msg=name)


def test_a_failed_compile_warns_and_the_learner_goes_on_uncompiled(monkeypatch):
    def no_compiler(fn, **options):
        def compiled(*args):
            raise RuntimeError("no C++ compiler found\nmore detail")
        return compiled

    monkeypatch.setattr(torch, "compile", no_compiler)
    eager, fallback = _twin_learners()
    batch, weights = random_batch(np.random.default_rng(8))
    with pytest.warns(UserWarning, match=r"torch.compile failed \(RuntimeError: no C\+\+ compiler found\)"):
        td_f, _ = fallback.update(batch, weights)
    td_e, _ = eager.update(batch, weights)
    np.testing.assert_array_equal(td_f, td_e)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", "torch.compile failed")  # only the first update warns
        fallback.update(batch, weights)
