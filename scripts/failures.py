"""How evaluation episodes fail: each collision by what was hit and where the team stood.

Plays episodes like `dacoop eval` (same seeds) and, for every episode that ends in a
collision, counts what the colliding pursuers hit (obstacle or teammate), whether that
teammate had captured, how many pursuers had captured, and whether the pursuer was within
0.5 m of the evader. A pursuer that hit a teammate while it was wall-following a real
obstacle (its nearest obstacle point was a wall, not a captured teammate) is counted apart:
a captured teammate is an obstacle point at its centre, so along a wall, whose surface is
nearer, it never becomes the nearest point before the two touch. Usage:

    python scripts/failures.py --policy default --arena training --pursuers 4 --episodes 100 --seed 1000
    python scripts/failures.py --controller modified-apf --pursuers 4 --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from dacoop import PursuitEnv
from dacoop.controllers import add_controller_arguments, controller_spec
from dacoop.evaluate import episode_seed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_controller_arguments(parser, "policy", "default: the learned policy given by --policy")
    parser.add_argument("--arena", default="training")
    parser.add_argument("--pursuers", type=int, default=None)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    args = parser.parse_args()
    spec = controller_spec(args.controller, args.eta, args.lam, args.policy)
    controller = spec.build()
    env = PursuitEnv(args.arena, args.pursuers, mode="eval", action_space=spec.action_space())
    outcomes, hits = Counter(), Counter()
    for k in range(args.episodes):
        obs, _ = env.reset(seed=episode_seed(args.seed, k))
        while True:
            before = env.snapshot()
            obs, _, terminated, truncated, info = controller.step(env, obs)
            if terminated or truncated:
                break
        outcomes[info["outcome"]] += 1
        if info["outcome"] != "collision":
            continue
        s = env.snapshot()
        gaps = np.linalg.norm(s.pursuer_positions[:, None] - s.pursuer_positions[None], axis=2) + np.diag(
            np.full(env.n, np.inf))
        for i in np.flatnonzero(s.collided):
            if info["reward_terms"]["teammate"][i] < 0:
                what = "a captured teammate" if s.captured[gaps[i].argmin()] else "an active teammate"
                if s.wall_following[i] and not _is_virtual(before.nearest_obstacle_points[i], before.virtual_obstacles):
                    what += " while wall-following a wall"
            else:
                what = "an obstacle"
            near = np.linalg.norm(s.pursuer_positions[i] - s.evader_position) < 0.5
            hits[(what, int(s.captured.sum()), "near the evader" if near else "away from it")] += 1
    print(", ".join(f"{o} {n}" for o, n in outcomes.most_common()), f"in {args.episodes} episodes")
    print("colliding pursuers, by what they hit, pursuers captured, and distance to the evader (0.5 m):")
    for (what, captured, where), n in sorted(hits.items(), key=lambda x: -x[1]):
        print(f"  {n:4d}  {what}, {captured} captured, {where}")


def _is_virtual(point: np.ndarray, virtual_obstacles: np.ndarray) -> bool:
    return bool(len(virtual_obstacles)) and bool(np.isclose(virtual_obstacles, point).all(axis=1).any())


if __name__ == "__main__":
    main()
