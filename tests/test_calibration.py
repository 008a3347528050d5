"""Camera intrinsics from synthetic ChArUco views (dacoop.robots.calibration)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dacoop.robots.calibration import Calibration, CalibrationError, CharucoBoardSpec, calibrate, render_charuco_views
from dacoop.robots.tracking import CameraModel, CameraPose

SPEC = CharucoBoardSpec()
# The lab cameras' lens: 1280x1024, f = 700 px, a slightly off-centre principal point,
# barrel distortion with a little tangential error.
TRUE_MODEL = CameraModel(np.array([[700.0, 0.0, 636.5], [0.0, 700.7, 514.5], [0.0, 0.0, 1.0]]),
                         np.array([-0.18, 0.05, 0.0012, -0.0008, 0.0]), 1280, 1024)


@pytest.fixture(scope="module")
def calibration() -> Calibration:
    return calibrate(render_charuco_views(SPEC, TRUE_MODEL, n_views=10, seed=0), SPEC)


def distortion_shift_px(model: CameraModel, other: CameraModel) -> float:
    """Largest difference over the image between where the two models put the same rays."""
    xs, ys = np.meshgrid(np.linspace(0, model.width - 1, 17), np.linspace(0, model.height - 1, 13))
    rays = model.undistort(np.column_stack([xs.ravel(), ys.ravel()]))
    points = np.column_stack([rays, np.ones(len(rays))])
    identity = CameraPose(np.eye(3), np.zeros(3))
    return float(np.abs(model.project(points, identity) - other.project(points, identity)).max())


def test_recovers_known_intrinsics_from_ten_views(calibration):
    """Tolerances: focal lengths within 0.2 %, principal point within 2 px, and the fitted
    lens maps every ray within 1 px of the true one, even in the image corners where the
    board was barely seen (measured: 0.03 %, 0.15 px, 0.7 px)."""
    K, true_K = calibration.K, TRUE_MODEL.K
    assert calibration.views_used == 10
    assert calibration.rms_px < 0.2
    assert K[0, 0] == pytest.approx(true_K[0, 0], rel=0.002)
    assert K[1, 1] == pytest.approx(true_K[1, 1], rel=0.002)
    assert np.abs(K[:2, 2] - true_K[:2, 2]).max() < 2.0
    assert distortion_shift_px(TRUE_MODEL, calibration.camera_model()) < 1.0
    assert (calibration.width, calibration.height) == (1280, 1024)


def test_round_trips_through_json(calibration):
    data = json.loads(json.dumps(calibration.to_dict()))
    assert set(data) == {"K", "dist", "width", "height", "rms_px", "views_used"}
    back = Calibration.from_dict(data)
    assert np.array_equal(back.K, calibration.K) and np.array_equal(back.dist, calibration.dist)
    assert (back.width, back.height, back.rms_px, back.views_used) == (1280, 1024, calibration.rms_px, 10)


def test_too_few_board_views_is_a_clear_error():
    blank = [np.full((480, 640), 128, dtype=np.uint8)] * 5
    with pytest.raises(CalibrationError, match="only 0 of 5 images show the board"):
        calibrate(blank, SPEC)
    with pytest.raises(CalibrationError, match="image 1 is 320x240"):
        calibrate([blank[0], np.zeros((240, 320), dtype=np.uint8)], SPEC)


def test_board_spec_is_checked():
    with pytest.raises(ValueError, match="smaller than square_m"):
        CharucoBoardSpec(square_m=0.03, marker_m=0.04).board()
    with pytest.raises(ValueError, match="DICT_9X9"):
        CharucoBoardSpec(dictionary="DICT_9X9").board()
    image = SPEC.image(px_per_square=50, margin_px=10)
    assert image.shape == (6 * 50 + 20, 9 * 50 + 20)
