"""Evaluation throughput: episodes a second with 1 and 2 worker processes against 1 and 2
Ray workers (a local Ray of that many cores), the shipped policy in arena (a), 3 pursuers.

Each time is the whole evaluation, the start of the pool or of Ray included; the start of a
local Ray alone is timed too. Every way plays the same episodes, which it checks.
Usage: python benchmarks/eval_ray.py [--episodes 100]
"""

from __future__ import annotations

import argparse
import time

from dacoop.arguments import add_shared
from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import EnvSpec, evaluate, ray_session


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_shared(parser, "--episodes", "--seed", episodes=100)
    args = parser.parse_args()
    controller = ControllerSpec("policy")
    env = EnvSpec("training", 3, action_space=controller.action_space(), observation=controller.observation())
    start = time.perf_counter()
    with ray_session(cpus=2):
        pass
    print(f"a local Ray of 2 cores starts and stops in {time.perf_counter() - start:.1f} s")
    played = {}
    for ray, workers in ((False, 1), (False, 2), (True, 1), (True, 2)):
        start = time.perf_counter()
        result = evaluate(env, controller, args.episodes, seed=args.seed, workers=workers, ray=ray)
        wall = time.perf_counter() - start
        played[(ray, workers)] = result.episodes
        way = f"{'ray' if ray else 'processes'} {workers}"
        print(f"{way:<12} {args.episodes / wall:6.2f} episodes/s  ({wall:.1f} s for {args.episodes})")
    assert all(episodes == played[(False, 1)] for episodes in played.values()), "the ways played different episodes"
    print("every way played the same episodes")


if __name__ == "__main__":
    main()
