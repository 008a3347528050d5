"""What `dacoop sweep` costs beyond the trials' own work: per trial, and once per sweep.

Runs two sweeps of tiny smoke trials one at a time (each trial asks for all the cores), of
--few and --many trials, as `dacoop sweep` from the command line; each trial reports the time
it spent training and evaluating. The extra time per trial (the slope between the two sweeps,
less the work) is a Ray worker's start, its imports and Tune's bookkeeping; the fixed cost is
the command's start, Ray's start and stop, and the table. Usage:
python benchmarks/sweep_overhead.py [--few 1] [--many 4] [--episodes 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def sweep(folder: Path, trials: int, episodes: int) -> tuple[float, float]:
    """(wall seconds of the command, seconds the trials spent training and evaluating)."""
    spec = folder / f"bench-{trials}.json"
    spec.write_text(json.dumps({
        "grid": {"recipe": ["smoke"], "episodes": [episodes], "eval-episodes": [1], "no-compile": [True],
                 "seed": list(range(trials))},
        "evaluation": {"arena": "training", "episodes": 2}, "resources": {"cpu": os.cpu_count()}}))
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dacoop.cli", "sweep", str(spec), "--out", str(folder / spec.stem)],
                   check=True, cwd=folder, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    summary = json.loads((folder / spec.stem / "sweep.json").read_text())
    work = sum(t["train_s"] + t["eval_s"] for point in summary["points"] for t in point["trials"])
    return wall, work


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--few", type=int, default=1)
    parser.add_argument("--many", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=2, help="training episodes of each trial")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        (wall_few, work_few), (wall_many, work_many) = (sweep(Path(tmp), n, args.episodes)
                                                         for n in (args.few, args.many))
    per_trial = (wall_many - wall_few) / (args.many - args.few)
    work_per_trial = (work_many - work_few) / (args.many - args.few)
    overhead = per_trial - work_per_trial
    print(f"{os.cpu_count()} cores, trials one at a time, {args.episodes} smoke episodes each")
    for n, wall, work in ((args.few, wall_few, work_few), (args.many, wall_many, work_many)):
        print(f"{n} trials: {wall:.1f} s in all, {work:.1f} s of it the trials' training and evaluation")
    print(f"sweep_overhead_per_trial_s {overhead:.1f}  (a trial: {per_trial:.1f} s, its work {work_per_trial:.1f} s)")
    print(f"sweep_fixed_cost_s {wall_few - args.few * per_trial:.1f}  (the command, Ray's start and stop, the table)")


if __name__ == "__main__":
    main()
