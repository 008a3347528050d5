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
from typing import NamedTuple

from dacoop import PursuitEnv, load_arena
from dacoop.arguments import add_shared
from dacoop.control.controllers import add_controller_arguments, spec_from_args
from dacoop.control.evaluate import OUTCOMES, EpisodeResult, EvalResult, episode_seed, play_episode
from dacoop.sim.params import ROBOT_RADIUS_M, CollisionRules, EvaderParams
from dacoop.sim.physics import KinematicPhysics

FREEZE_M = 0.03
"""The release stops the evader once its centre is this close to an obstacle point."""
RELEASE_EVADER = EvaderParams(floored_law=False, freeze_m=FREEZE_M)


class Rules(NamedTuple):
    """One way to play: the environment's settings that differ from the simulator's."""

    kinematic: bool = False
    """Robots moved by velocity * dt (KinematicPhysics), not pymunk's solid bodies."""
    evader: EvaderParams = EvaderParams()
    collisions: CollisionRules = CollisionRules()


RULES = {
    "simulator": Rules(),
    "kinematic": Rules(kinematic=True),
    "release": Rules(kinematic=True, evader=RELEASE_EVADER),
    "release, counted as theirs": Rules(
        kinematic=True, evader=RELEASE_EVADER, collisions=CollisionRules(episode_goes_on=True)
    ),
    "kinematic, captured passable": Rules(kinematic=True, collisions=CollisionRules(captured_passable=True)),
}


def make_env(rules: Rules, arena: str, n_pursuers: int | None, action_space: str) -> PursuitEnv:
    """The evaluation environment under these rules."""
    arena = load_arena(arena)
    n = arena.default_pursuers if n_pursuers is None else n_pursuers
    backend = KinematicPhysics(arena, n, ROBOT_RADIUS_M) if rules.kinematic else None
    return PursuitEnv(
        arena,
        n,
        mode="eval",
        action_space=action_space,
        evader=rules.evader,
        collisions=rules.collisions,
        backend=backend,
    )


def play(env: PursuitEnv, controller, seed: int, episodes: int) -> tuple[EvalResult, int]:
    """The episodes' results, and in how many of them the evader froze."""
    result, froze = EvalResult(controller.name, env.arena.name, env.n, seed), 0
    for k in range(episodes):
        result.episodes.append(EpisodeResult(k, *play_episode(env, controller, episode_seed(seed, k))))
        froze += env.evader_state.frozen
    return result, froze


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_controller_arguments(parser, "policy", "default: the learned policy given by --policy")
    add_shared(parser, "--arena", "--pursuers", "--episodes", "--seed", seed=1000)
    parser.add_argument(
        "--rules", nargs="+", choices=list(RULES), default=list(RULES), help="which rules to play (default: all)"
    )
    args = parser.parse_args()
    spec = spec_from_args(args)
    controller = spec.build()
    print(f"{controller.name}, {args.arena}, {args.episodes} episodes (seed {args.seed}):")
    for rules in args.rules:
        env = make_env(RULES[rules], args.arena, args.pursuers, spec.action_space())
        result, froze = play(env, controller, args.seed, args.episodes)
        rates = ", ".join(f"{o} {100 * result.rate(o):.1f} %" for o in OUTCOMES)
        steps = result.mean_capture_steps()
        mean = "-" if steps is None else f"{steps:.1f}"
        print(f"  {rules:28s}  {rates}, mean capture time {mean} steps, evader frozen in {froze} episodes")


if __name__ == "__main__":
    main()
