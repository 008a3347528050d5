"""What `dacoop view` can be started with: speeds, controllers, checkpoints, the ViewerConfig,
and `build_controller`, which makes the controller they name.

No viser import, so the command line can offer the choices cheaply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dacoop.control.controllers import ControllerSpec

SPEEDS = {"0.1x": 0.1, "0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "5x": 5.0, "10x": 10.0, "max": math.inf}
"""Simulated time per wall time; "max" steps as fast as the machine goes."""
CONTROLLER_NAMES = {"policy": "learned policy (DACOOP)", "apf": "fixed APF", "modified-apf": "modified APF",
               "d3qn": "D3QN baseline"}
"""Controller keys (the --controller choices) and their names in the browser."""
APF_KINDS = ("apf", "modified-apf")
"""The keys with (eta, lambda) parameters; the others are learned policies."""
DEFAULT_POLICY = "default"
"""Checkpoint of the shipped DACOOP policy, as `dacoop.control.controllers.ControllerSpec` names it."""
D3QN_POLICY = "d3qn"
"""Checkpoint of the shipped D3QN baseline (24 headings), as `dacoop.control.policy` names it."""


@dataclass(frozen=True)
class ViewerConfig:
    """How the viewer starts; all but host, port and record_dir can be changed from the browser."""

    arena: str = "training"
    """Shipped arena name or path of an arena JSON file (watched for changes)."""
    n_pursuers: int | None = None
    """None: the arena's default team size."""
    controller: str | None = None
    """A CONTROLLER_NAMES key; None: the learned policy if its checkpoint loads, else fixed APF."""
    eta: float = 0.15
    lam: float = 0.5
    policy: str = DEFAULT_POLICY
    d3qn_policy: str = D3QN_POLICY
    shield: bool = False
    """Learned policies act through the safety shield (dacoop.control.shield)."""
    endgame: bool = False
    """Learned policies plan the way onto the capture ring once the evader stands still
    (dacoop.control.endgame; through the shield, whether or not `shield` is set)."""
    seed: int = 0
    speed: str = "1x"
    record_dir: str | None = None
    """Save every finished episode here (recording file and HTML page)."""
    allow_dirs: tuple[str, ...] = ()
    """Folders whose arena files the browser's "Arena file" box may load, beside the shipped
    arenas' folder and the folder of `arena` when that is a file."""
    host: str = "127.0.0.1"
    port: int = 8080
    end_pause_s: float = 1.5
    """How long a finished episode stays on screen before the next starts (0 at "max" speed)."""


def build_controller(kind: str, config: ViewerConfig, eta: float, lam: float):
    """(controller, the environment's settings it needs: action_space and observation) for a
    CONTROLLER_NAMES key; learned kinds may raise anything."""
    if kind in APF_KINDS:
        spec = ControllerSpec(kind=kind, eta=eta, lam=lam)
        return spec.build(), spec.env_settings()
    if kind not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
    spec = ControllerSpec(kind="policy", policy=config.policy if kind == "policy" else config.d3qn_policy,
                          shield=config.shield, endgame=config.endgame)
    controller, settings = spec.build(), spec.env_settings()
    action_space = settings["action_space"]
    # DACOOP's kind plays the generalist too: its side actions are the same pairs, with a side.
    wanted = ("dacoop", "dacoop-side") if kind == "policy" else ("heading",)
    if action_space not in wanted:
        raise ValueError(f"checkpoint {spec.policy!r} acts in the {action_space!r} action space, "
                         f"{CONTROLLER_NAMES[kind]} needs {' or '.join(map(repr, wanted))}")
    return controller, settings


def learned_controllers(config: ViewerConfig) -> tuple[dict, dict[str, str]]:
    """The learned controllers that load, and why each other one does not."""
    built, unavailable = {}, {}
    for kind in ("policy", "d3qn"):
        try:
            built[kind] = build_controller(kind, config, config.eta, config.lam)
        except Exception as error:  # a missing module, file or a mismatched checkpoint alike
            unavailable[kind] = f"{type(error).__name__}: {error}"
    return built, unavailable
