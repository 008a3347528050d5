"""The D3QN update (spec section 7): double DQN targets, importance-weighted squared TD loss,
Adam, and a target network copied every target_every updates.

    learner = D3QNLearner()
    indices, batch, weights = replay.sample(128, beta, rng)
    td_errors, loss = learner.update(batch, weights)
    replay.update_priorities(indices, td_errors)

Speed. A batch of 128 is small enough that per-call overhead, not arithmetic, dominates
a CPU update, so the update is written out by hand rather than through autograd: each
network's parameters live in one flat buffer (the QNetwork modules' parameters are views
of it), the gradient of this one loss is computed layer by layer into one flat gradient,
and Adam is one fused kernel on the flat buffers. The online network runs on s and s' in
one pass, as only the s rows are differentiated. The gradient is a pure function of
tensors, so D3QNLearner(compile=True) can hand it to torch.compile whole.
tests/test_learner.py checks the gradient against autograd through QNetwork.forward, the
definition, and the Adam step against torch.optim.Adam.

Before training on a CPU call torch.set_flush_denormal(True) (see _Adam), and
torch.set_num_threads(1) unless the machine's other cores are idle: batches this small
gain little from a second core and lose much when it is busy.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dacoop.control.policy import HEAD_HIDDEN, QNetwork, dueling_combine, teammate_count
from dacoop.learning.replay import Batch
from dacoop.sim.observation import N_LOCAL, SLOT_SIZE

ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


def double_dqn_target(
    rewards: torch.Tensor,
    dones: torch.Tensor,
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
    discount: float,
) -> torch.Tensor:
    """r + discount (1 - done) Q_target(s', argmax_a Q_online(s', a)), shape (B,).

    The online network picks the next action and the target network values it, which
    removes the max operator's upward bias. done is 1 for a capture only: a time-out is
    not terminal, so it still bootstraps.
    """
    best = next_q_online.argmax(dim=1, keepdim=True)
    return rewards + discount * (1.0 - dones) * next_q_target.gather(1, best).squeeze(1)


def _parameter_order(network: QNetwork) -> list[tuple[str, torch.nn.Parameter]]:
    """The network's parameters in flat-buffer order: both heads' first layers adjacent
    (weights, then biases), so together they are one contiguous Linear(128, 128)."""
    named = dict(network.named_parameters())
    order = [
        "teammate.weight", "teammate.bias", "trunk.weight", "trunk.bias",
        "advantage.0.weight", "value.0.weight", "advantage.0.bias", "value.0.bias",
        "advantage.2.weight", "advantage.2.bias", "value.2.weight", "value.2.bias",
    ]  # fmt: skip
    return [(name, named[name]) for name in order]


@dataclass(frozen=True)
class _Layers:
    """Views of a flat buffer (parameters or their gradient) as the network's layers."""

    teammate_w: torch.Tensor
    teammate_b: torch.Tensor
    trunk_w: torch.Tensor
    trunk_b: torch.Tensor
    head_w: torch.Tensor
    """(128, 128): rows 0-63 the advantage stream's first layer, rows 64-127 the value's."""
    head_b: torch.Tensor
    advantage_w: torch.Tensor
    advantage_b: torch.Tensor
    value_w: torch.Tensor
    value_b: torch.Tensor

    @classmethod
    def of(cls, flat: torch.Tensor, network: QNetwork) -> tuple[_Layers, dict[str, torch.Tensor]]:
        """The layers and the named parameter-shaped views of flat, laid out for network."""
        views, offsets, offset = {}, {}, 0
        for name, p in _parameter_order(network):
            views[name], offsets[name] = flat[offset : offset + p.numel()].view(p.shape), offset
            offset += p.numel()
        # Both heads' first layers as one (128, in) weight and (128,) bias.
        head_w = flat[offsets["advantage.0.weight"] : offsets["advantage.0.bias"]].view(2 * HEAD_HIDDEN, -1)
        head_b = flat[offsets["advantage.0.bias"] : offsets["advantage.2.weight"]]
        layers = cls(
            views["teammate.weight"], views["teammate.bias"], views["trunk.weight"], views["trunk.bias"],
            head_w, head_b, views["advantage.2.weight"], views["advantage.2.bias"],
            views["value.2.weight"], views["value.2.bias"],
        )  # fmt: skip
        return layers, views


