"""Robot poses from synthetic camera frames, fusion, tracks (dacoop.robots.tracking), and the
frame sources that feed them (dacoop.robots.camera, dacoop.robots.synthetic)."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from dacoop.robots.camera import (
    CameraError,
    Frame,
    LiveSource,
    RecordedSource,
    VideoFileSource,
    open_device,
    open_source,
    open_stream,
    write_recording,
)
from dacoop.robots.synthetic import SyntheticSource, example_rig, render_frame
from dacoop.robots.tags import TagDetector
from dacoop.robots.tracking import (
    CameraModel,
    CameraPose,
    PoseEstimate,
    ReferenceTag,
    RobotTag,
    Tracker,
    TrackingError,
    fuse,
    planar_pose,
    robot_poses,
    solve_camera_pose,
    tag_corners,
)
from dacoop.sim.geometry import wrap_angle


@pytest.fixture(scope="module")
def rig():
    return example_rig()


@pytest.fixture(scope="module")
def detector():
    return TagDetector()


def solved_pose(rig, detector, camera):
    """A camera's pose solved from a frame of the reference tags alone, as at start-up."""
    return solve_camera_pose(detector.detect(render_frame(camera, rig.scene, {})), rig.scene.reference_tags,
                             camera.model)


# --- geometry by hand ---------------------------------------------------------------------------


def test_tag_corners_follow_the_pinned_order():
    # Printed top toward +y: top-left is at -x, +y of the centre; then clockwise seen from above.
    corners = tag_corners((1.0, 2.0), np.pi / 2, 0.1, 0.12)
    expected = [[0.95, 2.05, 0.12], [1.05, 2.05, 0.12], [1.05, 1.95, 0.12], [0.95, 1.95, 0.12]]
    assert np.allclose(corners, expected)
    centre, heading = planar_pose(corners[:, :2])
    assert np.allclose(centre, [1.0, 2.0]) and heading == pytest.approx(np.pi / 2)
    assert planar_pose(tag_corners((0.3, 0.4), -2.5, 0.2, 0.0)[:, :2])[1] == pytest.approx(-2.5)


