"""How a controller fails on the generator's arenas: outcomes by team size, collisions by cause.

Plays the episodes a generalist run's checkpoint evaluation plays (issue 28): episode k in the
k-th arena of a split of dacoop.sim.generate.SEEDS ("select" by default), with the team
sizes in turn and the seed of episode k (the checkpoints' evaluations use seed 1_000_000 +
the run's seed). For every episode that ends in a collision it says what the colliding
pursuers hit (a wall or obstacle, or a teammate) and whether any pursuer had captured yet.

    python scripts/generated_failures.py --policy default --episodes 100
    python scripts/generated_failures.py --policy default --shield --episodes 100
    python scripts/generated_failures.py --policy runs/NAME/best.pt --episodes 100
"""

from __future__ import annotations

import argparse
from collections import Counter

from dacoop import PursuitEnv
from dacoop.arguments import add_shared, count, team_sizes
from dacoop.control.controllers import add_controller_arguments, spec_from_args
from dacoop.control.evaluate import episode_seed
from dacoop.sim.generate import SEEDS, generate_arena


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_controller_arguments(parser, "policy", "default: the learned policy given by --policy")
    add_shared(parser, "--episodes", "--seed", episodes=100, seed=1_000_000)
    parser.add_argument("--split", choices=tuple(SEEDS), default="select", help="which of the generator's arenas")
    parser.add_argument("--teams", type=team_sizes, default=(3, 4, 5, 6), metavar="N,N,...",
                        help="team sizes, one episode each in turn (default 3,4,5,6, the generalist's)")
    parser.add_argument("--arenas", type=count, default=None,
                        help="play only the split's first this many arenas (default: all of them)")
    args = parser.parse_args()
    spec = spec_from_args(args)
    controller = spec.build()
    seeds = SEEDS[args.split][: args.arenas]
    outcomes, causes = Counter(), Counter()
    for k in range(args.episodes):
        n = args.teams[k % len(args.teams)]
        env = PursuitEnv(generate_arena(seeds[k % len(seeds)]), n, mode="eval", action_space=spec.action_space(),
                         observation=spec.observation())
        obs, _ = env.reset(seed=episode_seed(args.seed, k))
        while True:
            obs, _, terminated, truncated, info = controller.step(env, obs)
            if terminated or truncated:
                break
        outcomes[(n, info["outcome"])] += 1
        if info["outcome"] == "collision":
            mate = (info["reward_terms"]["teammate"][info["collided"]] < 0).any()
            causes[("a teammate" if mate else "a wall or obstacle",
                    "after a capture" if info["captured"].any() else "before any capture")] += 1
    print(f"{spec.label}, {args.episodes} episodes in the {args.split} arenas (seed {args.seed}):")
    for n in args.teams:
        played = sum(v for (size, _), v in outcomes.items() if size == n)
        print(f"  {n} pursuers: " + ", ".join(f"{outcome} {outcomes[(n, outcome)]}"
                                             for outcome in ("success", "collision", "timeout")) + f" of {played}")
    print("episodes that ended in a collision, by what was hit and when:")
    for (what, when), v in causes.most_common():
        print(f"  {v:4d}  {what}, {when}")


if __name__ == "__main__":
    main()
