"""How much faster than real time `dacoop robots --simulate --episodes N` plays the robot loop.

    python benchmarks/robots_virtual_speed.py [--episodes 200] [--seed 0] [--json FILE]

Runs exactly `dacoop robots --simulate --episodes N --seed S --json FILE` (the default
controller on the simulated lab, the robot loop as it is, on the virtual clock) and prints the
robot time it played, the wall-clock and CPU time it took, their ratios (the factor over real
time), and the machine's load average, since other jobs on a shared machine take their share.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from dacoop.arguments import add_shared
from dacoop.robots.cli import main as robots_main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_shared(parser, "--episodes", "--seed", "--json", episodes=200)
    args = parser.parse_args()
    path = args.json or str(Path(tempfile.mkdtemp(prefix="dacoop-virtual-")) / "run.json")
    load = os.getloadavg()[0]
    wall, cpu = time.perf_counter(), time.process_time()
    code = robots_main(["robots", "--simulate", "--episodes", str(args.episodes), "--seed", str(args.seed),
                        "--json", path])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if code != 0:
        raise SystemExit(code)
    report = json.loads(Path(path).read_text())
    robot_s = report["simulated_s"]
    print(f"\n{args.episodes} episodes: {robot_s:.0f} s of robot time in {wall:.1f} s wall-clock, {cpu:.1f} s CPU "
          f"(start-up included; load average {load:.1f} before, {os.getloadavg()[0]:.1f} after on "
          f"{os.cpu_count()} cores)")
    print(f"faster than real time: {robot_s / wall:.1f}x (wall-clock), {robot_s / cpu:.1f}x (CPU)")


if __name__ == "__main__":
    main()