def test_camera_pose_looking_at_straight_down():
    pose = CameraPose.looking_at((1.0, 2.0, 3.0), (1.0, 2.0, 0.0), image_up=(0.0, 1.0, 0.0))
    assert np.allclose(pose.position_m, [1.0, 2.0, 3.0])
    # Image right is world +x, image down is world -y, optical axis is world -z.
    assert np.allclose(pose.rotation, [[1, 0, 0], [0, -1, 0], [0, 0, -1]])
    model = CameraModel(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
    assert np.allclose(model.project(np.array([[1.3, 2.0, 0.0], [1.0, 2.6, 0.0]]), pose), [[370, 240], [320, 140]])


# --- accuracy on synthetic frames -----------------------------------------------------------


def test_camera_pose_from_reference_tags(rig, detector):
    for camera in rig.cameras:
        pose = solved_pose(rig, detector, camera)
        assert pose.tags_used == (0, 1, 2, 3)
        assert pose.reprojection_rms_px < 0.2
        assert np.linalg.norm(pose.position_m - camera.pose.position_m) < 0.002
        assert np.degrees(np.arccos((np.trace(pose.rotation @ camera.pose.rotation.T) - 1) / 2)) < 0.05


def test_pose_accuracy_two_distorted_cameras(rig, detector):
    """Two 1280x1024 cameras with lens distortion about 3 m above the arena, six robots with
    100 mm tags at 0.12 m, three random layouts, noise and blur: the requirement is 5 mm and
    1 degree RMS (measured about 0.1 mm and 0.1 degree)."""
    rng = np.random.default_rng(7)
    poses = {camera.name: solved_pose(rig, detector, camera) for camera in rig.cameras}
    position_errors, heading_errors = [], []
    cells = [(x, y) for x in (0.9, 2.7) for y in (0.85, 2.5, 4.15)]  # one robot per cell, clear of each other
    for layout in range(3):
        truth = {i: (x + rng.uniform(-0.4, 0.4), y + rng.uniform(-0.4, 0.4), rng.uniform(-np.pi, np.pi))
                 for i, (x, y) in enumerate(cells)}
        for camera in rig.cameras:
            image = render_frame(camera, rig.scene, truth, blur_sigma_px=0.7, noise_sigma=2.0, seed=layout)
            estimates = robot_poses(detector.detect(image), poses[camera.name], camera.model, rig.scene.robots,
                                    capture_time_s=1.5, camera=camera.name)
            assert sorted(estimates) == list(range(6))
            for robot_id, (x, y, heading) in truth.items():
                e = estimates[robot_id]
                assert (e.capture_time_s, e.camera) == (1.5, camera.name)
                position_errors.append(np.hypot(e.x_m - x, e.y_m - y))
                heading_errors.append(wrap_angle(e.heading_rad - heading))
    rms_position_m = np.sqrt(np.mean(np.square(position_errors)))
    rms_heading_deg = np.degrees(np.sqrt(np.mean(np.square(heading_errors))))
    assert rms_position_m <= 0.005
    assert rms_heading_deg <= 1.0
    assert max(position_errors) < 0.01 and np.degrees(np.max(np.abs(heading_errors))) < 3.0


def test_ignoring_distortion_or_height_would_fail(rig, detector):
    """The tracking must use the lens model and the tag height: either mistake alone costs
    centimetres, so this guards against a silent simplification."""
    camera = rig.cameras[0]
    truth = {0: (0.4, 0.5, 1.0)}  # near a corner of the image, where distortion is large
    found = detector.detect(render_frame(camera, rig.scene, truth))
    pose = solve_camera_pose(found, rig.scene.reference_tags, camera.model)
    good = robot_poses(found, pose, camera.model, rig.scene.robots)[0]
    assert np.hypot(good.x_m - 0.4, good.y_m - 0.5) < 0.002
    pinhole = CameraModel(camera.model.K, np.zeros(5), camera.model.width, camera.model.height)
    no_lens = robot_poses(found, pose, pinhole, rig.scene.robots)
    assert not no_lens or np.hypot(no_lens[0].x_m - 0.4, no_lens[0].y_m - 0.5) > 0.02
    on_floor = [RobotTag(0, 10, 0.10, 0.0, 0.0)]
    # Seen from about 3 m, a 0.12 m high tag projected to the floor is 4 % too large: inside
    # the size check, but tens of millimetres off.
    floor = robot_poses(found, pose, camera.model, on_floor)[0]
    assert np.hypot(floor.x_m - 0.4, floor.y_m - 0.5) > 0.03


def test_unknown_and_wrong_size_tags_are_dropped(rig, detector):
    camera = rig.cameras[0]
    found = detector.detect(render_frame(camera, rig.scene, {0: (1.0, 1.0, 0.0), 1: (2.0, 3.0, 1.0)}))
    pose = solve_camera_pose(found, rig.scene.reference_tags, camera.model)
    robots = [RobotTag(0, 10, tag_size_m=0.10), RobotTag(1, 11, tag_size_m=0.15)]  # tag 11 is printed at 0.10
    assert sorted(robot_poses(found, pose, camera.model, robots)) == [0]


def test_too_few_reference_tags_is_a_clear_error(rig, detector):
    camera = rig.cameras[0]
    found = detector.detect(render_frame(camera, rig.scene, {}))
    with pytest.raises(TrackingError, match=r"at least 2 reference tags.*saw \[3\]"):
        solve_camera_pose([d for d in found if d.tag_id == 3], rig.scene.reference_tags, camera.model)
    with pytest.raises(ValueError, match=r"\(4, 3\)"):
        ReferenceTag(5, np.zeros((3, 3)))


# --- fusion and tracks --------------------------------------------------------------------------


def test_fuse_by_hand():
    a = PoseEstimate(0, 1.0, 2.0, 0.0, capture_time_s=0.0, weight=1.0)
    b = PoseEstimate(0, 1.4, 2.0, np.pi / 2, capture_time_s=0.0, weight=3.0)
    x, y, heading = fuse([a, b], 0.0)
    assert (x, y) == pytest.approx((1.3, 2.0))
    assert heading == pytest.approx(np.arctan2(3, 1))
    # Moving at 0.3 m/s along x: estimates taken at 0 and 0.033 s agree at 0.05 s.
    early = PoseEstimate(0, 1.0, 2.0, 0.0, capture_time_s=0.0)
    late = PoseEstimate(0, 1.0 + 0.3 * 0.033, 2.0, 0.0, capture_time_s=0.033)
    assert fuse([early, late], 0.05, velocity=(0.3, 0.0, 0.0))[0] == pytest.approx(1.015)
    assert fuse([early, late], 0.05)[0] == pytest.approx(1.00495)  # no velocity: 10 mm behind


def test_tracker_learns_constant_velocity():
    tracker = Tracker([RobotTag(3, 13)], velocity_gain=0.5)
    for k in range(10):
        t = 0.1 * k
        tracks = tracker.update([PoseEstimate(3, 1.0 + 0.2 * t, 2.0 - 0.1 * t, 0.5 + 0.4 * t, t)], t)
    track = tracks[3]
    assert track.velocity == pytest.approx((0.2, -0.1, 0.4))
    assert track.pose_at(1.4) == pytest.approx((1.28, 1.86, 1.06))
    assert (track.age_s, track.times_seen) == (0.0, 10)
    # A late frame from before the last sighting changes nothing but the update time.
    late = tracker.update([PoseEstimate(3, 5.0, 5.0, 0.0, capture_time_s=0.85)], 1.0)[3]
    assert (late.x_m, late.last_seen_s, late.age_s) == (track.x_m, track.last_seen_s, pytest.approx(0.1))
    assert tracker.poses_at(1.4)[3] == pytest.approx((1.28, 1.86, 1.06))
    with pytest.raises(ValueError, match="unknown robot 4"):
        tracker.update([PoseEstimate(4, 0.0, 0.0, 0.0, 1.0)], 1.0)
    with pytest.raises(ValueError, match="before the previous update"):
        tracker.update([], 0.5)


def test_a_difference_over_a_few_milliseconds_does_not_throw_the_velocity():
    # 0.3 m/s along x, seen at 15 Hz; then a frame 3 ms after the last, 5 mm off (tag noise).
    tracker = Tracker([RobotTag(3, 13)], velocity_gain=0.5, velocity_baseline_s=0.05)
    for k in range(10):
        t = k / 15
        tracks = tracker.update([PoseEstimate(3, 1.0 + 0.3 * t, 2.0, 0.0, t)], t)
    assert tracks[3].vx_mps == pytest.approx(0.3)
    t = 9 / 15 + 0.003
    track = tracker.update([PoseEstimate(3, 1.0 + 0.3 * t + 0.005, 2.0, 0.0, t)], t)[3]
    # The difference says (0.0009 + 0.005) m / 0.003 s = 1.97 m/s. At full gain the velocity
    # would be 1.13 m/s; a 3 ms baseline has 3/50 of the gain: 0.3 + 0.03 * 1.67 = 0.35 m/s.
    assert track.vx_mps == pytest.approx(0.3 + 0.5 * 0.06 * (0.0059 / 0.003 - 0.3), rel=1e-6)
    # A tick later the track is within 1 cm of the robot, not 6 cm ahead of it.
    assert track.pose_at(t + 1 / 15)[0] - (1.0 + 0.3 * (t + 1 / 15)) < 0.01
    with pytest.raises(ValueError, match="velocity_baseline_s must be positive"):
        Tracker([RobotTag(3, 13)], velocity_baseline_s=0.0)


def test_fusion_at_a_common_time(rig, detector):
    """Camera 1 captures 33 ms after camera 0, the robot moves at 0.3 m/s, and the tracker
    fuses 50 ms after camera 0's capture. Averaging the two estimates as they are is about
    10 mm behind the robot; moving each to the fusion time first must be far better."""
    speed_mps, heading = 0.3, 0.6
    direction = np.array([np.cos(heading), np.sin(heading)])

    def truth(t):
        x, y = np.array([1.2, 1.8]) + speed_mps * t * direction
        return {2: (x, y, heading)}

    cam0, cam1 = rig.cameras
    poses = {c.name: solved_pose(rig, detector, c) for c in rig.cameras}
    sources = [SyntheticSource(cam0, rig.scene, truth, n_frames=12, fps_hz=15.0, start_time_s=0.0, seed=1,
                               noise_sigma=2.0),
               SyntheticSource(cam1, rig.scene, truth, n_frames=12, fps_hz=15.0, start_time_s=0.033, seed=2,
                               noise_sigma=2.0)]
    tracker = Tracker(rig.scene.robots)
    fused_errors, naive_errors = [], []
    for frame0, frame1 in zip(*sources):
        estimates = []
        for frame, camera in ((frame0, cam0), (frame1, cam1)):
            estimates += robot_poses(detector.detect(frame.image), poses[camera.name], camera.model,
                                     rig.scene.robots, frame.capture_time_s, camera.name).values()
        assert len(estimates) == 2
        fusion_time = frame0.capture_time_s + 0.050
        tracker.update(estimates, fusion_time)
        x, y, _ = tracker.poses_at(fusion_time)[2]
        true_xy = np.array(truth(fusion_time)[2][:2])
        fused_errors.append(np.hypot(x - true_xy[0], y - true_xy[1]))
        naive = np.mean([[e.x_m, e.y_m] for e in estimates], axis=0)
        naive_errors.append(np.linalg.norm(naive - true_xy))
    assert np.mean(naive_errors[1:]) == pytest.approx(0.010, abs=0.001)
    assert max(fused_errors[1:]) < 0.001  # from the second update on, once a velocity is known
    assert np.hypot(*tracker.tracks[2].velocity[:2]) == pytest.approx(speed_mps, abs=0.01)


def test_track_age_grows_while_the_tag_is_lost(rig, detector):
    camera = rig.cameras[0]
    pose = solved_pose(rig, detector, camera)
    moving = lambda t: {0: (1.0 + 0.3 * t, 2.0, 0.0), 1: (2.5, 3.0, 1.0)}
    lost = lambda t: {0} if 0.25 < t < 0.5 else ()
    source = SyntheticSource(camera, rig.scene, moving, n_frames=10, fps_hz=10.0, hidden_at=lost)
    tracker = Tracker(rig.scene.robots, lost_after_s=0.15)
    ages = []
    for frame in source:
        estimates = robot_poses(detector.detect(frame.image), pose, camera.model, rig.scene.robots,
                                frame.capture_time_s)
        tracks = tracker.update(estimates.values(), frame.capture_time_s)
        ages.append((tracks[0].age_s, tracks[1].age_s))
        if frame.index == 4:  # lost since frame 3: the last pose and time are kept
            assert tracks[0].last_seen_s == pytest.approx(0.2)
            assert tracks[0].x_m == pytest.approx(1.06, abs=0.001)
    assert np.allclose([a for a, _ in ages], [0, 0, 0, 0.1, 0.2, 0, 0, 0, 0, 0], atol=1e-9)
    assert all(b == 0 for _, b in ages)
    # Lost for 0.3 s > lost_after_s: the track restarted, so its velocity is relearnt from there.
    assert tracks[0].times_seen == 5 and tracks[0].vx_mps == pytest.approx(0.3, abs=0.02)


# --- frame sources ------------------------------------------------------------------------------


def test_missing_camera_names_the_device():
    with pytest.raises(CameraError, match="camera device 97"):
        open_device(97)
    with pytest.raises(CameraError, match="camera device 96"):
        open_source("96")


def test_missing_files_name_the_path(tmp_path):
    with pytest.raises(CameraError, match="nothere.mkv"):
        VideoFileSource(tmp_path / "nothere.mkv")
    with pytest.raises(CameraError, match="take9"):
        RecordedSource(tmp_path / "take9")
    with pytest.raises(CameraError, match="take9.npy"):
        open_source(str(tmp_path / "take9.npy"))


def _frames(n=4):
    rng = np.random.default_rng(3)
    return [Frame(rng.integers(0, 256, (48, 64), dtype=np.uint8), 10.0 + 0.05 * k, k) for k in range(n)]


@pytest.mark.parametrize("name", ["take", "take.npy"])
def test_recordings_round_trip(tmp_path, name):
    frames = _frames()
    path = write_recording(tmp_path / name, frames)
    with open_source(str(path)) as source:
        back = list(source)
    assert [f.index for f in back] == [0, 1, 2, 3]
    assert [f.capture_time_s for f in back] == pytest.approx([10.0, 10.05, 10.1, 10.15])
    assert all(np.array_equal(a.image, b.image) for a, b in zip(frames, back))
    assert source.closed
    with pytest.raises(CameraError, match="read after close"):
        source.read()


def test_recording_without_timestamps_is_an_error(tmp_path):
    path = write_recording(tmp_path / "take", _frames(2))
    (path / "timestamps.txt").unlink()
    with pytest.raises(CameraError, match="timestamps.txt"):
        RecordedSource(path)


def _write_video(path, frames):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 20.0, (64, 48), isColor=False)
    assert writer.isOpened()
    for f in frames:
        writer.write(f.image)
    writer.release()


