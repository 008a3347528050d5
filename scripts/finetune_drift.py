"""What fine-tuning did to a policy's action values: a checkpoint against the policy it started from.

Plays --episodes episodes greedily with the starting policy (widened to the checkpoint's
layout and actions, as `dacoop train --init` widens it), episode k in the k-th of the
generator's selection arenas with --pursuers pursuers, and on every pursuer's observation
compares the two networks' Q-values over the starting policy's own actions (its 24 pairs:
each side action of a widened policy is its pair, SIDE_DISCOUNT less):

- the starting policy's margin: its best pair's value less its second best;
- the checkpoint's change of each pair's value relative to the mean over the pairs (what
  reorders the greedy choice; a change of the level alone does not), by the starting
  policy's rank of the pair;
- how often the two greedy pairs agree, and each network's mean Q level.

    python scripts/finetune_drift.py --after runs/sweep-gentle/runs/1_teams-3/checkpoints/ep000300.pt
"""

from __future__ import annotations

import argparse

import numpy as np

from dacoop.control.evaluate import episode_seed
from dacoop.control.policy import PolicyController, load_policy, widen
from dacoop.sim.env import PursuitEnv
from dacoop.sim.generate import SEEDS, generate_arena


def observations(policy, episodes: int, pursuers: int, seed: int) -> np.ndarray:
    """Every pursuer's observation at every step of greedy episodes of policy in the selection arenas."""
    controller, seen = PolicyController(policy), []
    md = policy.metadata
    for k in range(episodes):
        env = PursuitEnv(generate_arena(SEEDS["select"][k % len(SEEDS["select"])]), pursuers, mode="eval",
                         action_space=md.action_space, observation=md.layout)
        obs, _ = env.reset(seed=episode_seed(seed, k))
        done = False
        while not done:
            seen.append(obs)
            obs, _, terminated, truncated, _ = controller.step(env, obs)
            done = terminated or truncated
    return np.concatenate(seen)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="default", help="the policy the run started from (default: the shipped one)")
    parser.add_argument("--after", required=True, help="a checkpoint of the fine-tuning run")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--pursuers", type=int, default=3)
    parser.add_argument("--seed", type=int, default=2000)
    args = parser.parse_args()
    after = load_policy(args.after)
    start = load_policy(args.before)
    before = widen(start, after.metadata.layout, after.metadata.action_space)
    obs = observations(before, args.episodes, args.pursuers, args.seed)
    pairs = start.metadata.n_actions
    q0, q1 = before.q_values(obs), after.q_values(obs)
    p0 = q0[:, :pairs]
    # A widened action a is pair a % pairs; take each pair's best over its sides in the checkpoint.
    p1 = q1.reshape(len(q1), -1, pairs).max(axis=1)
    ranked = np.sort(p0, axis=1)
    margin = ranked[:, -1] - ranked[:, -2]
    change = (p1 - p1.mean(1, keepdims=True)) - (p0 - p0.mean(1, keepdims=True))
    order = (-p0).argsort(axis=1)
    rows = np.arange(len(obs))
    print(f"{len(obs)} observations, {args.episodes} episodes with {args.pursuers} pursuers (seed {args.seed})")
    print(f"starting policy's margin, best pair less second best: median {np.median(margin):.3f} "
          f"(quartiles {np.percentile(margin, 25):.3f} - {np.percentile(margin, 75):.3f})")
    print(f"change of a pair's value relative to the pairs' mean: median |change| {np.median(np.abs(change)):.3f}")
    for rank in (0, 1, 5, pairs // 2, pairs - 1):
        print(f"  the starting policy's rank-{rank} pair: mean change {change[rows, order[:, rank]].mean():+.3f}")
    print(f"greedy pair unchanged: {100 * np.mean(p1.argmax(1) == p0.argmax(1)):.1f} %")
    print(f"mean Q level: {q0.mean():.2f} before, {q1.mean():.2f} after")


if __name__ == "__main__":
    main()
