"""Arena (b) with its wall o6 moved: which of its features defeats a policy.

Arena (b) differs from arena (a) in three ways at once: o6 runs from the left wall, so its
left end is a dead-end corner; its gap is 0.4 m, narrower than any in arena (a); and it is
long. This script writes variants of arena (b) that change one or two of these (the gap's
width, its side, the wall's height), all with arena (b)'s spawn rule, and plays the same
evaluation episodes in each (the seeds of `dacoop eval`). It prints one line per variant:
success, collision and time-out rates with the 95 % interval of the success rate. The
variant files stay in --out, so `scripts/failures.py --arena FILE` can say where the
pursuers collided in any of them.

    python scripts/arena_b_variants.py --policy default --episodes 200 --seed 1000 --workers 2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dacoop.arguments import add_shared
from dacoop.control.controllers import add_controller_arguments, spec_from_args
from dacoop.control.evaluate import EnvSpec, evaluate, wilson_interval
from dacoop.sim.arena import load_arena

# (name, o6's x range, o6's y range, what changed); arena (b) is 3.6 m wide.
VARIANTS = (
    ("b", (0.0, 3.2), (1.00, 1.10), "as shipped: gap 0.4 m at the right"),
    ("b-gap-0.5", (0.0, 3.1), (1.00, 1.10), "gap 0.5 m"),
    ("b-gap-0.7", (0.0, 2.9), (1.00, 1.10), "gap 0.7 m"),
    ("b-gap-0.9", (0.0, 2.7), (1.00, 1.10), "gap 0.9 m"),
    ("b-mirrored", (0.4, 3.6), (1.00, 1.10), "gap 0.4 m at the left, dead end at the right"),
    ("b-raised", (0.0, 3.2), (1.60, 1.70), "o6 0.6 m higher"),
    ("b-raised-gap-0.7", (0.0, 2.9), (1.60, 1.70), "o6 0.6 m higher, gap 0.7 m"),
)


def write_variants(folder: Path) -> list[tuple[Path, str]]:
    """Arena (b)'s variants as arena files in folder (each validated by loading it back)."""
    folder.mkdir(parents=True, exist_ok=True)
    base = load_arena("validation").model_dump(mode="json")
    files = []
    for name, x_m, y_m, what in VARIANTS:
        wall = {"type": "box", "name": "o6", "x_m": list(x_m), "y_m": list(y_m)}
        path = folder / f"{name}.json"
        path.write_text(json.dumps(base | {"name": name, "description": f"arena (b), {what}", "obstacles": [wall]},
                                   indent=2) + "\n")
        load_arena(path)
        files.append((path, what))
    return files


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_controller_arguments(parser, "policy", "default: the learned policy given by --policy")
    add_shared(parser, "--episodes", "--seed", episodes=200, seed=1000)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", default="runs/arena-b-variants", help="folder for the variant arena files")
    args = parser.parse_args()
    spec = spec_from_args(args)
    print(f"{spec.label}, {args.episodes} episodes each "
          f"(seed {args.seed}), 3 pursuers:")
    for path, what in write_variants(Path(args.out)):
        result = evaluate(EnvSpec(str(path), None, "eval", spec.action_space()), spec, args.episodes, args.seed,
                          args.workers)
        low, high = wilson_interval(result.count("success"), args.episodes)
        print(f"  {path.stem:17s} success {100 * result.rate('success'):5.1f} % ({100 * low:.1f}-{100 * high:.1f}), "
              f"collision {100 * result.rate('collision'):5.1f} %, time-out {100 * result.rate('timeout'):5.1f} %"
              f"  [{what}]")


if __name__ == "__main__":
    main()