def test_lossless_video_file(tmp_path):
    path = tmp_path / "take.mkv"
    frames = _frames(5)
    _write_video(path, frames)
    with VideoFileSource(path, start_time_s=2.0) as source:
        back = list(source)
    assert len(back) == 5
    assert [f.capture_time_s for f in back] == pytest.approx([2.0, 2.05, 2.1, 2.15, 2.2])
    assert all(np.array_equal(a.image, b.image) for a, b in zip(frames, back))


def test_stream_through_opencv_ends_with_a_clear_error(tmp_path):
    path = tmp_path / "stream.mkv"
    frames = _frames(5)
    _write_video(path, frames)
    with open_stream(f"file:{path}", timeout_s=1.0) as source:
        first = source.read()
        assert any(np.array_equal(first.image, f.image) for f in frames)
        with pytest.raises(CameraError, match=r"stream file:.*stream\.mkv stopped delivering frames"):
            for _ in range(6):
                source.read()
    start = time.monotonic()
    with pytest.raises(CameraError, match="rtsp://127.0.0.1:9/none"):
        open_stream("rtsp://127.0.0.1:9/none", timeout_s=1.0)
    assert time.monotonic() - start < 3.0


class FakeCapture:
    """A capture that delivers `frames` images, then fails, raises or blocks forever."""

    def __init__(self, frames: int, then: str):
        self.frames, self.then, self.released = frames, then, False
        self.blocked = threading.Event()

    def read(self):
        if self.frames > 0:
            self.frames -= 1
            time.sleep(0.01)
            return True, np.full((4, 6, 3), 7 * self.frames, dtype=np.uint8)
        if self.then == "block":
            self.blocked.wait()  # a driver that never returns
        if self.then == "raise":
            raise OSError("device unplugged")
        return False, None

    def release(self):
        self.released = True


