"""The shared pursuer Q-network (spec section 7), acting with it, and checkpoints.

QNetwork maps observations (B, 5 + 2k) (dacoop.sim.observation) to Q-values (B, 24). A Policy
is a network plus the PolicyMetadata that says what it was trained for; it acts for all
pursuers in one batched forward pass, by default through a numpy copy of the weights
(the torch call overhead is several times the arithmetic for a batch of 3).
PolicyController plays a policy as a pursuer controller (dacoop.control.controllers' interface).

A checkpoint is one torch file {"metadata": plain dict, "network": state dict}, readable
with torch.load(weights_only=True). Loading checks it against this code's observation
layout and action table and raises CheckpointMismatch saying what differs. Nothing here
imports the simulator, so a robot workstation can load a policy without pymunk.

    save_checkpoint("runs/a/ckpt.pt", net, PolicyMetadata.create("dacoop", "a", 3, "dacoop", 8000))
    policy = load_policy("runs/a/ckpt.pt", expect="dacoop")
    actions = policy.act(obs)  # obs (N, 9) float32 -> (N,) int64
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.resources
import itertools
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from dacoop import __version__
from dacoop.control.endgame import EndgameParams, EndgamePlanner
from dacoop.control.shield import ShieldParams, shielded_step
from dacoop.files import UserFileError, atomic_file, check_regular_file
from dacoop.sim.observation import LAYOUTS, N_LOCAL, SLOT_SIZE, layout_of_version
from dacoop.sim.params import ACTION_SPACES, ACTION_TABLE, N_ACTIONS, SIDES, heading_table

TEAMMATE_FEATURES = 128
HIDDEN = 128
HEAD_HIDDEN = 64

FORMAT_VERSION = 1


def dueling_combine(value: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
    """Q = V + A - mean(A) over actions; value (B, 1), advantage (B, n_actions)."""
    return value + advantage - advantage.mean(dim=1, keepdim=True)


def teammate_count(obs_width: int, n_local: int = N_LOCAL) -> int:
    """Number of teammate slots in an observation row of this width."""
    k, rest = divmod(obs_width - n_local, SLOT_SIZE)
    if k < 0 or rest:
        raise ValueError(f"observation width {obs_width} is not {n_local} + {SLOT_SIZE} k")
    return k


def epsilon_greedy(q_values: np.ndarray, epsilon: float, rng: np.random.Generator | None) -> np.ndarray:
    """The greedy actions (N,) of Q-values (N, A), each replaced by a uniform one with probability epsilon."""
    actions = q_values.argmax(axis=1)
    if epsilon > 0.0:
        if rng is None:
            raise ValueError("epsilon > 0 needs an rng (np.random.Generator)")
        n = len(actions)
        explore = rng.random(n) < epsilon
        actions = np.where(explore, rng.integers(0, q_values.shape[1], n), actions)
    return actions


class QNetwork(nn.Module):
    """Dueling Q-network shared by all pursuers, for any number of teammates.

    Each teammate slot goes through Linear(2, 128) + ReLU and the slot features are
    averaged, so the same weights serve 3 or 6 pursuers. A pursuer alone (no slots) gets
    zero features, the value the mean takes as it has nothing to average.

    This class is the one definition of the network: the numpy copy (NumpyWeights) and the
    learner's hand-written gradient walk its parts (``parts()``), so a layer added to a part
    here reaches both. ``teammate`` and ``trunk`` are a Linear, or a Sequential of Linear and
    ReLU layers, with a ReLU after every Linear; each head is a Sequential of two or more
    Linear layers with a ReLU between them.
    """

    def __init__(self, n_actions: int = N_ACTIONS, n_local: int = N_LOCAL):
        super().__init__()
        self.n_actions, self.n_local = n_actions, n_local
        self.teammate = nn.Linear(SLOT_SIZE, TEAMMATE_FEATURES)
        self.trunk = nn.Linear(n_local + TEAMMATE_FEATURES, HIDDEN)
        self.advantage = nn.Sequential(
            nn.Linear(HIDDEN, HEAD_HIDDEN), nn.ReLU(), nn.Linear(HEAD_HIDDEN, n_actions)
        )
        self.value = nn.Sequential(nn.Linear(HIDDEN, HEAD_HIDDEN), nn.ReLU(), nn.Linear(HEAD_HIDDEN, 1))

    def parts(self) -> NetworkParts:
        return NetworkParts(*(_linears(m) for m in (self.teammate, self.trunk, self.advantage, self.value)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values (B, n_actions) of observations (B, n_local + 2k)."""
        batch, width = obs.shape
        k = teammate_count(width, self.n_local)
        if k:
            slots = obs[:, self.n_local :].reshape(batch, k, SLOT_SIZE)
            features = torch.relu(self.teammate(slots)).mean(dim=1)
        else:
            features = obs.new_zeros(batch, self.parts().teammate[-1].out_features)
        hidden = torch.relu(self.trunk(torch.cat([obs[:, : self.n_local], features], dim=1)))
        return dueling_combine(self.value(hidden), self.advantage(hidden))