def _flatten(network: QNetwork) -> tuple[torch.Tensor, _Layers]:
    """Move the network's parameters into one flat buffer; its Parameters become views of it."""
    order = _parameter_order(network)
    flat = torch.empty(sum(p.numel() for _, p in order), device=order[0][1].device)
    layers, views = _Layers.of(flat, network)
    with torch.no_grad():
        for name, p in order:
            views[name].copy_(p)
            p.data = views[name]
    return flat, layers


@dataclass
class _Activations:
    """What the backward pass needs from the forward pass over the first rows."""

    slots: torch.Tensor
    teammate: torch.Tensor
    trunk_in: torch.Tensor
    trunk: torch.Tensor
    head: torch.Tensor


def _forward(p: _Layers, obs: torch.Tensor) -> tuple[torch.Tensor, _Activations]:
    """QNetwork.forward, step by step, keeping the activations."""
    n, width = obs.shape
    k = teammate_count(width)
    slots = obs[:, N_LOCAL:].reshape(n * k, SLOT_SIZE)
    teammate = torch.relu(torch.addmm(p.teammate_b, slots, p.teammate_w.t()))
    if k:
        features = teammate.view(n, k, -1).sum(dim=1).mul_(1.0 / k)
    else:
        features = obs.new_zeros(n, p.teammate_b.numel())
    trunk_in = torch.cat([obs[:, :N_LOCAL], features], dim=1)
    trunk = torch.relu(torch.addmm(p.trunk_b, trunk_in, p.trunk_w.t()))
    head = torch.relu(torch.addmm(p.head_b, trunk, p.head_w.t()))
    advantage = torch.addmm(p.advantage_b, head[:, :HEAD_HIDDEN], p.advantage_w.t())
    value = torch.addmm(p.value_b, head[:, HEAD_HIDDEN:], p.value_w.t())
    return dueling_combine(value, advantage), _Activations(slots, teammate, trunk_in, trunk, head)


