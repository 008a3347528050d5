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
tensors, so D3QNLearner(compile=True) can hand it to torch.compile whole. The layers are
found by walking QNetwork's parts, as its numpy copy finds them. autograd_loss is the same
loss in its readable form, through autograd on QNetwork.forward: tests/test_learner.py checks
the gradient against it (for QNetwork and for a network with a layer added to every part),
and the Adam step against torch.optim.Adam.

Before training on a CPU call torch.set_flush_denormal(True) (see _Adam), and
torch.set_num_threads(1) unless the machine's other cores are idle: batches this small
gain little from a second core and lose much when it is busy.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dacoop.control.policy import QNetwork, dueling_combine, teammate_count
from dacoop.learning.replay import Batch
from dacoop.sim.observation import SLOT_SIZE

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


def autograd_loss(online: QNetwork, target: QNetwork, batch: Batch, weights: np.ndarray, discount: float):
    """The update's loss in its readable form, through autograd on QNetwork.forward:
    (loss, TD errors). The hand-written gradient below must equal its gradient, and the
    tests check that it does; use it to change the loss, then write the gradient out."""
    obs, next_obs = torch.from_numpy(batch.obs), torch.from_numpy(batch.next_obs)
    q = online(obs).gather(1, torch.from_numpy(batch.actions).unsqueeze(1)).squeeze(1)
    with torch.no_grad():
        y = double_dqn_target(
            torch.from_numpy(batch.rewards), torch.from_numpy(batch.dones), online(next_obs), target(next_obs), discount
        )
    td = q - y
    return (torch.from_numpy(weights) * td.square()).mean(), td


Linear = tuple[torch.Tensor, torch.Tensor]
"""A layer's weight (out, in) and bias (out,), as views of a flat buffer."""


def _parameter_order(network: QNetwork) -> list[tuple[str, torch.nn.Parameter]]:
    """The network's parameters in flat-buffer order, walking its parts: both heads' first
    layers adjacent (weights, then biases), so together they are one Linear over the trunk."""
    names = {id(p): name for name, p in network.named_parameters()}
    parts = network.parts()
    first_advantage, first_value = parts.advantage[0], parts.value[0]
    params = [p for layer in parts.teammate + parts.trunk for p in (layer.weight, layer.bias)]
    params += [first_advantage.weight, first_value.weight, first_advantage.bias, first_value.bias]
    params += [p for layer in parts.advantage[1:] + parts.value[1:] for p in (layer.weight, layer.bias)]
    return [(names[id(p)], p) for p in params]


@dataclass(frozen=True)
class _Layers:
    """Views of a flat buffer (parameters or their gradient) as the network's layers."""

    teammate: tuple[Linear, ...]
    trunk: tuple[Linear, ...]
    head: Linear
    """Both heads' first layers as one: the advantage's rows first, then the value's."""
    advantage: tuple[Linear, ...]
    value: tuple[Linear, ...]
    """Each head's later layers."""

    @property
    def n_local(self) -> int:
        """The numbers before the teammate slots: the trunk's inputs less the teammate features."""
        return self.trunk[0][0].shape[1] - self.teammate[-1][0].shape[0]

    @classmethod
    def of(cls, flat: torch.Tensor, network: QNetwork) -> tuple[_Layers, dict[str, torch.Tensor]]:
        """The layers and the named parameter-shaped views of flat, laid out for network."""
        views, offset = {}, 0
        for name, p in _parameter_order(network):
            views[id(p)] = flat[offset : offset + p.numel()].view(p.shape), name
            offset += p.numel()

        def linear(layer: torch.nn.Linear) -> Linear:
            return views[id(layer.weight)][0], views[id(layer.bias)][0]

        parts = network.parts()
        (advantage_w, advantage_b), (value_w, value_b) = linear(parts.advantage[0]), linear(parts.value[0])
        # Adjacent in flat (_parameter_order), so one view spans both.
        start = advantage_w.storage_offset() - flat.storage_offset()
        head_w = flat[start : start + advantage_w.numel() + value_w.numel()].view(-1, advantage_w.shape[1])
        start = advantage_b.storage_offset() - flat.storage_offset()
        head_b = flat[start : start + advantage_b.numel() + value_b.numel()]
        layers = cls(
            tuple(map(linear, parts.teammate)), tuple(map(linear, parts.trunk)), (head_w, head_b),
            tuple(map(linear, parts.advantage[1:])), tuple(map(linear, parts.value[1:])),
        )  # fmt: skip
        return layers, {name: view for view, name in views.values()}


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
    """What the backward pass needs from the forward pass: each layer's input (for a layer
    after a ReLU, that ReLU's output), and the teammate layers' last output."""

    teammate: list[torch.Tensor]
    teammate_out: torch.Tensor
    trunk: list[torch.Tensor]
    head: torch.Tensor
    advantage: list[torch.Tensor]
    value: list[torch.Tensor]


