"""Robot poses in the arena from tag detections: camera pose, tag-plane rays, multi-camera fusion.

World frame: the arena frame (origin at the lower-left corner, x along the 3.6 m side,
y along the 5.0 m side, z up, metres). Headings are radians counter-clockwise from +x.

The pipeline per camera frame is a few pure functions:

1. `solve_camera_pose(detections, reference_tags, model)`: the camera's pose from fixed
   reference tags with known world corners (solvePnP on all their corners, lens distortion
   included).
2. `robot_poses(detections, pose, model, robots, capture_time_s=...)`: each robot's planar pose,
   by undistorting its tag's four corners and intersecting their rays with the plane
   z = tag height. A floor-plane homography would be off by the tag height's parallax
   (about 50 mm), and per-tag solvePnP on small tags by 40-80 mm; rays give about 1 mm
   on real images (0.1 mm on the synthetic frames of the tests).
3. `Tracker.update(estimates, time_s)`: estimates from one or more cameras, each stamped
   with its own capture time, are brought to a common time at the robot's velocity and
   averaged, weighted by tag size in pixels; `Tracker.poses_at(t)` gives every robot's
   pose at the time t it is needed. Averaging without the time alignment costs 5 mm for a
   33 ms capture offset at 0.3 m/s.

    >>> tracker = Tracker([RobotTag(robot_id=0, tag_id=10)])
    >>> tracks = tracker.update([PoseEstimate(0, 1.0, 2.0, 0.5, capture_time_s=0.0)], time_s=0.02)
    >>> round(tracks[0].age_s, 3), tracker.poses_at(0.02)[0]
    (0.02, (1.0, 2.0, 0.5))
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Iterable, Sequence

import cv2
import numpy as np

from dacoop.robots.tags import Detection
from dacoop.sim.geometry import angle_of, rotate90, unit, wrap_angle

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-8)
MAX_SIZE_ERROR = 0.25
"""A robot tag whose corners land on its plane more than this fraction off its printed size
is rejected: a wrong id, a tag at another height, or a bad detection."""


class TrackingError(ValueError):
    """The inputs do not determine a pose (too few reference tags, bad calibration)."""


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Intrinsics: K (3, 3) in pixels, OpenCV distortion (k1, k2, p1, p2[, k3]), image size."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if K.shape != (3, 3):
            raise ValueError(f"camera matrix K must be 3x3, got shape {K.shape}")
        if dist.size not in (4, 5, 8, 12, 14):
            raise ValueError(f"distortion needs 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) to normalised pinhole coordinates (x/z, y/z), (N, 2)."""
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, self.K, self.dist, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)

    def project(self, points_m: np.ndarray, pose: CameraPose) -> np.ndarray:
        """World points (N, 3) to pixel coordinates (N, 2), distortion applied."""
        px, _ = cv2.projectPoints(np.asarray(points_m, dtype=np.float64).reshape(-1, 1, 3),
                                  pose.rvec, pose.translation, self.K, self.dist)
        return px.reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class CameraPose:
    """World-to-camera transform: x_camera = rotation @ x_world + translation.

    Camera axes are OpenCV's: x right in the image, y down, z along the optical axis.
    reprojection_rms_px and tags_used describe the solve (zero for a pose given by hand).
    """

    rotation: np.ndarray
    translation: np.ndarray
    reprojection_rms_px: float = 0.0
    tags_used: tuple[int, ...] = ()

    @property
    def position_m(self) -> np.ndarray:
        """The camera centre in world coordinates."""
        return -self.rotation.T @ self.translation

    @functools.cached_property
    def rvec(self) -> np.ndarray:
        """The rotation as OpenCV's Rodrigues vector (3, 1)."""
        return cv2.Rodrigues(self.rotation)[0]

    @classmethod
    def looking_at(cls, eye_m, target_m, image_up=(0.0, 1.0, 0.0)) -> CameraPose:
        """A camera at eye_m looking at target_m, with image_up (world) pointing up in the image."""
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye_m, target_m, image_up))
        z = target - eye
        z /= np.linalg.norm(z)
        y = -(up - np.dot(up, z) * z)
        if np.linalg.norm(y) < 1e-9:
            raise ValueError("image_up is parallel to the viewing direction")
        y /= np.linalg.norm(y)
        rotation = np.stack([np.cross(y, z), y, z])
        return cls(rotation, -rotation @ eye)


