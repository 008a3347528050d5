"""Every evaluation docs/results.md is made from: each controller in each arena and team size.

1000 episodes each, as `dacoop eval` plays them: the learned policies with seed 1000 (episodes
they were neither trained nor selected on), also through the safety shield (`--shield`) and
with the endgame planner (`--endgame`), the hand-written controllers with seed 0. Writes
LABEL-ARENA-N.json, the names `dacoop report --evals` reads, and skips the files already
there, so a stopped run picks up where it was. Usage:

    python scripts/evaluate_all.py --out runs/eval --workers 2
    python scripts/evaluate_all.py --only policy d3qn        # some controllers only
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dacoop.arguments import add_shared
from dacoop.control.controllers import controller_spec
from dacoop.control.evaluate import EnvSpec, evaluate

TEAMS = [("training", 3), ("training", 4), ("training", 5), ("training", 6), ("validation", 3)]
CONTROLLERS = {
    # label: (controller, seed, cases)
    "policy": (controller_spec("policy", policy="default"), 1000, TEAMS),
    "d3qn": (controller_spec("policy", policy="d3qn"), 1000, TEAMS),
    "shield_policy": (controller_spec("policy", policy="default", shield=True), 1000, TEAMS),
    "shield_d3qn": (controller_spec("policy", policy="d3qn", shield=True), 1000, TEAMS),
    "endgame_policy": (controller_spec("policy", policy="default", shield=True, endgame=True), 1000, TEAMS),
    "endgame_d3qn": (controller_spec("policy", policy="d3qn", shield=True, endgame=True), 1000, TEAMS),
    "modified-apf": (controller_spec("modified-apf"), 0, TEAMS),
    "apf": (controller_spec("apf", 0.15, 0.5), 0, [("training", 3), ("validation", 3)]),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/eval"))
    add_shared(parser, "--episodes")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="+", choices=list(CONTROLLERS), default=list(CONTROLLERS))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for label in args.only:
        controller, seed, cases = CONTROLLERS[label]
        for arena, n in cases:
            path = args.out / f"{label}-{arena}-{n}.json"
            if path.exists():
                print(f"{path}: there already")
                continue
            env = EnvSpec(arena=arena, n_pursuers=n, action_space=controller.action_space(),
                          observation=controller.observation())
            result = evaluate(env, controller, args.episodes, seed=seed, workers=args.workers)
            print(result.format())
            result.write_json(path)
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
