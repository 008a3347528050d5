"""Camera intrinsics from ChArUco board images, and synthetic board views to test them.

Print a ChArUco board (`CharucoBoardSpec.image`), show it to the camera from 10-20
directions that put it in every part of the image, tilted 20-40 degrees, then
`calibrate(images, spec)` returns K, the distortion coefficients and the RMS
reprojection error. `Calibration.to_dict()` is what a lab file stores;
`Calibration.camera_model()` is what tracking uses.

    >>> spec = CharucoBoardSpec()
    >>> model = CameraModel(np.array([[700.0, 0, 640], [0, 700, 512], [0, 0, 1]]), np.zeros(5), 1280, 1024)
    >>> calibration = calibrate(render_charuco_views(spec, model, n_views=10), spec)  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import cv2
import numpy as np

from dacoop.robots.synthetic import SyntheticCamera, draw_plane, sensor
from dacoop.robots.tracking import CameraModel, CameraPose


class CalibrationError(ValueError):
    """The images do not determine the intrinsics (too few usable board views)."""


@dataclass(frozen=True)
class CharucoBoardSpec:
    """A ChArUco board: squares across and down, square and marker sides in metres, ArUco dictionary.

    The default (9 x 6 squares of 40 mm, 30 mm markers) fits an A3 sheet. The dictionary
    is not AprilTag 36h11, so a board left in view cannot be taken for a robot.
    """

    squares_x: int = 9
    squares_y: int = 6
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def board(self) -> cv2.aruco.CharucoBoard:
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(f"marker_m ({self.marker_m}) must be positive and smaller than square_m ({self.square_m})")
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r}")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)

    def image(self, px_per_square: int = 100, margin_px: int = 0) -> np.ndarray:
        """The board as a uint8 image; board point (x, y) is at pixel (x, y) / square_m * px_per_square - 0.5
        (plus the margin), with y down the image."""
        size = (self.squares_x * px_per_square, self.squares_y * px_per_square)
        return np.pad(self.board().generateImage(size, marginSize=0), margin_px, constant_values=255)


@dataclass(frozen=True, eq=False)
class Calibration:
    """Intrinsics found by `calibrate`: K (3, 3), OpenCV distortion (k1, k2, p1, p2, k3),
    image size, RMS reprojection error in pixels over views_used board views."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    rms_px: float
    views_used: int

    def camera_model(self) -> CameraModel:
        return CameraModel(self.K, self.dist, self.width, self.height)

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.ravel().tolist(), "width": self.width,
                "height": self.height, "rms_px": self.rms_px, "views_used": self.views_used}

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        return cls(np.array(data["K"], dtype=np.float64), np.array(data["dist"], dtype=np.float64),
                   int(data["width"]), int(data["height"]), float(data["rms_px"]), int(data["views_used"]))


def calibrate(images: Iterable[np.ndarray], board_spec: CharucoBoardSpec, min_corners: int = 8,
              min_views: int = 4) -> Calibration:
    """K and distortion from uint8 grey images of the board (views with fewer than
    min_corners chessboard corners found are skipped)."""
    board = board_spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    object_points, image_points = [], []
    size = None
    n_images = 0
    for image in images:
        n_images += 1
        if size is None:
            size = image.shape[1], image.shape[0]
        elif (image.shape[1], image.shape[0]) != size:
            raise CalibrationError(f"image {n_images - 1} is {image.shape[1]}x{image.shape[0]}, the first was {size[0]}x{size[1]}")
        corners, ids, _, _ = detector.detectBoard(image)
        if ids is None or len(ids) < min_corners:
            continue
        world, pixels = board.matchImagePoints(corners, ids)
        object_points.append(world.astype(np.float32))
        image_points.append(pixels.astype(np.float32))
    if len(object_points) < min_views:
        raise CalibrationError(f"only {len(object_points)} of {n_images} images show the board with at least "
                               f"{min_corners} corners; need {min_views}")
    rms, K, dist, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None)
    return Calibration(K, dist.ravel(), size[0], size[1], float(rms), len(object_points))


def charuco_view_poses(spec: CharucoBoardSpec, model: CameraModel, n_views: int, seed: int = 0) -> list[CameraPose]:
    """Varied views of the board (in its own frame: x across, y down, seen from -z): tilted
    15-40 degrees, about 45 % of the image wide, its centre placed in turn on a 3 x 3 grid
    over the image so that the corners, where distortion is, are covered."""
    rng = np.random.default_rng(seed)
    width_m, height_m = spec.squares_x * spec.square_m, spec.squares_y * spec.square_m
    centre = np.array([width_m / 2, height_m / 2, 0.0])
    distance = model.K[0, 0] * width_m / (0.45 * model.width)
    spots = [(u, v) for v in (0.22, 0.5, 0.78) for u in (0.22, 0.5, 0.78)]
    poses = []
    for k in range(n_views):
        tilt = np.radians(rng.uniform(15, 40))
        azimuth = rng.uniform(0, 2 * np.pi)
        eye = centre + distance * np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
        roll = rng.uniform(-0.5, 0.5)
        centred = CameraPose.looking_at(eye, centre, image_up=(np.sin(roll), -np.cos(roll), 0.0))
        # Turn the camera about its centre so the board centre lands on the chosen spot.
        u, v = spots[k % len(spots)]
        target = np.linalg.solve(model.K, [u * model.width, v * model.height, 1.0])
        target /= np.linalg.norm(target)
        axis = np.cross([0.0, 0.0, 1.0], target)
        angle = np.arcsin(min(np.linalg.norm(axis), 1.0))
        turn, _ = cv2.Rodrigues(axis / max(np.linalg.norm(axis), 1e-12) * angle)
        rotation = turn @ centred.rotation
        poses.append(CameraPose(rotation, -rotation @ eye))
    return poses


def render_charuco_views(spec: CharucoBoardSpec, model: CameraModel, n_views: int = 10, seed: int = 0,
                         noise_sigma: float = 1.0, blur_sigma_px: float = 0.5) -> list[np.ndarray]:
    """Synthetic uint8 images of the board through the lens `model`, one per charuco_view_poses view."""
    px_per_square, margin_px = 40, 20
    texture = spec.image(px_per_square, margin_px).astype(np.float32) * (210 / 255) + 25
    margin_m = margin_px / px_per_square * spec.square_m
    x0, y0 = -margin_m, -margin_m
    x1, y1 = spec.squares_x * spec.square_m + margin_m, spec.squares_y * spec.square_m + margin_m
    corners = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
    images = []
    for k, pose in enumerate(charuco_view_poses(spec, model, n_views, seed)):
        image = np.full((model.height, model.width), 90.0, dtype=np.float32)
        draw_plane(image, texture, corners, SyntheticCamera(model, pose), supersample=2)
        images.append(sensor(image, blur_sigma_px, noise_sigma, seed + k))
    return images