class NetworkParts(NamedTuple):
    """QNetwork's Linear layers, part by part, in the order they run."""

    teammate: list[nn.Linear]
    trunk: list[nn.Linear]
    advantage: list[nn.Linear]
    value: list[nn.Linear]


def _linears(part: nn.Module) -> list[nn.Linear]:
    layers = [part] if isinstance(part, nn.Linear) else [m for m in part.modules() if isinstance(m, nn.Linear)]
    if not layers:
        raise TypeError(f"a QNetwork part has no Linear layer: {part}")
    return layers


@dataclass(frozen=True)
class NumpyWeights:
    """The network's weights as float32 numpy arrays, laid out for x @ W (in, out).

    The two heads run as one: their first layers side by side in one matrix, their later
    layers block-diagonal, and their last layers with the dueling combination folded in:
    Q = V + A - mean(A) is linear in the heads' last hidden units, so it is one matrix.
    """

    teammate: tuple[tuple[np.ndarray, np.ndarray], ...]
    """(W, b) of each teammate layer, a ReLU after each."""
    trunk_local_w: np.ndarray
    trunk_features_w: np.ndarray
    """The trunk's first weight split by input: the local numbers' rows, the features' rows."""
    trunk_b: np.ndarray
    trunk: tuple[tuple[np.ndarray, np.ndarray], ...]
    """The trunk's later layers, a ReLU after each."""
    head: tuple[tuple[np.ndarray, np.ndarray], ...]
    """Both heads' layers joined, a ReLU between them; the last gives the Q-values."""

    @classmethod
    def of(cls, network: QNetwork) -> NumpyWeights:
        def w(layer: nn.Linear) -> np.ndarray:
            return layer.weight.detach().cpu().numpy().astype(np.float64).T

        def b(layer: nn.Linear) -> np.ndarray:
            return layer.bias.detach().cpu().numpy().astype(np.float64)

        def f32(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
            return tuple(np.ascontiguousarray(a, dtype=np.float32) for a in arrays)

        parts = network.parts()
        if len(parts.advantage) != len(parts.value) or len(parts.value) < 2:
            raise ValueError("NumpyWeights joins the two heads: they must have the same depth, at least 2")
        head = [f32(np.concatenate([w(parts.advantage[0]), w(parts.value[0])], axis=1),
                    np.concatenate([b(parts.advantage[0]), b(parts.value[0])]))]  # fmt: skip
        for adv, val in zip(parts.advantage[1:-1], parts.value[1:-1]):
            joined = np.zeros((adv.in_features + val.in_features, adv.out_features + val.out_features))
            joined[: adv.in_features, : adv.out_features] = w(adv)
            joined[adv.in_features :, adv.out_features :] = w(val)
            head.append(f32(joined, np.concatenate([b(adv), b(val)])))
        adv, val = parts.advantage[-1], parts.value[-1]
        # Q_j = V + A_j - mean(A) for each action j: advantage columns centred, value added to all.
        q_w = np.concatenate(
            [w(adv) - w(adv).mean(axis=1, keepdims=True), np.repeat(w(val), network.n_actions, axis=1)]
        )
        head.append(f32(q_w, b(adv) - b(adv).mean() + b(val)))
        first, *rest = parts.trunk
        first_w = w(first)
        return cls(
            teammate=tuple(f32(w(layer), b(layer)) for layer in parts.teammate),
            trunk_local_w=f32(first_w[: network.n_local])[0],
            trunk_features_w=f32(first_w[network.n_local :])[0],
            trunk_b=f32(b(first))[0],
            trunk=tuple(f32(w(layer), b(layer)) for layer in rest),
            head=tuple(head),
        )

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """Q-values (N, n_actions) float32, the same function as QNetwork.forward."""
        n, width = obs.shape
        n_local = len(self.trunk_local_w)
        k = teammate_count(width, n_local)
        hidden = obs[:, :n_local] @ self.trunk_local_w + self.trunk_b
        if k:
            features = obs[:, n_local:].reshape(n * k, SLOT_SIZE)
            for w, b in self.teammate:
                features = np.maximum(features @ w + b, 0.0)
            hidden += (features.reshape(n, k, -1).sum(axis=1) / k) @ self.trunk_features_w
        np.maximum(hidden, 0.0, out=hidden)
        for w, b in self.trunk + self.head[:-1]:
            hidden = np.maximum(hidden @ w + b, 0.0)
        w, b = self.head[-1]
        return hidden @ w + b


def action_table(action_space: str) -> tuple[tuple[float, float], ...]:
    """This code's actions: (eta, lambda) pairs for "dacoop"; for "heading", the new heading
    as a unit (x, y) in the pursuer's own frame (+x its current heading); for "dacoop-side",
    the pairs once for each wall-following side (dacoop.sim.params.SIDES, side a // 24)."""
    if action_space == "dacoop":
        return ACTION_TABLE
    if action_space == "dacoop-side":
        return ACTION_TABLE * len(SIDES)
    if action_space == "heading":
        return tuple((x, y) for x, y in heading_table(N_ACTIONS).tolist())
    raise ValueError(f"action space must be one of {ACTION_SPACES}, got {action_space!r}")


@dataclass(frozen=True)
class PolicyMetadata:
    """What a network was trained for and how well it did; stored in its checkpoint."""

    format_version: int
    layout_version: str
    """The observation layout (a version in dacoop.sim.observation.LAYOUTS) the network reads."""
    action_space: str
    """"dacoop" (APF parameter pairs) or "heading" (the D3QN baseline)."""
    action_table: tuple[tuple[float, float], ...]
    """Action index -> (eta, lambda), or the new heading (x, y) in the pursuer's frame."""
    arena: str
    n_pursuers: int
    """Team size during training; the network itself takes any team size."""
    recipe: str
    episodes: int
    """Training episodes behind these weights."""
    success_rate: float | None
    """Measured success rate in [0, 1], or None if not evaluated."""
    package_version: str
    created: str
    """ISO 8601 UTC time the metadata was made."""

    @classmethod
    def create(
        cls,
        action_space: str,
        arena: str,
        n_pursuers: int,
        recipe: str,
        episodes: int,
        success_rate: float | None = None,
        layout: str = "paper",
    ) -> PolicyMetadata:
        """Metadata for a network trained now with this code's layout and action table."""
        return cls(
            format_version=FORMAT_VERSION,
            layout_version=LAYOUTS[layout].version,
            action_space=action_space,
            action_table=action_table(action_space),
            arena=arena,
            n_pursuers=n_pursuers,
            recipe=recipe,
            episodes=episodes,
            success_rate=success_rate,
            package_version=__version__,
            created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        )

    @property
    def n_actions(self) -> int:
        return len(self.action_table)

    @property
    def layout(self) -> str:
        """The layout's name in dacoop.sim.observation.LAYOUTS."""
        return layout_of_version(self.layout_version)

    @property
    def n_local(self) -> int:
        return LAYOUTS[self.layout].n_local

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str) -> PolicyMetadata:
        names = {f.name for f in dataclasses.fields(cls)}
        missing, unknown = names - data.keys(), data.keys() - names
        if missing or unknown:
            raise CheckpointMismatch(
                f"{source}: metadata fields missing {sorted(missing)}, unknown {sorted(unknown)}"
            )
        for name, kind in _METADATA_TYPES.items():
            value = data[name]
            if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
                raise CheckpointMismatch(f"{source}: metadata field {name} should be {_type_name(kind)}, "
                                         f"found {type(value).__name__} {value!r:.40}")
        rows = data["action_table"]
        if not all(isinstance(row, (list, tuple)) and len(row) == 2 and all(_is_number(v) for v in row) for row in rows):
            raise CheckpointMismatch(f"{source}: metadata field action_table should be a list of number pairs")
        table = tuple(tuple(float(v) for v in row) for row in rows)
        return cls(**{**data, "action_table": table})


