"""Which of the `fast` recipe's choices matter: short runs that each undo one of them.

Every variant trains from the same seed for the same number of episodes and is scored by
the success rate of its training episodes over the second half of the run (hundreds of
episodes, so less noisy than the 100-episode checkpoint evaluations) and by its last
checkpoint's greedy evaluation. Runs are resumable (rerunning skips finished ones).

    python scripts/ablate_fast.py --episodes 1000 --out runs/ablate [--only n_step_1]
    python scripts/ablate_fast.py --episodes 6000 --out runs/ablate-full --only n_step_5   # a full-length run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from dacoop.arguments import add_shared
from dacoop.learning.runs import RECIPES, TrainConfig, read_metrics
from dacoop.learning.train import train

VARIANTS = {
    "fast": {},
    "n_step_1": {"n_step": 1},
    "n_step_5": {"n_step": 5},
    "quarter_updates": {"updates_per_step": 0.25},
    "double_updates": {"updates_per_step": 2.0},
}
"""Each variant's change to the fast recipe (updates_per_step counts per step of all envs)."""


def score(run: Path, episodes: int) -> dict:
    lines = read_metrics(run)
    late = [x for x in lines if "outcome" in x and x["episode"] > episodes // 2]
    evals = [x for x in lines if "checkpoint" in x and x.get("eval")]
    last = [x for x in lines if "outcome" in x][-1]
    return {
        "train_success_second_half": sum(x["outcome"] == "success" for x in late) / max(len(late), 1),
        "last_checkpoint_success": evals[-1]["eval"]["success"] if evals else None,
        "updates": last["updates"],
        "wall_s": last["wall_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_shared(parser, "--episodes", "--seed")
    parser.add_argument("--out", default="runs/ablate")
    parser.add_argument("--only", action="append", choices=tuple(VARIANTS), help="run only these variants")
    args = parser.parse_args()
    results = {}
    for name in args.only or VARIANTS:
        recipe = dataclasses.replace(RECIPES["fast"], episodes=args.episodes, **VARIANTS[name])
        config = TrainConfig(out=str(Path(args.out) / name), seed=args.seed, recipe=recipe)
        run = Path(config.out)
        if not (run / "last.pt").exists():
            train(config, resume=(run / "config.json").exists(), progress=False)
        results[name] = {"change": VARIANTS[name], **score(run, args.episodes)}
        r = results[name]
        print(f"{name:16s} train success (2nd half) {100 * r['train_success_second_half']:5.1f} %  "
              f"last checkpoint {100 * (r['last_checkpoint_success'] or 0):5.1f} %  "
              f"{r['updates']} updates  {r['wall_s']:.0f} s", flush=True)
    (Path(args.out) / "ablation.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
