"""The robot loop's capture, played again and again: how often the fake robots capture, and
how often they touch, for each shield margin.

Each run is `dacoop robots --simulate` from the staged start of `tests/test_robots_simulate.py`
(`dacoop.robots.simulate.staged_lab`: three pursuers 0.4-0.7 m around the simulated evader),
in real time over the pseudo-terminals, with the shipped policy through the safety shield and,
unless --no-endgame, the endgame planner. Run k uses seed k (camera noise, fake robots'
stepping); the rest of the spread between runs is the machine's timing. Per margin it prints
the outcomes, the capture times, the slowest loop rate and how far the tracks, extrapolated
to decision time, were from where the robots truly were (their lag). Usage:

    python scripts/robot_capture.py --runs 20 --margin 0.01 0.02 0.03
    python scripts/robot_capture.py --runs 10 --margin 0.03 --no-endgame
"""

from __future__ import annotations

import argparse
import os
from collections import Counter

from dacoop.controllers import ControllerSpec
from dacoop.robots.simulate import Simulation, staged_lab


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs per margin")
    parser.add_argument("--margin", type=float, nargs="+", default=[0.03], help="shield margins, metres")
    parser.add_argument("--no-endgame", action="store_true", help="the shield alone")
    parser.add_argument("--duration", type=float, default=20.0, help="longest run, seconds")
    parser.add_argument("--lab", default="simulated-lab")
    args = parser.parse_args()

    spec = ControllerSpec("policy", policy="default", shield=True, endgame=not args.no_endgame)
    layers = "shield" if args.no_endgame else "shield + endgame"
    summaries = []
    for margin in args.margin:
        lab = staged_lab(args.lab, shield_margin_m=margin)
        outcomes, captures, rates, lags = Counter(), [], [], []
        for k in range(args.runs):
            with open(os.devnull, "w") as quiet:
                report = Simulation(lab, seed=k).run(spec, max_duration_s=args.duration, out=quiet)
            lag = report["pose_error"]["at_decision_time"]["position_max_m"]
            outcomes[report["outcome"]] += 1
            rates.append(report["loop_rate_hz"])
            lags.append(lag or 0.0)
            if report["outcome"] == "success":
                captures.append(report["duration_s"])
            print(f"margin {margin:.3f} m, run {k}: {report['outcome']} after {report['duration_s']:.1f} s, "
                  f"loop {report['loop_rate_hz']:.2f} Hz, lag up to {1000 * (lag or 0.0):.1f} mm"
                  + (f" ({report['error']})" if report["error"] else ""), flush=True)
        times = f", captures in {min(captures):.1f}-{max(captures):.1f} s" if captures else ""
        summaries.append(f"margin {margin:.3f} m: {outcomes['success']} of {args.runs} captured, "
                         f"{outcomes['collision']} touched, {args.runs - outcomes['success'] - outcomes['collision']} "
                         f"other{times}; loop at least {min(rates):.2f} Hz; lag up to {1000 * max(lags):.1f} mm")
    print(f"\n{layers}, {args.lab}, staged capture, {args.runs} runs per margin:")
    print("\n".join(summaries))


if __name__ == "__main__":
    main()