def _relu_backward(d_out: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """d loss / d (the ReLU's input), from its output: d_out where out > 0, else 0."""
    return torch.ops.aten.threshold_backward(d_out, out, 0.0)


def _backward(
    p: _Layers, act: _Activations, n: int, d_advantage: torch.Tensor, d_value: torch.Tensor
) -> torch.Tensor:
    """d loss / d parameters as one flat buffer, given d loss / d (advantage, value) for
    the first n rows of the forward pass behind act."""
    head, trunk, trunk_in = act.head[:n], act.trunk[:n], act.trunk_in[:n]
    d_head = _relu_backward(torch.cat([d_advantage @ p.advantage_w, d_value @ p.value_w], dim=1), head)
    d_trunk = _relu_backward(d_head @ p.head_w, trunk)
    k = len(act.slots) // len(act.trunk)
    if k:
        # The mean spreads each feature's gradient equally over the k slots.
        d_features = (d_trunk @ p.trunk_w[:, N_LOCAL:]).mul_(1.0 / k)
        teammate = act.teammate[: n * k]
        d_teammate = _relu_backward(d_features.repeat_interleave(k, dim=0), teammate)
        teammate_w, teammate_b = d_teammate.t() @ act.slots[: n * k], d_teammate.sum(dim=0)
    else:
        teammate_w, teammate_b = torch.zeros_like(p.teammate_w), torch.zeros_like(p.teammate_b)
    grads = (
        teammate_w, teammate_b, d_trunk.t() @ trunk_in, d_trunk.sum(dim=0),
        d_head.t() @ trunk, d_head.sum(dim=0),
        d_advantage.t() @ head[:, :HEAD_HIDDEN], d_advantage.sum(dim=0),
        d_value.t() @ head[:, HEAD_HIDDEN:], d_value.sum(dim=0),
    )  # fmt: skip
    return torch.cat([g.reshape(-1) for g in grads])


def _td_and_gradient(
    p: _Layers,
    target: _Layers,
    centred_onehot: torch.Tensor,
    obs: torch.Tensor,
    next_obs: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
    dones: torch.Tensor,
    weights: torch.Tensor,
    discount: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """TD errors (B,), loss and d loss / d parameters (flat) of one batch: a pure function
    of tensors, so that torch.compile can fuse it whole."""
    n = len(obs)
    # One online pass over s and s': only the s rows are differentiated below.
    q_online, act = _forward(p, torch.cat([obs, next_obs]))
    next_q_target, _ = _forward(target, next_obs)
    y = double_dqn_target(rewards, dones, q_online[n:], next_q_target, discount)
    td = q_online[:n].gather(1, actions.unsqueeze(1)).squeeze(1) - y
    loss = torch.dot(weights, td.square()) / n
    # d loss / d Q(s_i, a_i) = 2 w_i td_i / n; the target is held fixed.
    d_q = (2.0 / n) * weights * td
    d_advantage = centred_onehot.index_select(0, actions) * d_q.unsqueeze(1)
    return td, loss, _backward(p, act, n, d_advantage, d_q.unsqueeze(1))


class _Adam:
    """Adam on one flat buffer, step for step what torch.optim.Adam (defaults) computes,
    through the one-kernel update that torch.optim.Adam(fused=True) calls, without its
    per-step bookkeeping (which costs more than the kernel on a buffer this small).

    A parameter whose gradient stays zero (a dead ReLU unit) sees its moments decay into
    denormal numbers, which x86 handles some 20 times slower than normal ones: training
    calls torch.set_flush_denormal(True), which rounds them to zero.
    """

    def __init__(self, flat: torch.Tensor, lr: float):
        self.flat = flat
        self.lr = lr
        self.exp_avg = torch.zeros_like(flat)
        self.exp_avg_sq = torch.zeros_like(flat)
        # A float32 tensor, as torch.optim.Adam keeps it: exact up to 2 ** 24 steps.
        self._steps = torch.zeros((), dtype=torch.float32, device=flat.device)

    @property
    def steps(self) -> int:
        return int(self._steps)

    def step(self, grad: torch.Tensor) -> None:
        beta1, beta2 = ADAM_BETAS
        self._steps += 1
        torch._fused_adam_(
            [self.flat], [grad], [self.exp_avg], [self.exp_avg_sq], [], [self._steps],
            lr=self.lr, beta1=beta1, beta2=beta2, weight_decay=0.0, eps=ADAM_EPS, amsgrad=False, maximize=False,
        )  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(), "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self._steps.fill_(int(state["steps"]))


class D3QNLearner:
    """Online and target Q-networks, Adam, and the update counter.

    network gives the starting weights (a fresh QNetwork by default); the learner takes it
    over: its parameters become views of the learner's flat buffer, so it always shows the
    current online weights (Policy(learner.online, ...).refresh() after updates).

    With n_step > 1 the batch's rewards must be discounted n-step returns and its next_obs
    the observation n steps later; the bootstrap is then discounted by gamma ** n_step.

    compile=True runs each batch's gradient through torch.compile, which fuses its small
    element-wise operations into a few C++ loops: about 10 s at the first update, which
    needs a C++ compiler, then about 1.4 times faster. If compiling fails, the learner
    warns and goes on uncompiled, with the same results.
    """

    def __init__(
        self,
        network: QNetwork | None = None,
        lr: float = 3e-4,
        gamma: float = 0.99,
        target_every: int = 200,
        n_step: int = 1,
        device: str | torch.device = "cpu",
        compile: bool = False,
    ):
        if target_every < 1 or n_step < 1:
            raise ValueError(f"target_every and n_step must be >= 1, got {target_every}, {n_step}")
        if network is not None and not isinstance(network, QNetwork):
            raise TypeError(
                f"network must be a QNetwork (its gradient is written out here), got {type(network).__name__}"
            )
        self.device = torch.device(device)
        self.online = (network if network is not None else QNetwork()).to(self.device)
        self.target = QNetwork(self.online.n_actions).to(self.device).requires_grad_(False)
        self._flat, self._layers = _flatten(self.online)
        self._target_flat, self._target_layers = _flatten(self.target)
        self._target_flat.copy_(self._flat)
        self._grad = torch.zeros_like(self._flat)
        self._gradient = _td_and_gradient
        if compile:
            self._gradient = torch.compile(
                _td_and_gradient, dynamic=False, fullgraph=True, options={"cpp_wrapper": True}
            )
        self._compiling = compile
        """True until the compiled gradient has run once."""
        self._adam = _Adam(self._flat, lr)
        n_actions = self.online.n_actions
        # d Q_a / d A_j = [a == j] - 1 / n_actions (the dueling mean), one row per action a.
        self._centred_onehot = torch.eye(n_actions, device=self.device) - 1.0 / n_actions
        self.lr = lr
        self.gamma = gamma
        self.n_step = n_step
        self.discount = gamma**n_step
        self.target_every = target_every
        self.updates = 0
        """Gradient steps taken so far."""

    def _tensor(self, a: np.ndarray, dtype: np.dtype) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=dtype)).to(self.device)

    @torch.no_grad()
    def compute_gradients(self, batch: Batch, weights: np.ndarray) -> tuple[np.ndarray, float]:
        """TD errors (B,) float32 and loss of a batch; leaves d loss / d parameters in gradients()."""
        args = (
            self._layers, self._target_layers, self._centred_onehot,
            self._tensor(batch.obs, np.float32), self._tensor(batch.next_obs, np.float32),
            self._tensor(batch.actions, np.int64), self._tensor(batch.rewards, np.float32),
            self._tensor(batch.dones, np.float32), self._tensor(weights, np.float32), self.discount,
        )  # fmt: skip
        try:
            td, loss, self._grad = self._gradient(*args)
        except Exception as error:  # compiling failed: no C++ compiler, or a torch.compile limit
            if not self._compiling:
                raise
            while error.__cause__ is not None:  # torch wraps the compiler's own error
                error = error.__cause__
            reason = (str(error).strip().splitlines() or [""])[0]
            warnings.warn(f"torch.compile failed ({type(error).__name__}: {reason}); the learner runs uncompiled")
            self._gradient = _td_and_gradient
            td, loss, self._grad = self._gradient(*args)
        self._compiling = False
        return td.cpu().numpy(), float(loss)

    def gradients(self) -> dict[str, torch.Tensor]:
        """The last compute_gradients' result, by parameter name (views, not copies)."""
        return _Layers.of(self._grad, self.online)[1]

    def update(self, batch: Batch, weights: np.ndarray) -> tuple[np.ndarray, float]:
        """One Adam step on a batch; returns (TD errors (B,) float32, loss before the step)."""
        td, loss = self.compute_gradients(batch, weights)
        with torch.no_grad():
            self._adam.step(self._grad)
            self.updates += 1
            if self.updates % self.target_every == 0:
                self._target_flat.copy_(self._flat)
        return td, loss

    def set_learning_rate(self, lr: float) -> None:
        """The rate of Adam's next steps, for a schedule; `lr` stays the rate the learner was
        made with, which a resumed state must match."""
        self._adam.lr = lr

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: both networks, Adam's moments, counters, settings."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "adam": self._adam.state_dict(),
            "updates": self.updates,
            "settings": self._settings(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["settings"] != self._settings():
            raise ValueError(
                f"learner state was saved with {state['settings']}, this learner has {self._settings()}"
            )
        # In-place copies, so the flat buffers stay the parameters' storage.
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self._adam.load_state_dict(state["adam"])
        self.updates = int(state["updates"])

    def _settings(self) -> dict[str, Any]:
        return dict(lr=self.lr, gamma=self.gamma, n_step=self.n_step, target_every=self.target_every)
