"""dacoop: multi-robot cooperative pursuit with potential-field-enhanced reinforcement learning.

>>> from dacoop import PursuitEnv, load_policy
>>> env = PursuitEnv(arena="training", n_pursuers=3, mode="eval")
>>> obs, info = env.reset(seed=0)
>>> obs, rewards, terminated, truncated, info = env.step(load_policy("default").act(obs))

The sub-packages show the layers, bottom to top: ``dacoop.sim`` (the world and the
environment), ``dacoop.control`` (controllers, policies, evaluation), ``dacoop.learning``
(training), and ``dacoop.viewer`` and ``dacoop.robots`` on top.
"""

from __future__ import annotations

__version__ = "0.1.0"

_PUBLIC = {
    "PursuitEnv": "dacoop.sim.env", "Snapshot": "dacoop.sim.env",
    "Arena": "dacoop.sim.arena", "ArenaError": "dacoop.sim.arena", "load_arena": "dacoop.sim.arena",
    "Policy": "dacoop.control.policy", "load_policy": "dacoop.control.policy",
    "ControllerSpec": "dacoop.control.controllers", "evaluate": "dacoop.control.evaluate",
}
__all__ = [*_PUBLIC, "__version__"]


def __getattr__(name: str):
    # Lazy, so `import dacoop` (e.g. for the CLI or a policy checkpoint) pulls in neither pymunk nor torch.
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'dacoop' has no attribute {name!r}")
