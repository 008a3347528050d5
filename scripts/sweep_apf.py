"""Choose the modified APF's initial (eta, lambda): evaluate all 24 pairs of the action table.

The paper's baseline starts from "the best of the 24 pairs"; this prints each pair's success
rate and writes them to JSON. Usage:
    python scripts/sweep_apf.py --episodes 100 --seed 100 --json runs/apf_sweep.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dacoop.arguments import add_shared
from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import EnvSpec, evaluate
from dacoop.sim.params import ETAS, LAMBDAS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="modified-apf", choices=("apf", "modified-apf"))
    add_shared(parser, "--arena", "--pursuers", "--episodes", "--seed", pursuers=3, episodes=100, seed=100)
    parser.add_argument("--workers", type=int, default=1)
    add_shared(parser, "--json")
    args = parser.parse_args()
    rows = []
    for eta in ETAS:
        for lam in LAMBDAS:
            spec = ControllerSpec(kind=args.controller, eta=eta, lam=lam)
            result = evaluate(EnvSpec(args.arena, args.pursuers), spec, args.episodes, args.seed, args.workers)
            summary = result.summary()
            rows.append({"eta": eta, "lambda": lam, "success": summary["success"]["rate"],
                         "collision": summary["collision"]["rate"], "timeout": summary["timeout"]["rate"]})
            print(f"eta {eta:<5g} lambda {lam:<5g} success {100 * rows[-1]['success']:5.1f} %  "
                  f"collision {100 * rows[-1]['collision']:5.1f} %", flush=True)
    best = max(rows, key=lambda r: r["success"])
    print(f"best: eta {best['eta']:g}, lambda {best['lambda']:g}, success {100 * best['success']:.1f} %")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"args": vars(args), "pairs": rows, "best": best}, indent=2) + "\n")


if __name__ == "__main__":
    main()
