"""Synthetic camera frames of tagged robots in the arena, for tests without hardware.

A frame is rendered from known intrinsics (K, radial k1 k2 and tangential p1 p2
distortion), a known camera pose, reference tags on the floor and robots carrying tags at
their height, so every estimate can be compared with the truth. Each planar texture is
drawn exactly through the lens model: every output pixel is undistorted, mapped through
the plane's homography into the texture and sampled, with supersampling for the pixel's
area, so corners land where cv2.projectPoints puts them. Blur, noise and lost tags are
options; the same seed gives the same frame.

World frame: the arena frame (origin at the lower-left corner, metres, z up).

    >>> rig = example_rig()
    >>> image = render_frame(rig.cameras[0], rig.scene, {0: (1.0, 2.0, 0.0)})
    >>> image.shape, image.dtype
    ((1024, 1280), dtype('uint8'))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Collection, Mapping

import cv2
import numpy as np

from dacoop.robots.camera import Frame, FrameSource
from dacoop.robots.tags import QUIET_ZONE_CELLS, TAG_CELLS, render_tag
from dacoop.robots.tracking import CameraModel, CameraPose, ReferenceTag, RobotTag, tag_corners

SPEC_ARENA_M = (3.6, 5.0)
"""The spec's arena, x by y (section 1), the default for example rigs."""
_TEXTURE_PX_PER_CELL = 16

RobotPose = tuple[float, float, float]
"""(x_m, y_m, heading_rad) of a robot in the world frame."""


@dataclass(frozen=True)
class SyntheticCamera:
    """A camera to render from: intrinsics, pose and a name for its frames."""

    model: CameraModel
    pose: CameraPose
    name: str = "synthetic"


@dataclass(frozen=True)
class Scene:
    """What is in the arena: fixed reference tags, the robots' tags, grey levels (0..255)."""

    reference_tags: tuple[ReferenceTag, ...]
    robots: tuple[RobotTag, ...]
    floor_level: float = 110.0
    paper_level: float = 235.0
    ink_level: float = 25.0


