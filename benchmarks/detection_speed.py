"""Time tag detection and pose solving on synthetic 1280x1024 frames (6 robots, 4 reference tags).

    python benchmarks/detection_speed.py [--frames 20]

Prints the median milliseconds per frame of: OpenCV's detector alone with default
parameters and with the tuned ones, the full TagDetector (tuned plus edge refinement),
the camera pose solve, and the robot poses; and the accuracy the full pipeline reached on
the same frames. A plain floor gives the detector few candidates, so the detector is
timed on a textured floor too (blotches and lines, like a real lab floor).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from dacoop.robots.synthetic import example_rig, render_frame
from dacoop.robots.tags import TAG_FAMILY, TagDetector
from dacoop.robots.tracking import robot_poses, solve_camera_pose
from dacoop.sim.geometry import wrap_angle


def median_ms(fn, inputs) -> tuple[float, list]:
    results, times = [], []
    for x in inputs:
        start = time.perf_counter()
        results.append(fn(x))
        times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times)), results


def textured_floor(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A grey floor with blotches and a few dark lines (tile joints, tape)."""
    blotches = cv2.GaussianBlur(rng.normal(0.0, 60.0, (height, width)).astype(np.float32), (0, 0), 4.0)
    floor = 110.0 + blotches
    for x in range(40, width, 160):
        floor[:, x:x + 3] -= 40.0
    return np.clip(floor, 0, 255)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()

    rig = example_rig(n_robots=6)
    camera = rig.cameras[0]
    rng = np.random.default_rng(0)
    cells = [(x, y) for x in (0.9, 2.7) for y in (0.85, 2.5, 4.15)]
    truths = [{i: (x + rng.uniform(-0.4, 0.4), y + rng.uniform(-0.4, 0.4), rng.uniform(-np.pi, np.pi))
               for i, (x, y) in enumerate(cells)} for _ in range(args.frames)]
    frames = [render_frame(camera, rig.scene, truth, blur_sigma_px=0.7, noise_sigma=2.0, seed=k)
              for k, truth in enumerate(truths)]
    floor = textured_floor(camera.model.height, camera.model.width, rng)
    textured = [render_frame(camera, rig.scene, truth, background=floor, blur_sigma_px=0.7, noise_sigma=2.0, seed=k)
                for k, truth in enumerate(truths)]

    dictionary = cv2.aruco.getPredefinedDictionary(TAG_FAMILY)
    default = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
    tuned = TagDetector(refine_edges=False)
    full = TagDetector()
    print(f"{len(frames)} frames of {frames[0].shape[1]}x{frames[0].shape[0]}, 6 robots + 4 reference tags, "
          f"OpenCV {cv2.__version__}")
    print("detection per frame                plain floor   textured floor")
    for label, detect in (("OpenCV default parameters", default.detectMarkers),
                          ("tuned, OpenCV corners only", tuned.detect), ("tuned + edge refinement", full.detect)):
        print(f"  {label:30s} {median_ms(detect, frames)[0]:8.2f} ms {median_ms(detect, textured)[0]:11.2f} ms")
    _, detections = median_ms(full.detect, textured)
    ms, poses = median_ms(lambda d: solve_camera_pose(d, rig.scene.reference_tags, camera.model), detections)
    print(f"camera pose (solvePnP, 16 points)   {ms:8.2f} ms")
    ms, estimates = median_ms(lambda dp: robot_poses(dp[0], dp[1], camera.model, rig.scene.robots),
                              list(zip(detections, poses)))
    print(f"robot poses (6 robots)              {ms:8.2f} ms")

    position, heading = [], []
    for truth, found in zip(truths, estimates):
        for robot_id, (x, y, h) in truth.items():
            if robot_id in found:
                position.append(np.hypot(found[robot_id].x_m - x, found[robot_id].y_m - y))
                heading.append(wrap_angle(found[robot_id].heading_rad - h))
    print(f"accuracy on the textured floor: {len(position)}/{6 * len(frames)} robots found, position RMS "
          f"{1000 * np.sqrt(np.mean(np.square(position))):.2f} mm, heading RMS "
          f"{np.degrees(np.sqrt(np.mean(np.square(heading)))):.3f} deg")


if __name__ == "__main__":
    main()
