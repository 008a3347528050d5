"""Detection time per frame and end-to-end latency of `dacoop robots`, on simulated hardware.

    python benchmarks/robots_latency.py [--frames 40] [--seconds 15]

1. Offline, on frames of the simulated lab's first camera (800x640, lens distortion, blur,
   noise, three robots with 160 mm tags): the time to render a frame the way the simulation
   does, and the time to detect the tags and compute the robots' poses (what a CameraFeed
   thread spends per frame).
2. Live, `dacoop robots --simulate` for --seconds: the loop's rate, detection time per frame
   inside the running loop (two camera threads, the loop, the links and the fake robots
   share the machine), and the latency from a frame's capture to the last heading command
   of the tick that used it, written to the pseudo-terminal.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from dacoop.control.controllers import ControllerSpec
from dacoop.robots.lab import load_lab
from dacoop.robots.simulate import Simulation, format_report
from dacoop.robots.tags import TagDetector
from dacoop.robots.tracking import robot_poses, solve_camera_pose


def offline(frames: int) -> None:
    lab = load_lab("simulated-lab")
    sim = Simulation(lab, seed=0)
    try:
        source = sim.opener(lab.cameras[0].name)()
        model = lab.cameras[0].camera_model()
        robots = [r.robot_tag() for r in lab.agents()]
        references = [t.reference_tag() for t in lab.reference_tags]
        rng = np.random.default_rng(0)
        detector = TagDetector()
        render_s, detect_s, found = [], [], 0
        pose = None
        for k in range(frames):
            truth = {r.robot_id: (rng.uniform(0.3, 3.3), rng.uniform(0.3, 4.7), rng.uniform(-np.pi, np.pi))
                     for r in robots}
            source.truth = lambda: truth
            source._next_s = None  # render now, not at the camera's pace
            start = time.perf_counter()
            frame = source.read()
            render_s.append(time.perf_counter() - start)
            start = time.perf_counter()
            detections = detector.detect(frame.image)
            pose = pose or solve_camera_pose(detections, references, model)
            found += len(robot_poses(detections, pose, model, robots, frame.capture_time_s))
            detect_s.append(time.perf_counter() - start)
        print(f"offline, {frames} frames of {model.width}x{model.height}, {len(robots)} robots + "
              f"{len(references)} reference tags ({found}/{frames * len(robots)} robots found):")
        for label, times in (("render (simulation only)", render_s), ("detect + robot poses", detect_s)):
            ms = 1000 * np.array(times)
            print(f"  {label:26s} median {np.median(ms):6.2f} ms, p95 {np.percentile(ms, 95):6.2f} ms")
    finally:
        sim.close()


def live(seconds: float) -> None:
    report = Simulation(load_lab("simulated-lab"), seed=0).run(ControllerSpec("apf"), max_duration_s=seconds,
                                                               out=open(os.devnull, "w"))
    detect, latency = report["detection_ms_per_frame"], report["latency_ms"]
    print(f"live, {seconds:g} s of `dacoop robots --simulate` (2 cameras, 3 robots on 3 ptys):")
    print(f"  loop rate                  {report['loop_rate_hz']:6.2f} Hz ({report['late_ticks']} late ticks)")
    print(f"  detect + robot poses       median {detect['median']:6.2f} ms, p95 {detect['p95']:6.2f} ms per frame")
    print(f"  capture to command on wire median {latency['median']:6.2f} ms, p95 {latency['p95']:6.2f} ms, "
          f"max {latency['max']:6.2f} ms")
    print("  " + format_report(report).replace("\n", "\n  "))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--seconds", type=float, default=15.0)
    args = parser.parse_args()
    offline(args.frames)
    live(args.seconds)


if __name__ == "__main__":
    main()
