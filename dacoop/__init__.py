"""dacoop: multi-robot cooperative pursuit with potential-field-enhanced reinforcement learning.

>>> from dacoop import PursuitEnv
>>> env = PursuitEnv(arena="training", n_pursuers=3, mode="eval")
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["PursuitEnv", "Snapshot", "Arena", "ArenaError", "load_arena", "__version__"]


def __getattr__(name: str):
    # Lazy, so `import dacoop` (e.g. for the CLI or a policy checkpoint) does not pull in pymunk.
    if name in ("PursuitEnv", "Snapshot"):
        from dacoop import env

        return getattr(env, name)
    if name in ("Arena", "ArenaError", "load_arena"):
        from dacoop import arena

        return getattr(arena, name)
    raise AttributeError(f"module 'dacoop' has no attribute {name!r}")