def _linear(layer: Linear, x: torch.Tensor) -> torch.Tensor:
    weight, bias = layer
    return torch.addmm(bias, x, weight.t())


def _relu_layers(layers: tuple[Linear, ...], x: torch.Tensor, inputs: list[torch.Tensor]) -> torch.Tensor:
    """x through each layer and a ReLU, each layer's input appended to inputs."""
    for layer in layers:
        inputs.append(x)
        x = torch.relu(_linear(layer, x))
    return x


def _head_layers(layers: tuple[Linear, ...], x: torch.Tensor, inputs: list[torch.Tensor]) -> torch.Tensor:
    """x through each layer, a ReLU between them, each layer's input appended to inputs."""
    for i, layer in enumerate(layers):
        inputs.append(x)
        x = _linear(layer, x) if i == len(layers) - 1 else torch.relu(_linear(layer, x))
    return x


def _forward(p: _Layers, obs: torch.Tensor) -> tuple[torch.Tensor, _Activations]:
    """QNetwork.forward, step by step, keeping the activations."""
    n, width = obs.shape
    n_local = p.n_local
    k = teammate_count(width, n_local)
    teammate, trunk, advantage, value = [], [], [], []
    teammate_out = _relu_layers(p.teammate, obs[:, n_local:].reshape(n * k, SLOT_SIZE), teammate)
    if k:
        features = teammate_out.view(n, k, -1).sum(dim=1).mul_(1.0 / k)
    else:
        features = obs.new_zeros(n, p.teammate[-1][1].numel())
    head_in = _relu_layers(p.trunk, torch.cat([obs[:, :n_local], features], dim=1), trunk)
    head = torch.relu(_linear(p.head, head_in))
    split = p.advantage[0][0].shape[1]
    q = dueling_combine(
        _head_layers(p.value, head[:, split:], value), _head_layers(p.advantage, head[:, :split], advantage)
    )
    return q, _Activations(teammate, teammate_out, trunk, head_in, advantage, value)


