"""Pursuer controllers that need no learning, and the one interface every controller has.

A controller plays one step of an environment: ``controller.step(env, obs, overrides)``
returns what ``env.step`` returns. The APF controllers call ``env.step_parameters`` with
their (eta, lambda); learned policies (``dacoop.control.policy``) call ``env.step`` with action
indices. Controllers are described by a small picklable ``ControllerSpec`` so evaluation
workers and the viewer can build them.

The modified APF (the paper's baseline) scales both parameters by
``min(1, d / full_distance_m)`` with d the pursuer's distance to the evader: full strength
from 2 m (the sensing range) out, shrinking linearly to 0 at the evader. The paper says
only that they shrink to 0 with the distance; this linear schedule is our choice.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from dacoop.arguments import non_negative
from dacoop.control.endgame import EndgameParams
from dacoop.control.shield import ShieldParams

if TYPE_CHECKING:  # (annotations only: the CLI imports this module to build its parser)
    from dacoop.sim.env import PursuitEnv

class Controller(Protocol):
    """What drives the pursuers, one step at a time: the APF controllers here, a learned
    policy (``dacoop.control.policy.PolicyController``), and the viewer's and robots' loops
    that wrap one. ``step`` returns what ``env.step`` returns; overrides are the agents driven
    by hand this step (``PursuitEnv.step``)."""

    name: str

    def step(self, env: PursuitEnv, obs: np.ndarray, overrides: Mapping | None = None) -> tuple: ...


CONTROLLERS = ("apf", "modified-apf", "policy")
DEFAULT_PARAMETERS = {"apf": (0.15, 0.5), "modified-apf": (0.15, 0.25)}
"""(eta, lambda) when none is given: the APF's pair, and the modified APF's best start (README)."""


class FixedApf:
    """The same (eta, lambda) for every pursuer, every step."""

    def __init__(self, eta: float, lam: float):
        self.eta, self.lam = float(eta), float(lam)
        self.name = f"APF (eta {self.eta:g}, lambda {self.lam:g})"

    def step(self, env: PursuitEnv, obs: np.ndarray, overrides: Mapping | None = None):
        return env.step_parameters(self.eta, self.lam, overrides)


class ModifiedApf:
    """(eta, lambda) shrinking linearly to 0 as a pursuer closes in on the evader."""

    def __init__(self, eta: float, lam: float, full_distance_m: float = 2.0):
        self.eta, self.lam, self.full_distance_m = float(eta), float(lam), float(full_distance_m)
        self.name = f"modified APF (eta {self.eta:g}, lambda {self.lam:g} at {self.full_distance_m:g} m)"

    def step(self, env: PursuitEnv, obs: np.ndarray, overrides: Mapping | None = None):
        distance = obs[:, 2].astype(float) * env.world.observation_scale_m
        scale = np.minimum(1.0, distance / self.full_distance_m)
        return env.step_parameters(self.eta * scale, self.lam * scale, overrides)


@dataclass(frozen=True)
class ControllerSpec:
    """What to build: kind "apf" or "modified-apf" with eta and lam, or "policy" with a
    checkpoint, and for a policy optionally the safety shield (dacoop.control.shield) and the endgame
    planner (dacoop.control.endgame, which acts through the shield)."""

    kind: str = "apf"
    eta: float = 0.15
    lam: float = 0.5
    policy: str = "default"
    shield: bool = False
    endgame: bool = False

    def __post_init__(self):
        if self.shield and self.kind != "policy":
            raise ValueError(f"the safety shield ranks a learned policy's actions; the {self.kind} controller has none")
        if self.endgame and self.kind != "policy":
            raise ValueError(f"the endgame planner acts through the safety shield, for a learned policy; "
                             f"the {self.kind} controller has none")

    def build(self, shield: ShieldParams = ShieldParams(), endgame: EndgameParams = EndgameParams()) -> Controller:
        """The controller, with these settings for the shield and the endgame planner where
        the spec asks for them (the robot loop tunes them to real robots)."""
        if self.kind == "apf":
            return FixedApf(self.eta, self.lam)
        if self.kind == "modified-apf":
            return ModifiedApf(self.eta, self.lam)
        if self.kind == "policy":
            from dacoop.control.policy import PolicyController, load_policy

            return PolicyController(load_policy(self.policy), shield if self.shield or self.endgame else None,
                                    endgame if self.endgame else None)
        raise ValueError(f"unknown controller {self.kind!r}; choose one of {CONTROLLERS}")

    @property
    def label(self) -> str:
        """A short name for figures and tables: "policy default + shield", "modified-apf"."""
        name = f"policy {self.policy}" if self.kind == "policy" else self.kind
        return name + " + shield" * (self.shield or self.endgame) + " + endgame" * self.endgame

    def action_space(self) -> str:
        """The environment action space this controller needs."""
        if self.kind != "policy":
            return "dacoop"
        from dacoop.control.policy import load_policy

        return load_policy(self.policy).metadata.action_space

    def observation(self) -> str:
        """The environment observation layout (dacoop.sim.observation.LAYOUTS) this controller reads."""
        if self.kind != "policy":
            return "paper"
        from dacoop.control.policy import read_metadata, resolve_policy

        return read_metadata(resolve_policy(self.policy)).layout

    def env_settings(self) -> dict[str, str]:
        """The PursuitEnv settings this controller needs: action_space and observation."""
        return {"action_space": self.action_space(), "observation": self.observation()}


def controller_spec(kind: str, eta: float | None = None, lam: float | None = None,
                    policy: str = "default", shield: bool = False, endgame: bool = False) -> ControllerSpec:
    """A ControllerSpec with the kind's default (eta, lambda) where none is given; kind "d3qn"
    is the policy kind with the shipped D3QN baseline (unless another checkpoint is given)."""
    if kind == "d3qn":
        kind, policy = "policy", "d3qn" if policy == "default" else policy
    default_eta, default_lam = DEFAULT_PARAMETERS.get(kind, DEFAULT_PARAMETERS["apf"])
    return ControllerSpec(kind, default_eta if eta is None else eta, default_lam if lam is None else lam, policy,
                          shield, endgame)


def spec_from_args(args, kind: str | None = None) -> ControllerSpec:
    """The ControllerSpec that add_controller_arguments' options ask for (kind: in place of --controller)."""
    return controller_spec(kind or args.controller, args.eta, args.lam, args.policy, args.shield, args.endgame)


def add_controller_arguments(parser, default: str | None, default_help: str) -> None:
    """--controller, --policy, --eta and --lambda, the same for every command that runs pursuers."""
    parser.add_argument("--controller", choices=(*CONTROLLERS, "d3qn"), default=default,
                        help=f"pursuer controller; d3qn: the shipped D3QN baseline policy ({default_help})")
    parser.add_argument("--policy", default="default", help="checkpoint path, or 'default' for the shipped DACOOP policy")
    eta, lam = (", ".join(f"{kind} {pair[i]:g}" for kind, pair in DEFAULT_PARAMETERS.items()) for i in (0, 1))
    parser.add_argument("--eta", type=non_negative, help=f"APF obstacle gain eta (default: {eta})")
    parser.add_argument("--lambda", dest="lam", type=non_negative, help=f"APF teammate parameter lambda in m (default: {lam})")
    parser.add_argument("--shield", action="store_true",
                        help="a learned policy takes its best action that is safe one step ahead (dacoop.control.shield; "
                             "not part of DACOOP)")
    parser.add_argument("--endgame", action="store_true",
                        help="once the evader stands still, the pursuers still hunting follow a planned way onto "
                             "the capture ring (dacoop.control.endgame; acts through the shield; not part of DACOOP)")