def draw_plane(image: np.ndarray, texture: np.ndarray, corners_m: np.ndarray, camera: SyntheticCamera,
               supersample: int = 3) -> None:
    """Draw a planar texture whose image corners lie at world corners (4, 3) TL, TR, BR, BL.

    image is a float grey image, modified in place; texture pixel centres are at integer
    coordinates, so its outer edges are at -0.5 and size - 0.5. Parts behind the camera or
    outside the image are skipped.
    """
    model, pose = camera.model, camera.pose
    cam_corners = corners_m @ pose.rotation.T + pose.translation
    if np.any(cam_corners[:, 2] <= 1e-6):
        return
    # The lens bends straight edges, so bound the quad with points along its edges too.
    s = np.linspace(0.0, 1.0, 5)[:, None]
    outline = np.concatenate([corners_m[i] + s * (corners_m[(i + 1) % 4] - corners_m[i]) for i in range(4)])
    outline_px = model.project(outline, pose)
    x0, y0 = np.floor(outline_px.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(outline_px.max(axis=0)).astype(int) + 2
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, model.width - 1), min(y1, model.height - 1)
    if x1 < x0 or y1 < y0:
        return
    h, w = texture.shape
    texture_corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    to_texture = cv2.getPerspectiveTransform((cam_corners[:, :2] / cam_corners[:, 2:]).astype(np.float32),
                                             texture_corners.astype(np.float32))
    # Sample grid of shape (rows * n, cols * n): n x n samples spread over each pixel's area.
    n = supersample
    offsets = (np.arange(n) + 0.5) / n - 0.5
    sub_x = (np.arange(x0, x1 + 1)[:, None] + offsets).ravel()
    sub_y = (np.arange(y0, y1 + 1)[:, None] + offsets).ravel()
    normalised = _undistort_grid(model, sub_x, sub_y)
    uv = cv2.perspectiveTransform(normalised.reshape(-1, 1, 2), to_texture)
    uv = uv.reshape(normalised.shape).astype(np.float32)
    values = cv2.remap(texture.astype(np.float32), uv[..., 0], uv[..., 1], cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
    inside = ((uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5))
    rows, cols = y1 - y0 + 1, x1 - x0 + 1
    coverage = inside.reshape(rows, n, cols, n).mean(axis=(1, 3))
    drawn = np.where(inside, values, 0.0).reshape(rows, n, cols, n).mean(axis=(1, 3))
    region = image[y0:y1 + 1, x0:x1 + 1]
    region[...] = drawn + (1.0 - coverage) * region


def _undistort_grid(model: CameraModel, xs: np.ndarray, ys: np.ndarray, node_px: float = 4.0) -> np.ndarray:
    """Normalised coordinates (len(ys), len(xs), 2) of the pixel grid xs x ys.

    The lens model is smooth, so undistorting nodes every node_px pixels and interpolating
    bilinearly is within 0.01 px and many times cheaper than undistorting every sample.
    The interpolation is separable: two small matrix products per coordinate.
    """
    def hat_weights(samples: np.ndarray) -> np.ndarray:
        position = (samples - samples[0]) / node_px
        nodes = np.arange(int(np.ceil(position[-1])) + 2)
        return np.maximum(0.0, 1.0 - np.abs(position[:, None] - nodes[None, :]))

    wx, wy = hat_weights(xs), hat_weights(ys)
    nodes_x = xs[0] + node_px * np.arange(wx.shape[1])
    nodes_y = ys[0] + node_px * np.arange(wy.shape[1])
    nodes = model.undistort(np.stack(np.meshgrid(nodes_x, nodes_y), axis=-1).reshape(-1, 2))
    nodes = nodes.reshape(len(nodes_y), len(nodes_x), 2)
    return np.stack([wy @ nodes[..., k] @ wx.T for k in range(2)], axis=-1)


def tag_texture(tag_id: int, scene: Scene) -> np.ndarray:
    """The tag with its white quiet zone, in the scene's grey levels (float32)."""
    black = np.pad(render_tag(tag_id, TAG_CELLS * _TEXTURE_PX_PER_CELL),
                   QUIET_ZONE_CELLS * _TEXTURE_PX_PER_CELL, constant_values=255) < 128
    return np.where(black, scene.ink_level, scene.paper_level).astype(np.float32)


def with_quiet_zone(corners_m: np.ndarray) -> np.ndarray:
    """Corners of the printed square including the quiet zone, from the tag's corners (..., 4, 3)."""
    scale = (TAG_CELLS + 2 * QUIET_ZONE_CELLS) / TAG_CELLS
    centre = corners_m.mean(axis=-2, keepdims=True)
    return centre + (corners_m - centre) * scale


def render_frame(
    camera: SyntheticCamera,
    scene: Scene,
    robot_poses: Mapping[int, RobotPose],
    *,
    hidden: Collection[int] = (),
    background: np.ndarray | None = None,
    blur_sigma_px: float = 0.0,
    noise_sigma: float = 0.0,
    seed: int = 0,
    supersample: int = 3,
) -> np.ndarray:
    """A uint8 grey frame of the scene with robots at robot_poses (keyed by robot id).

    hidden: robot ids whose tags are lost (covered) in this frame. background: the floor
    as this camera sees it (a grey image of the frame's size, e.g. a photo of the lab
    floor); by default a uniform floor_level. blur_sigma_px: Gaussian defocus;
    noise_sigma: Gaussian sensor noise in grey levels, drawn from `seed`.
    """
    shape = (camera.model.height, camera.model.width)
    if background is None:
        image = np.full(shape, scene.floor_level, dtype=np.float32)
    elif background.shape != shape:
        raise ValueError(f"background is {background.shape}, the camera's frames are {shape}")
    else:
        image = background.astype(np.float32)
    for tag in scene.reference_tags:
        draw_plane(image, tag_texture(tag.tag_id, scene), with_quiet_zone(tag.corners_m), camera, supersample)
    robots = {robot.robot_id: robot for robot in scene.robots}
    for robot_id, (x, y, heading) in robot_poses.items():
        if robot_id in hidden:
            continue
        if robot_id not in robots:
            raise ValueError(f"no robot {robot_id} in the scene (robots {sorted(robots)})")
        robot = robots[robot_id]
        corners = tag_corners((x, y), heading - robot.heading_offset_rad, robot.tag_size_m, robot.height_m)
        draw_plane(image, tag_texture(robot.tag_id, scene), with_quiet_zone(corners), camera, supersample)
    return sensor(image, blur_sigma_px, noise_sigma, seed)


def sensor(image: np.ndarray, blur_sigma_px: float = 0.0, noise_sigma: float = 0.0, seed: int = 0) -> np.ndarray:
    """What the sensor makes of an ideal float image: Gaussian defocus, noise, 8-bit levels."""
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        image = image + np.random.default_rng(seed).normal(0.0, noise_sigma, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


class SyntheticSource(FrameSource):
    """Rendered frames of moving robots, as a camera would deliver them.

    Frame k is captured at start_time_s + k / fps_hz with robots at poses_at(capture time);
    hidden_at(capture time) names robots whose tags are lost then. Each frame's noise seed
    is seed + k, so a run is reproducible. Exhausted after n_frames.
    """

    def __init__(self, camera: SyntheticCamera, scene: Scene, poses_at: Callable[[float], Mapping[int, RobotPose]],
                 n_frames: int, fps_hz: float = 15.0, start_time_s: float = 0.0,
                 hidden_at: Callable[[float], Collection[int]] = lambda t: (), seed: int = 0, **render_options):
        super().__init__(f"synthetic:{camera.name}")
        self.camera, self.scene, self.poses_at, self.hidden_at = camera, scene, poses_at, hidden_at
        self.n_frames, self.fps_hz, self.start_time_s, self.seed = n_frames, fps_hz, start_time_s, seed
        self.render_options = render_options
        self._index = 0

    def _read(self) -> Frame | None:
        if self._index >= self.n_frames:
            return None
        k = self._index
        t = self.start_time_s + k / self.fps_hz
        image = render_frame(self.camera, self.scene, self.poses_at(t), hidden=self.hidden_at(t),
                             seed=self.seed + k, **self.render_options)
        self._index += 1
        return Frame(image, t, k)


@dataclass(frozen=True)
class Rig:
    """Cameras and scene of a lab-like setup, shared by tests and benchmarks."""

    cameras: tuple[SyntheticCamera, ...]
    scene: Scene
    arena_m: tuple[float, float]


def example_rig(n_robots: int = 6, distortion=(-0.18, 0.05, 0.0012, -0.0008, 0.0),
                arena_m: tuple[float, float] = SPEC_ARENA_M) -> Rig:
    """Two 1280x1024 cameras about 3 m above the arena's centre, looking down.

    Over the 3.6 x 5.0 m arena both see all of it (about 4.5 mm a pixel on the tags);
    their long image sides run along y, and they differ a little in position, tilt and
    focal length. Four 160 mm reference tags lie 0.25 m in from the arena corners; robot i
    carries tag 10 + i (100 mm, at 0.12 m) with a heading offset of 0 or 90 degrees
    (even and odd i), so both mountings are exercised.
    """
    width, height = 1280, 1024
    ax, ay = arena_m
    centre = np.array([ax / 2, ay / 2, 0.0])
    cameras = []
    for name, eye, target, focal_px in (("cam0", (-0.05, -0.2, 3.05), (0.0, -0.05, 0.0), 700.0),
                                        ("cam1", (0.1, 0.25, 2.95), (0.0, 0.05, 0.0), 710.0)):
        K = np.array([[focal_px, 0.0, width / 2 - 3.5], [0.0, focal_px * 1.001, height / 2 + 2.5], [0, 0, 1]])
        pose = CameraPose.looking_at(centre + eye, centre + target, image_up=(-1.0, 0.0, 0.0))
        cameras.append(SyntheticCamera(CameraModel(K, np.array(distortion), width, height), pose, name))
    references = tuple(
        ReferenceTag.on_floor(tag_id, corner, 0.16)
        for tag_id, corner in enumerate([(0.25, 0.25), (ax - 0.25, 0.25), (ax - 0.25, ay - 0.25), (0.25, ay - 0.25)])
    )
    robots = tuple(RobotTag(i, 10 + i, 0.10, 0.12, (np.pi / 2) * (i % 2)) for i in range(n_robots))
    return Rig(tuple(cameras), Scene(references, robots), arena_m)