def _relu_backward(d_out: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """d loss / d (the ReLU's input), from its output: d_out where out > 0, else 0."""
    return torch.ops.aten.threshold_backward(d_out, out, 0.0)


def _head_backward(
    layers: tuple[Linear, ...], inputs: list[torch.Tensor], d: torch.Tensor, grads: list[torch.Tensor]
) -> torch.Tensor:
    """Through a head's layers backwards from d loss / d its output; each layer's (weight,
    bias) gradient goes to grads, last layer first. Returns d loss / d (the head's first ReLU input)."""
    for (weight, _), x in zip(reversed(layers), reversed(inputs)):
        grads += [d.sum(dim=0), d.t() @ x]
        d = _relu_backward(d @ weight, x)  # every head layer's input is a ReLU's output
    return d


def _relu_backward_layers(
    layers: tuple[Linear, ...], inputs: list[torch.Tensor], out: torch.Tensor, d: torch.Tensor,
    grads: list[torch.Tensor],
) -> torch.Tensor:  # fmt: skip
    """Through layers each followed by a ReLU, backwards from d loss / d the last ReLU's
    output out; gradients to grads, last layer first. Returns d loss / d the first layer's
    output before its ReLU (what the first layer's input gets is the caller's to compute)."""
    for i in reversed(range(len(layers))):
        d = _relu_backward(d, out)
        grads += [d.sum(dim=0), d.t() @ inputs[i]]
        if i:
            d, out = d @ layers[i][0], inputs[i]
    return d


def _backward(
    p: _Layers, act: _Activations, n: int, d_advantage: torch.Tensor, d_value: torch.Tensor
) -> torch.Tensor:
    """d loss / d parameters as one flat buffer, given d loss / d (advantage, value) for
    the first n rows of the forward pass behind act."""
    k = len(act.teammate[0]) // len(act.head)
    advantage, value = [], []
    d_head = torch.cat([
        _head_backward(p.advantage, [x[:n] for x in act.advantage], d_advantage, advantage),
        _head_backward(p.value, [x[:n] for x in act.value], d_value, value),
    ], dim=1)  # fmt: skip
    head_in = act.head[:n]
    trunk: list[torch.Tensor] = []
    d_trunk = _relu_backward_layers(p.trunk, [x[:n] for x in act.trunk], head_in, d_head @ p.head[0], trunk)
    teammate: list[torch.Tensor] = []
    if k:
        # The mean spreads each feature's gradient equally over the k slots.
        d_features = (d_trunk @ p.trunk[0][0][:, p.n_local :]).mul_(1.0 / k).repeat_interleave(k, dim=0)
        inputs = [x[: n * k] for x in act.teammate]
        _relu_backward_layers(p.teammate, inputs, act.teammate_out[: n * k], d_features, teammate)
    else:
        teammate = [torch.zeros_like(t) for layer in reversed(p.teammate) for t in reversed(layer)]
    grads = (
        teammate[::-1] + trunk[::-1] + [d_head.t() @ head_in, d_head.sum(dim=0)] + advantage[::-1] + value[::-1]
    )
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


def _value_stream_mask(flat: torch.Tensor, network: QNetwork) -> torch.Tensor:
    """1 over the value stream's parameters in network's flat layout, 0 elsewhere."""
    mask = torch.zeros_like(flat)
    layers, _ = _Layers.of(mask, network)
    split = network.parts().advantage[0].out_features  # the joint head's advantage rows come first
    head_w, head_b = layers.head
    head_w[split:] = 1.0
    head_b[split:] = 1.0
    for weight, bias in layers.value:
        weight.fill_(1.0)
        bias.fill_(1.0)
    return mask


class D3QNLearner:
    """Online and target Q-networks, Adam, and the update counter.

    network gives the starting weights (a fresh QNetwork by default); the learner takes it
    over: its parameters become views of the learner's flat buffer, so it always shows the
    current online weights (Policy(learner.online, ...).refresh() after updates).

    With n_step > 1 the batch's rewards must be discounted n-step returns and its next_obs
    the observation n steps later; the bootstrap is then discounted by gamma ** n_step.

    value_only_updates: the first updates change the value stream only (the advantage stream
    and the layers below stay as they are, so the greedy actions do too). A policy fine-tuned
    where its returns differ (issue 28: the shipped policy in generated arenas, whose Q level
    is some -6 where the returns give -20) otherwise gets its level corrected through the
    actions it takes, which lowers those against the ones it never takes. Measured, it keeps
    the starting policy while it lasts; after it the choices drift much as without it
    (docs/results-notes.md, "Can a policy transfer to arenas it never saw?").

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
        value_only_updates: int = 0,
    ):
        if target_every < 1 or n_step < 1:
            raise ValueError(f"target_every and n_step must be >= 1, got {target_every}, {n_step}")
        if value_only_updates < 0:
            raise ValueError(f"value_only_updates must be >= 0, got {value_only_updates}")
        if network is not None and not isinstance(network, QNetwork):
            raise TypeError(
                f"network must be a QNetwork (its gradient is written out here), got {type(network).__name__}"
            )
        self.device = torch.device(device)
        self.online = (network if network is not None else QNetwork()).to(self.device)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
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
        self.value_only_updates = value_only_updates
        self._value_mask = _value_stream_mask(self._flat, self.online)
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
            if self.updates < self.value_only_updates:
                self._grad.mul_(self._value_mask)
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
