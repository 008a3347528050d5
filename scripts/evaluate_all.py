"""Every evaluation docs/results.md is made from: each controller in each arena and team size.

1000 episodes each, as `dacoop eval` plays them: the learned policies with seed 1000 (episodes
they were neither trained nor selected on), also through the safety shield (`--shield`), the
hand-written controllers with seed 0. Writes
LABEL-ARENA-N.json, the names `dacoop report --evals` reads, and skips the files already
there, so a stopped run picks up where it was. Usage:

    python scripts/evaluate_all.py --out runs/eval --workers 2
    python scripts/evaluate_all.py --only policy d3qn        # some controllers only
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dacoop.controllers import controller_spec
from dacoop.evaluate import EnvSpec, evaluate

TEAMS = [("training", 3), ("training", 4), ("training", 5), ("training", 6), ("validation", 3)]
CONTROLLERS = {
    # label: (controller, eta, lambda, policy, seed, cases, shield)
    "policy": ("policy", None, None, "default", 1000, TEAMS, False),
    "d3qn": ("policy", None, None, "d3qn", 1000, TEAMS, False),
    "shield_policy": ("policy", None, None, "default", 1000, TEAMS, True),
    "shield_d3qn": ("policy", None, None, "d3qn", 1000, TEAMS, True),
    "modified-apf": ("modified-apf", None, None, None, 0, TEAMS, False),
    "apf": ("apf", 0.15, 0.5, None, 0, [("training", 3), ("validation", 3)], False),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/eval"))
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="+", choices=list(CONTROLLERS), default=list(CONTROLLERS))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for label in args.only:
        kind, eta, lam, policy, seed, cases, shield = CONTROLLERS[label]
        controller = controller_spec(kind, eta, lam, policy, shield)
        for arena, n in cases:
            path = args.out / f"{label}-{arena}-{n}.json"
            if path.exists():
                print(f"{path}: there already")
                continue
            env = EnvSpec(arena=arena, n_pursuers=n, action_space=controller.action_space())
            result = evaluate(env, controller, args.episodes, seed=seed, workers=args.workers)
            print(result.format())
            result.write_json(path)
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
