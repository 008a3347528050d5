"""A policy under the authors' release's rules, where the simulator departs from them.

The simulator has solid robots and walls (pymunk), and keeps the evader's obstacle law
finite and repulsive at any distance. The authors' release moves robots by velocity * dt
with nothing solid, so a robot may overlap a wall; it applies the law as written, which
changes sign once the evader's centre is within a robot radius of a wall point and then
pulls it in; and it freezes the evader for good once its centre is within 0.03 m of an
obstacle point. This script plays the episodes of `dacoop eval` (same seeds) four ways:

- simulator: as shipped;
- kinematic: robots move by velocity * dt with no contact solving, so a collision is the
  distance test alone (a centre within 0.1 m of an obstacle or 0.2 m of a teammate);
- release: kinematic, and the evader's law and freeze as the release has them;
- release, counted as theirs: as release, and a collision counted as the authors' evaluation
  script (`Codes/validation_batch.py`) counts it: it does not end the episode; the pursuer
  stands still while its distance test holds (for good against a wall or a teammate that
  stands too), and the episode succeeds if every pursuer captures before step 1000. (Their
  script also makes such a pursuer an obstacle point for the others and widens everyone's
  capture distance to 0.3 m while it stands; those two are left out here.)
- kinematic, captured passable: as kinematic, and a pursuer that has captured is no longer a
  teammate to collide with (it stays an obstacle point for the others' field and
  observation). This asks whether the paper's runs with 4 to 6 pursuers, for which the
  release has no code, counted the contacts with captured teammates that end most of our
  episodes with larger teams.

    python scripts/release_rules.py --episodes 1000 --seed 1000
    python scripts/release_rules.py --pursuers 5 --episodes 1000 --seed 1000
"""

from __future__ import annotations

import argparse
import math
from contextlib import nullcontext
from unittest import mock

import numpy as np

import dacoop.sim.evader
from dacoop import PursuitEnv
from dacoop.arguments import add_shared
from dacoop.control.controllers import add_controller_arguments, spec_from_args
from dacoop.control.evaluate import OUTCOMES, EpisodeResult, EvalResult, episode_seed, play_episode
from dacoop.sim.physics import Contacts, Physics

FREEZE_M = 0.03
"""The release stops the evader once its centre is this close to an obstacle point."""


RULES = {
    "simulator": None,
    "kinematic": dict(evader_law=False),
    "release": dict(evader_law=True),
    "release, counted as theirs": dict(evader_law=True, their_count=True),
    "kinematic, captured passable": dict(evader_law=False, pass_captured=True),
}
"""Each rule set's ReleaseEnv settings (None: the simulator as shipped)."""


class KinematicPhysics(Physics):
    """Robots moved by velocity * dt, nothing solid; only the obstacle queries of Physics."""

    def step(self, velocities, dt_s: float) -> Contacts:
        self.positions = self.positions + np.asarray(velocities, dtype=float) * dt_s
        # No contacts: the environment's distance tests decide collisions on their own.
        return Contacts([False] * self.n_pursuers, [False] * self.n_pursuers)


def release_gain(distance_m: float, eta: float, influence_m: float, radius_m: float) -> float:
    """The obstacle law as the release computes it: no floor, so it attracts inside a radius."""
    if not distance_m < influence_m:
        return 0.0
    surface_m = (distance_m - radius_m) or 1e-12
    return eta * (1.0 / surface_m - 1.0 / influence_m) / (surface_m * surface_m * max(distance_m, 1e-12))


class ReleaseEnv(PursuitEnv):
    """Kinematic robots; with evader_law, the evader frozen within FREEZE_M of an obstacle
    point (its obstacle law is release_gain while play() runs it)."""

    def __init__(self, arena: str, n_pursuers: int | None, evader_law: bool, their_count: bool = False,
                 pass_captured: bool = False, **kwargs):
        super().__init__(arena, n_pursuers, **kwargs)
        self.physics = KinematicPhysics(self.arena, self.n, self.world.robot_radius_m)
        self.evader_law, self.their_count, self.pass_captured = evader_law, their_count, pass_captured
        self.froze = False
        self.standing: list[int] = []
        """With their_count: the pursuers that collided in the last step, held still in the next."""

    def reset(self, seed=None, options=None):
        self.froze, self.standing = False, []
        return super().reset(seed, options)

    def _advance(self, hs, overrides, corrections=None):
        if not self.their_count:
            return super()._advance(hs, overrides, corrections)
        held = {i: (0.0, 0.0) for i in self.standing}
        obs, rewards, terminated, truncated, info = super()._advance(hs, {**held, **(overrides or {})}, corrections)
        self.standing = np.flatnonzero(self.collided).tolist()
        if self.outcome == "collision":
            self.outcome = info["outcome"] = "timeout" if self.step_count >= self.world.max_steps else None
            terminated, truncated = False, self.outcome == "timeout"
        return obs, rewards, terminated, truncated, info

    def _sense(self) -> None:
        super()._sense()
        if self.pass_captured:  # the collision test sees the teammates still hunting only
            self._teammate_distance = [
                min((d for d, done in zip(row, self._captured) if not done), default=math.inf)
                for row in self._pair_distance
            ]

    def _evader_velocity(self) -> list[float]:
        if self.evader_law and not self._any_captured:
            evader = self.physics.positions[self.n]
            if self.froze or min(math.dist(evader, p) for p in self._evader_points) < FREEZE_M:
                self.froze = True
                self._evader_mode, self._evader_force = "frozen", (0.0, 0.0)
                return [0.0, 0.0]
        return super()._evader_velocity()


def play(env: PursuitEnv, controller, seed: int, episodes: int) -> tuple[EvalResult, int]:
    """The episodes' results, and in how many of them the evader froze."""
    result, froze = EvalResult(controller.name, env.arena.name, env.n, seed), 0
    release_law = isinstance(env, ReleaseEnv) and env.evader_law
    with mock.patch.object(dacoop.sim.evader, "repulsion_gain", release_gain) if release_law else nullcontext():
        for k in range(episodes):
            result.episodes.append(EpisodeResult(k, *play_episode(env, controller, episode_seed(seed, k))))
            froze += release_law and env.froze
    return result, froze


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_controller_arguments(parser, "policy", "default: the learned policy given by --policy")
    add_shared(parser, "--arena", "--pursuers", "--episodes", "--seed", seed=1000)
    parser.add_argument("--rules", nargs="+", choices=list(RULES), default=list(RULES),
                        help="which rules to play (default: all)")
    args = parser.parse_args()
    spec = spec_from_args(args)
    controller = spec.build()
    print(f"{controller.name}, {args.arena}, {args.episodes} episodes (seed {args.seed}):")
    common = dict(mode="eval", action_space=spec.action_space())
    for rules in args.rules:
        settings = RULES[rules]
        env = (PursuitEnv(args.arena, args.pursuers, **common) if settings is None
               else ReleaseEnv(args.arena, args.pursuers, **settings, **common))
        result, froze = play(env, controller, args.seed, args.episodes)
        rates = ", ".join(f"{o} {100 * result.rate(o):.1f} %" for o in OUTCOMES)
        steps = result.mean_capture_steps()
        mean = "-" if steps is None else f"{steps:.1f}"
        print(f"  {rules:28s}  {rates}, mean capture time {mean} steps, evader frozen in {froze} episodes")


if __name__ == "__main__":
    main()