def tag_corners(centre_xy_m, heading_rad, size_m, z_m) -> np.ndarray:
    """World corners (4, 3) of a face-up tag, in the pinned order (printed TL, TR, BR, BL);
    of several tags at once, (T, 4, 3), given centres (T, 2) and headings, sizes, heights (T,).

    heading_rad is the direction of the tag's printed top; seen from above, its printed
    left is 90 degrees counter-clockwise from there.
    """
    forward = unit(np.asarray(heading_rad, dtype=np.float64)) * (np.asarray(size_m)[..., None] / 2)
    left = rotate90(forward)
    centre = np.asarray(centre_xy_m, dtype=np.float64)[..., None, :]
    xy = centre + np.stack([forward + left, forward - left, -forward - left, -forward + left], axis=-2)
    z = np.broadcast_to(np.asarray(z_m, dtype=np.float64)[..., None, None], (*xy.shape[:-1], 1))
    return np.concatenate([xy, z], axis=-1)


def planar_pose(corners_xy_m: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (2,) and printed-top direction of a tag from its 4 corners on its plane.

    Uses both pairs of opposite edges, so the heading averages the noise of all corners.
    """
    c = corners_xy_m
    forward = (c[0] + c[1] - c[2] - c[3]) / 2
    left = (c[0] + c[3] - c[1] - c[2]) / 2
    return c.mean(axis=0), float(angle_of(forward - rotate90(left)))


@dataclass(frozen=True, eq=False)
class ReferenceTag:
    """A tag fixed in the arena with known world corners (4, 3) in the pinned order."""

    tag_id: int
    corners_m: np.ndarray

    def __post_init__(self):
        corners = np.asarray(self.corners_m, dtype=np.float64)
        if corners.shape != (4, 3):
            raise ValueError(f"reference tag {self.tag_id}: corners must be (4, 3), got {corners.shape}")
        object.__setattr__(self, "corners_m", corners)

    @classmethod
    def on_floor(cls, tag_id: int, centre_xy_m, size_m: float, heading_rad: float = np.pi / 2) -> ReferenceTag:
        """A tag lying on the floor; by default its printed top points along +y."""
        return cls(tag_id, tag_corners(centre_xy_m, heading_rad, size_m, 0.0))


@dataclass(frozen=True)
class RobotTag:
    """How a robot carries its tag: face up at height_m, centred on the robot.

    heading_offset_rad: robot heading minus the direction of the tag's printed top (zero
    when the tag is mounted with its printed top toward the robot's front).
    """

    robot_id: int
    tag_id: int
    tag_size_m: float = 0.10
    height_m: float = 0.12
    heading_offset_rad: float = 0.0


@dataclass(frozen=True)
class PoseEstimate:
    """One camera's measurement of one robot at that camera's capture time.

    weight: relative confidence for fusion (tag side in pixels squared: corner noise in
    metres shrinks with the tag's size in the image).
    """

    robot_id: int
    x_m: float
    y_m: float
    heading_rad: float
    capture_time_s: float
    weight: float = 1.0
    camera: str = ""


def solve_camera_pose(
    detections: Sequence[Detection],
    reference_tags: Iterable[ReferenceTag],
    model: CameraModel,
    min_tags: int = 2,
) -> CameraPose:
    """The camera's pose from the reference tags it sees (at least min_tags of them)."""
    references = {tag.tag_id: tag for tag in reference_tags}
    seen = [d for d in detections if d.tag_id in references]
    if len(seen) < min_tags:
        raise TrackingError(
            f"camera pose needs at least {min_tags} reference tags in view; saw "
            f"{[d.tag_id for d in seen]} of {sorted(references)}"
        )
    world = np.concatenate([references[d.tag_id].corners_m for d in seen])
    pixels = np.concatenate([d.corners_px for d in seen])
    # SQPnP finds the global optimum for planar and non-planar layouts alike; LM then
    # polishes it on the reprojection error with the distortion model.
    ok, rvec, tvec = cv2.solvePnP(world, pixels, model.K, model.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise TrackingError(f"solvePnP failed on reference tags {[d.tag_id for d in seen]}")
    rvec, tvec = cv2.solvePnPRefineLM(world, pixels, model.K, model.dist, rvec, tvec)
    rotation, _ = cv2.Rodrigues(rvec)
    pose = CameraPose(rotation, tvec.ravel(), 0.0, tuple(d.tag_id for d in seen))
    residual = model.project(world, pose) - pixels
    return replace(pose, reprojection_rms_px=float(np.sqrt((residual**2).sum(axis=1).mean())))


def rays_to_plane(pixels: np.ndarray, pose: CameraPose, model: CameraModel, z_m: float) -> np.ndarray:
    """World points (N, 3) where the rays through pixels (N, 2) meet the plane z = z_m."""
    normalised = model.undistort(pixels)
    directions = np.column_stack([normalised, np.ones(len(normalised))]) @ pose.rotation  # R^T d
    centre = pose.position_m
    if np.any(directions[:, 2] * (z_m - centre[2]) <= 0):
        raise TrackingError(f"a ray does not reach the plane z = {z_m} m (camera at z = {centre[2]:.3f} m)")
    return centre + directions * ((z_m - centre[2]) / directions[:, 2])[:, None]


def robot_poses(
    detections: Sequence[Detection],
    pose: CameraPose,
    model: CameraModel,
    robots: Iterable[RobotTag],
    capture_time_s: float = 0.0,
    camera: str = "",
) -> dict[int, PoseEstimate]:
    """Planar poses of the robots whose tags are among detections, keyed by robot id.

    A tag seen twice in one frame keeps the detection whose size on the plane matches
    best; tags whose size is off by more than MAX_SIZE_ERROR are dropped.
    """
    by_tag = {robot.tag_id: robot for robot in robots}
    best: dict[int, tuple[float, PoseEstimate]] = {}
    for detection in detections:
        robot = by_tag.get(detection.tag_id)
        if robot is None:
            continue
        corners = rays_to_plane(detection.corners_px, pose, model, robot.height_m)[:, :2]
        side_m = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1).mean()
        size_error = abs(side_m / robot.tag_size_m - 1.0)
        if size_error > MAX_SIZE_ERROR or (robot.robot_id in best and best[robot.robot_id][0] <= size_error):
            continue
        centre, tag_heading = planar_pose(corners)
        heading = float(wrap_angle(tag_heading + robot.heading_offset_rad))
        estimate = PoseEstimate(robot.robot_id, float(centre[0]), float(centre[1]), heading,
                                capture_time_s, detection.side_px**2, camera)
        best[robot.robot_id] = (size_error, estimate)
    return {robot_id: estimate for robot_id, (_, estimate) in best.items()}


@dataclass(frozen=True)
class Track:
    """A robot's fused state.

    The pose (x_m, y_m, heading_rad) is where the robot was at last_seen_s, the
    weight-averaged capture time of the estimates that last saw it; `pose_at(t)` moves it
    to any time t at the track's velocity (per second, world frame). time_s is the latest
    update, so age_s = time_s - last_seen_s is how old the newest measurement is: the
    processing latency while the robot is seen, growing while its tag is lost.
    times_seen counts updates since the track (re)started.
    """

    robot_id: int
    x_m: float
    y_m: float
    heading_rad: float
    vx_mps: float
    vy_mps: float
    turn_rate_radps: float
    last_seen_s: float
    time_s: float
    times_seen: int

    @property
    def age_s(self) -> float:
        return self.time_s - self.last_seen_s

    @property
    def velocity(self) -> tuple[float, float, float]:
        return self.vx_mps, self.vy_mps, self.turn_rate_radps

    def pose_at(self, time_s: float) -> tuple[float, float, float]:
        """The pose extrapolated at constant velocity to time_s."""
        return extrapolate((self.x_m, self.y_m, self.heading_rad), self.velocity, time_s - self.last_seen_s)


def extrapolate(pose, velocity, dt_s: float) -> tuple[float, float, float]:
    """(x, y, heading) moved for dt_s at constant (vx, vy, turn rate)."""
    x, y, heading = pose
    vx, vy, turn_rate = velocity
    return x + vx * dt_s, y + vy * dt_s, float(wrap_angle(heading + turn_rate * dt_s))


def fuse(estimates: Sequence[PoseEstimate], time_s: float, velocity=(0.0, 0.0, 0.0)) -> tuple[float, float, float]:
    """Weighted mean pose at time_s of estimates taken at their own capture times, each
    first moved to time_s at the given constant velocity."""
    if not estimates:
        raise ValueError("fuse needs at least one estimate")
    moved = np.array([
        extrapolate((e.x_m, e.y_m, e.heading_rad), velocity, time_s - e.capture_time_s) for e in estimates
    ])
    weights = np.array([e.weight for e in estimates], dtype=np.float64)
    weights /= weights.sum()
    x, y = weights @ moved[:, :2]
    heading = float(angle_of(weights @ unit(moved[:, 2])))
    return float(x), float(y), heading


class Tracker:
    """Per-robot tracks fused from any number of cameras.

    Each update fuses a robot's estimates at their weight-averaged capture time: moving
    each estimate there at constant velocity and averaging is then the plain weighted
    average, so the fused position does not depend on the velocity estimate, and the
    velocity (a running finite difference of fused positions, velocity_gain the weight of
    each new one) does not feed back on itself. A difference over less than
    velocity_baseline_s weighs proportionally less: the position noise it divides by dt
    grows as 1/dt, and two cameras' frames a few milliseconds apart, fused in consecutive
    ticks, once gave a robot driving at 0.3 m/s a velocity of 2 m/s (and a track 18 cm
    ahead of it a tick later). `poses_at(t)` or `Track.pose_at(t)` bring
    the tracks to the time they are needed. Estimates no newer than a track's are ignored;
    a robot unseen for longer than lost_after_s restarts with zero velocity, since
    extrapolating an old velocity over a long gap is worse than none.
    """

    def __init__(self, robots: Iterable[RobotTag], velocity_gain: float = 0.5, lost_after_s: float = 0.5,
                 velocity_baseline_s: float = 0.05):
        if not 0.0 < velocity_gain <= 1.0:
            raise ValueError(f"velocity_gain must be in (0, 1], got {velocity_gain}")
        if not velocity_baseline_s > 0.0:
            raise ValueError(f"velocity_baseline_s must be positive, got {velocity_baseline_s}")
        self.robot_ids = frozenset(robot.robot_id for robot in robots)
        self.velocity_gain = velocity_gain
        self.velocity_baseline_s = velocity_baseline_s
        self.lost_after_s = lost_after_s
        self._tracks: dict[int, Track] = {}
        self._time_s: float | None = None

    @property
    def tracks(self) -> dict[int, Track]:
        """Tracks of every robot seen so far, keyed by robot id."""
        return dict(self._tracks)

    def poses_at(self, time_s: float) -> dict[int, tuple[float, float, float]]:
        """Every track's (x, y, heading) extrapolated to time_s."""
        return {robot_id: track.pose_at(time_s) for robot_id, track in self._tracks.items()}

    def update(self, estimates: Iterable[PoseEstimate], time_s: float) -> dict[int, Track]:
        """Fuse the estimates (any cameras, any capture times) into the tracks; returns all tracks."""
        if self._time_s is not None and time_s < self._time_s:
            raise ValueError(f"update time {time_s} s is before the previous update at {self._time_s} s")
        self._time_s = time_s
        grouped: dict[int, list[PoseEstimate]] = {}
        for estimate in estimates:
            if estimate.robot_id not in self.robot_ids:
                raise ValueError(f"estimate for unknown robot {estimate.robot_id}; tracking {sorted(self.robot_ids)}")
            grouped.setdefault(estimate.robot_id, []).append(estimate)
        for robot_id, track in self._tracks.items():
            if robot_id not in grouped:
                self._tracks[robot_id] = replace(track, time_s=time_s)
        for robot_id, group in grouped.items():
            self._tracks[robot_id] = self._step(self._tracks.get(robot_id), robot_id, group, time_s)
        return self.tracks

    def _step(self, track: Track | None, robot_id: int, group: list[PoseEstimate], time_s: float) -> Track:
        weights = np.array([e.weight for e in group], dtype=np.float64)
        seen_s = float(weights @ np.array([e.capture_time_s for e in group]) / weights.sum())
        if track is not None and seen_s <= track.last_seen_s:
            return replace(track, time_s=time_s)
        if track is None or seen_s - track.last_seen_s > self.lost_after_s:
            x, y, heading = fuse(group, seen_s)
            return Track(robot_id, x, y, heading, 0.0, 0.0, 0.0, seen_s, time_s, 1)
        x, y, heading = fuse(group, seen_s, track.velocity)
        dt = seen_s - track.last_seen_s
        measured = np.array([(x - track.x_m) / dt, (y - track.y_m) / dt,
                             float(wrap_angle(heading - track.heading_rad)) / dt])
        gain = (1.0 if track.times_seen == 1 else self.velocity_gain) * min(1.0, dt / self.velocity_baseline_s)
        vx, vy, turn_rate = (1 - gain) * np.array(track.velocity) + gain * measured
        return Track(robot_id, x, y, heading, float(vx), float(vy), float(turn_rate), seen_s, time_s,
                     track.times_seen + 1)