_METADATA_TYPES = {"format_version": int, "layout_version": str, "action_space": str, "action_table": (list, tuple),
                   "arena": str, "n_pursuers": int, "recipe": str, "episodes": int,
                   "success_rate": (int, float, type(None)), "package_version": str, "created": str}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _type_name(kind) -> str:
    names = {int: "an integer", str: "a string", (list, tuple): "a list", (int, float, type(None)): "a number or null"}
    return names[kind]


class CheckpointMismatch(ValueError):
    """A checkpoint that does not fit this code or the environment it is meant for."""


class Policy:
    """A Q-network and its metadata, acting greedily or epsilon-greedily for a batch of pursuers.

    backend "numpy" acts through a copy of the weights (fast for small batches; call
    refresh() after the network's weights change); "torch" calls the network itself.
    """

    def __init__(self, network: QNetwork, metadata: PolicyMetadata, backend: str = "numpy"):
        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend must be 'numpy' or 'torch', got {backend!r}")
        if network.n_actions != metadata.n_actions:
            raise ValueError(
                f"network has {network.n_actions} actions, metadata's table {metadata.n_actions}"
            )
        self.network = network
        self.metadata = metadata
        self.backend = backend
        self.refresh()

    def refresh(self) -> None:
        """Take a fresh copy of the network's weights for the numpy backend."""
        self._weights = NumpyWeights.of(self.network) if self.backend == "numpy" else None

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values (N, n_actions) float32 for observations (N, D), in one forward pass."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2:
            raise ValueError(f"obs must be (N, D), got shape {obs.shape}")
        if self._weights is not None:
            return self._weights.forward(obs)
        with torch.inference_mode():
            return self.network(torch.from_numpy(obs)).numpy()

    def act(
        self, obs: np.ndarray, epsilon: float = 0.0, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Actions (N,) int64: greedy, each replaced by a uniform one with probability epsilon."""
        return epsilon_greedy(self.q_values(obs), epsilon, rng)


class PolicyController:
    """A policy as a pursuer controller (the interface of dacoop.control.controllers): one env step
    with the greedy actions, or with a shield (dacoop.control.shield) the shield's, and with an
    endgame (dacoop.control.endgame, which needs the shield) the planned headings once the evader
    stands still. The step's Q-values stay in q_values for the viewer, which pursuers did not
    take their greedy action in shielded, and which of those followed the plan in planned."""

    def __init__(self, policy: Policy, shield: ShieldParams | None = None, endgame: EndgameParams | None = None):
        if endgame is not None and shield is None:
            raise ValueError("the endgame planner acts through the safety shield: give a shield too")
        self.policy, self.shield = policy, shield
        self.planner = None if endgame is None else EndgamePlanner(endgame)
        md = policy.metadata
        self.name = f"policy ({md.recipe}, {md.episodes} episodes, {md.action_space} actions)"
        if shield is not None:
            self.name += f" + shield ({shield.margin_m:g} m)"
        if endgame is not None:
            self.name += " + endgame"
        self.q_values: np.ndarray | None = None
        self.shielded: np.ndarray | None = None
        self.planned: tuple[int, ...] = ()

    def step(self, env: Any, obs: np.ndarray, overrides: Any = None):
        if env.action_space != self.policy.metadata.action_space:
            raise ValueError(
                f"the policy acts in action space {self.policy.metadata.action_space!r}, "
                f"the environment in {env.action_space!r}"
            )
        if env.layout_version != self.policy.metadata.layout_version:
            raise CheckpointMismatch(
                f"the policy reads observation layout {self.policy.metadata.layout_version}, "
                f"the environment gives {env.layout_version}"
            )
        self.q_values = self.policy.q_values(obs)
        if self.shield is None:
            return env.step(self.q_values.argmax(axis=1), overrides)
        look = env.lookahead()
        wanted = {} if self.planner is None else self.planner.headings(look, env.arena.size_m, env.obstacle_clearance)
        result, stepped = shielded_step(env, self.q_values, self.shield, wanted=wanted, overrides=overrides, look=look)
        self.shielded, self.planned = result.shielded, tuple(wanted)
        return stepped


def save_checkpoint(path: str | os.PathLike, network: QNetwork, metadata: PolicyMetadata) -> None:
    """Write network weights and metadata to one torch file, atomically."""
    if network.n_actions != metadata.n_actions:
        raise ValueError(f"network has {network.n_actions} actions, metadata's table {metadata.n_actions}")
    state = {name: t.detach().cpu() for name, t in network.state_dict().items()}
    with atomic_file(path) as f:
        torch.save({"metadata": metadata.to_dict(), "network": state}, f)


def _read(path: str | os.PathLike) -> dict[str, Any]:
    try:
        check_regular_file(path)
    except UserFileError as error:
        raise CheckpointMismatch(f"{path}: not a readable checkpoint ({error.reason})") from None
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # torch's own explanation of weights_only runs to six lines
        raise CheckpointMismatch(f"{path}: not a readable checkpoint (not a torch file of tensors and plain data)") from None
    except Exception as e:  # what is not a checkpoint fails in many ways: IndexError for text, a truncated zip
        first = (str(e).strip().splitlines() or [""])[0][:120]
        raise CheckpointMismatch(f"{path}: not a readable checkpoint ({type(e).__name__}{': ' + first if first else ''})") from None
    if isinstance(data, dict) and data.keys() == set(RELEASE_LAYERS_KEYS):
        return _from_release(data)
    if not isinstance(data, dict) or data.keys() != {"metadata", "network"}:
        raise CheckpointMismatch(f"{path}: not a dacoop checkpoint (expected keys metadata, network, or the "
                                 f"authors' release's layer1 ... layer6)")
    return data


RELEASE_LAYERS = {"layer1": "teammate", "layer2": "trunk", "layer3": "advantage.0", "layer5": "advantage.2",
                  "layer4": "value.0", "layer6": "value.2"}
"""The authors' release's Q-network (a bare state dict) by our layer names: layer1 over each
teammate slot, layer2 over the 5 local numbers and the pooled feature, layer3 + layer5 the
advantage head, layer4 + layer6 the value head. Its teammates are pooled by their mean in
training, as ours; its evaluation script took their median, which this code does not do."""
RELEASE_LAYERS_KEYS = tuple(f"{layer}.{part}" for layer in RELEASE_LAYERS for part in ("weight", "bias"))


def _from_release(state: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint of the authors' release as this code's {metadata, network}."""
    network = {f"{ours}.{part}": state[f"{theirs}.{part}"] for theirs, ours in RELEASE_LAYERS.items()
               for part in ("weight", "bias")}
    metadata = PolicyMetadata.create("dacoop", "training", 3, "the authors' release (converted on load)", 0)
    return {"metadata": metadata.to_dict(), "network": network}


def read_metadata(path: str | os.PathLike) -> PolicyMetadata:
    """A checkpoint's metadata, unchecked (for listing and describing checkpoints)."""
    return PolicyMetadata.from_dict(_read(path)["metadata"], str(path))


def check_fits(metadata: PolicyMetadata, source: str, expect: str | None = None) -> None:
    """Raise CheckpointMismatch unless metadata fits this code (and action space `expect`)."""
    if metadata.format_version != FORMAT_VERSION:
        raise CheckpointMismatch(
            f"{source}: checkpoint format is {metadata.format_version!r}, this code reads {FORMAT_VERSION!r}"
        )
    try:
        layout_of_version(metadata.layout_version)
    except ValueError as e:
        raise CheckpointMismatch(f"{source}: {e}") from None
    if expect is not None and metadata.action_space != expect:
        raise CheckpointMismatch(
            f"{source}: action space is {metadata.action_space!r}, this environment uses {expect!r}"
        )
    if metadata.action_space not in ACTION_SPACES:
        raise CheckpointMismatch(f"{source}: unknown action space {metadata.action_space!r}")
    ours = action_table(metadata.action_space)
    if metadata.n_actions != len(ours):
        raise CheckpointMismatch(
            f"{source}: {metadata.n_actions} actions, this environment's {metadata.action_space!r} has {len(ours)}"
        )
    theirs = np.asarray(metadata.action_table)
    if not np.allclose(theirs, ours, rtol=0.0, atol=1e-9):
        first = int(np.flatnonzero(~np.isclose(theirs, ours, rtol=0.0, atol=1e-9).all(axis=1))[0])
        raise CheckpointMismatch(
            f"{source}: action table differs from this environment's {metadata.action_space!r} "
            f"table first at action {first}: {metadata.action_table[first]} vs {ours[first]}"
        )


def average_policies(paths: list[str | os.PathLike]) -> Policy:
    """One policy whose weights are the mean of the checkpoints' (all of one action space).

    Late checkpoints of one run, trained with a small learning rate, lie close together;
    their mean acts about as well as the best of them (within half a point in our runs,
    docs/results.md) and spares picking one whose success is a point of luck. The metadata
    is the latest checkpoint's, with the averaging in its recipe and no measured success.
    """
    if not paths:
        raise ValueError("give at least one checkpoint to average")
    policies = [load_policy(path) for path in paths]
    first = policies[0].metadata
    for path, policy in zip(paths, policies):
        if policy.metadata.action_space != first.action_space:
            raise CheckpointMismatch(f"{path}: action space is {policy.metadata.action_space!r}, "
                                     f"{paths[0]} has {first.action_space!r}: they cannot be averaged")
    states = [policy.network.state_dict() for policy in policies]
    network = QNetwork(first.n_actions, first.n_local)
    network.load_state_dict({name: torch.stack([state[name] for state in states]).mean(dim=0) for name in states[0]})
    network.eval()
    episodes = sorted(policy.metadata.episodes for policy in policies)
    last = max(policies, key=lambda policy: policy.metadata.episodes).metadata
    span = f"episode {episodes[0]}" if episodes[0] == episodes[-1] else f"episodes {episodes[0]}-{episodes[-1]}"
    recipe = f"{last.recipe}, mean of {len(policies)} checkpoint{'s' * (len(policies) != 1)} ({span})"
    return Policy(network, PolicyMetadata.create(last.action_space, last.arena, last.n_pursuers, recipe, last.episodes))


SIDE_DISCOUNT = 0.01
"""How much less widen() values a pair with a chosen side than the rule's, so that its greedy
choice stays the original's (an exact tie would leave it to rounding)."""


def widen(policy: Policy, layout: str, action_space: str) -> Policy:
    """The policy as a network of a wider layout and/or the side actions that chooses as it does.

    Issue 28's variant reads more than the paper's numbers and decides more, but the paper's
    policy is already good in arena (a): starting from it, training learns what the scan and
    the sides add instead of relearning pursuit from nothing. The new inputs start with zero
    weight; a "dacoop-side" action starts as its pair under the rule, SIDE_DISCOUNT less valued.
    """
    old = policy.metadata
    if layout != old.layout and LAYOUTS[layout].extends != old.layout:
        raise CheckpointMismatch(f"a {old.layout!r}-layout policy cannot be widened to the {layout!r} layout")
    if (old.action_space, action_space) not in (("dacoop", "dacoop-side"), (action_space, action_space)):
        raise CheckpointMismatch(f"a policy of the {old.action_space!r} actions cannot be widened to {action_space!r}")
    network = QNetwork(len(action_table(action_space)), LAYOUTS[layout].n_local)
    trunk, last = network.parts().trunk[0], network.parts().advantage[-1]
    repeat = network.n_actions // old.n_actions
    with torch.no_grad():
        for before, after in zip(itertools.chain(*policy.network.parts()), itertools.chain(*network.parts())):
            weight, bias = before.weight, before.bias
            if after is trunk:  # the new inputs sit between the old local numbers and the teammate features
                zeros = weight.new_zeros(len(weight), network.n_local - old.n_local)
                weight = torch.cat([weight[:, : old.n_local], zeros, weight[:, old.n_local :]], dim=1)
            if after is last:
                weight, bias = weight.repeat(repeat, 1), bias.repeat(repeat)
                bias[old.n_actions :] -= SIDE_DISCOUNT
            after.weight.copy_(weight)
            after.bias.copy_(bias)
    network.eval()
    metadata = dataclasses.replace(old, layout_version=LAYOUTS[layout].version, action_space=action_space,
                                   action_table=action_table(action_space),
                                   recipe=f"{old.recipe}, widened to {layout} / {action_space}")
    return Policy(network, metadata)


SHIPPED_POLICIES = {"default": "dacoop.pt", "d3qn": "d3qn.pt"}
"""Names of the checkpoints in the package (dacoop/policies/)."""


def resolve_policy(name_or_path: str | os.PathLike) -> Path:
    """The file of a shipped policy name ("default", "d3qn") or a checkpoint path."""
    name = str(name_or_path)
    if name not in SHIPPED_POLICIES:
        return Path(name)
    path = Path(str(importlib.resources.files("dacoop.policies") / SHIPPED_POLICIES[name]))
    if not path.exists():
        raise FileNotFoundError(f"no shipped policy {name!r} in this installation ({path}); "
                                f"train one with `dacoop train` and pass its checkpoint path")
    return path


def load_policy(path: str | os.PathLike, expect: str | None = None, backend: str = "numpy") -> Policy:
    """The checkpoint's policy, checked against this code's layout and action tables.

    path is a checkpoint file or a shipped name (SHIPPED_POLICIES); expect names the action
    space the caller will drive ("dacoop" or "heading").
    """
    path = resolve_policy(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    data = _read(path)
    metadata = PolicyMetadata.from_dict(data["metadata"], str(path))
    check_fits(metadata, str(path), expect)
    network = QNetwork(metadata.n_actions, metadata.n_local)
    try:
        network.load_state_dict(data["network"])
    except RuntimeError as e:
        raise CheckpointMismatch(f"{path}: weights do not fit the network: {e}") from e
    bad = [name for name, tensor in network.state_dict().items() if not torch.isfinite(tensor).all()]
    if bad:
        raise CheckpointMismatch(f"{path}: weights are not all finite numbers (NaN or infinite in {', '.join(bad)})")
    network.eval()
    return Policy(network, metadata, backend)
