"""The robot loop's capture, played again and again: how often the fake robots capture, and
how often they touch, for each shield margin.

Each run is `dacoop robots --simulate` from the staged start of `tests/test_robots_simulate.py`
(`dacoop.robots.simulate.staged_lab`: three pursuers 0.4-0.7 m around the simulated evader),
in real time over the pseudo-terminals, with the shipped policy through the safety shield and
the endgame planner (--layers shield: the shield alone; --layers none: the policy alone).
Run k uses seed k (camera noise, fake robots' stepping); the rest of the spread between runs
is the machine's timing. Per margin it prints
the outcomes, the capture times, the slowest loop rate and how far the tracks, extrapolated
to decision time, were from where the robots truly were (their lag); for a collision, what
the pursuer touched, as the loop saw it from the tracked positions. Usage:

    python scripts/robot_capture.py --runs 20 --margin 0.01 0.02 0.03 0.04
    python scripts/robot_capture.py --runs 20 --layers shield     # the lab's own margin
"""

from __future__ import annotations

import argparse
import os
from collections import Counter

import numpy as np

from dacoop.control.controllers import ControllerSpec
from dacoop.robots.simulate import Simulation, staged_lab
from dacoop.sim.env import PursuitEnv

LAYERS = {"endgame": "shield + endgame", "shield": "shield", "none": "the policy alone"}


def collision_details(env: PursuitEnv) -> str:
    """What each pursuer that collided in the last step touched: its nearest teammate (and
    whether that one had captured) when within two radii, else an obstacle."""
    snap = env.snapshot()
    positions, radius = snap.pursuer_positions, env.world.robot_radius_m
    parts = []
    for i in np.flatnonzero(snap.collided):
        distances = np.linalg.norm(positions - positions[i], axis=1)
        distances[i] = np.inf
        j = int(distances.argmin())
        shielded = " (shield had replaced its action)" if i in snap.corrected else ""
        if distances[j] < 2 * radius:
            whom = "a captured" if snap.captured[j] else "an active"
            parts.append(f"p{i} touched {whom} teammate p{j} at {distances[j]:.3f} m{shielded}")
        else:
            parts.append(f"p{i} touched an obstacle{shielded}")
    return "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs per margin")
    parser.add_argument("--margin", type=float, nargs="+", default=[None],
                        help="shield margins, metres (default: the lab's shield_margin_m)")
    parser.add_argument("--layers", choices=LAYERS, default="endgame",
                        help="endgame: shield and endgame planner; shield: the shield alone; none: the policy alone")
    parser.add_argument("--duration", type=float, default=20.0, help="longest run, seconds")
    parser.add_argument("--lab", default="simulated-lab")
    args = parser.parse_args()

    spec = ControllerSpec("policy", policy="default", shield=args.layers != "none", endgame=args.layers == "endgame")
    summaries = []
    for margin in args.margin if spec.shield else [None]:
        lab = staged_lab(args.lab, shield_margin_m=margin)
        setting = f"margin {lab.safety.shield_margin_m:.3f} m" if spec.shield else "no shield"
        outcomes, captures, rates, lags = Counter(), [], [], []
        for k in range(args.runs):
            simulation = Simulation(lab, seed=k)
            with open(os.devnull, "w") as quiet:
                report = simulation.run(spec, max_duration_s=args.duration, out=quiet)
            lag = report["pose_error"]["at_decision_time"]["position_max_m"]
            outcomes[report["outcome"]] += 1
            rates.append(report["loop_rate_hz"])
            lags.append(lag or 0.0)
            if report["outcome"] == "success":
                captures.append(report["duration_s"])
            print(f"{setting}, run {k}: {report['outcome']} after {report['duration_s']:.1f} s, "
                  f"loop {report['loop_rate_hz']:.2f} Hz, lag up to {1000 * (lag or 0.0):.1f} mm"
                  + (f" ({report['error']})" if report["error"] else "")
                  + (f": {collision_details(simulation.session.env)}" if report["outcome"] == "collision" else ""),
                  flush=True)
        times = f", captures in {min(captures):.1f}-{max(captures):.1f} s" if captures else ""
        summaries.append(f"{setting}: {outcomes['success']} of {args.runs} captured, "
                         f"{outcomes['collision']} touched, {args.runs - outcomes['success'] - outcomes['collision']} "
                         f"other{times}; loop at least {min(rates):.2f} Hz; lag up to {1000 * max(lags):.1f} mm")
    print(f"\n{LAYERS[args.layers]}, {args.lab}, staged capture, {args.runs} runs each:")
    print("\n".join(summaries))


if __name__ == "__main__":
    main()