@pytest.mark.parametrize("then, reason", [("fail", "no frame in 2 reads"), ("raise", "OSError: device unplugged")])
def test_live_camera_that_stops_raises_instead_of_hanging(then, reason):
    capture = FakeCapture(frames=3, then=then)
    source = LiveSource(capture, "camera device 5", timeout_s=1.0, max_failures=2)
    first = source.read()
    assert first.image.shape == (4, 6) and first.image.dtype == np.uint8
    with pytest.raises(CameraError, match=f"camera device 5 stopped delivering frames: {reason}"):
        for _ in range(5):
            source.read()
    source.close()
    assert capture.released


def test_live_camera_that_blocks_times_out():
    capture = FakeCapture(frames=1, then="block")
    with LiveSource(capture, "camera stream rtsp://lab/cam1", timeout_s=0.3) as source:
        source.read()
        start = time.monotonic()
        with pytest.raises(CameraError, match=r"rtsp://lab/cam1: no frame within 0.3 s"):
            source.read()
        assert time.monotonic() - start < 1.0
    capture.blocked.set()


def test_live_camera_returns_the_newest_frame():
    capture = FakeCapture(frames=20, then="fail")
    clock = iter(np.arange(100.0, 200.0, 1.0))
    source = LiveSource(capture, "camera device 0", timeout_s=1.0, latency_s=0.5, clock=lambda: next(clock))
    deadline = time.monotonic() + 5.0
    while capture.frames > 12 and time.monotonic() < deadline:  # 7 frames arrive while the loop is busy
        time.sleep(0.01)
    frame = source.read()
    assert frame.index >= 6 and frame.capture_time_s == 100.0 + frame.index - 0.5
    source.close()


def test_synthetic_source_is_deterministic(rig):
    def make():
        return SyntheticSource(rig.cameras[1], rig.scene, lambda t: {0: (1.0 + t, 2.0, 0.0)}, n_frames=2,
                               fps_hz=30.0, start_time_s=5.0, seed=4, noise_sigma=3.0)
    a, b = list(make()), list(make())
    assert [f.capture_time_s for f in a] == pytest.approx([5.0, 5.0 + 1 / 30])
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b))
    assert not np.array_equal(a[0].image, a[1].image)
    with pytest.raises(ValueError, match=r"background is \(10, 10\)"):
        render_frame(rig.cameras[0], rig.scene, {}, background=np.zeros((10, 10)))
