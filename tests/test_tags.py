"""Tag rendering, detection and the pinned corner convention (dacoop.robots.tags)."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from dacoop.robots.synthetic import SyntheticCamera, draw_plane, sensor
from dacoop.robots.tags import TAG_CELLS, Detection, TagDetector, refine_corners, render_tag, write_tag_sheet
from dacoop.robots.tracking import CameraModel, CameraPose, tag_corners

# The data bits of the official tag36h11 images (apriltag-imgs tag36_11_00000.png and
# _00001.png, inside their black border), '#' black, '.' white, top row first. Written out
# from the AprilRobotics family definition (codes 0x0000000d7e00984b and 0x0000000dda664ca7,
# bit i = bit 35 - i of the code at column bit_x[i], row bit_y[i]), independent of OpenCV.
OFFICIAL_DATA = {
    0: ["..#.#.", "#...#.", "#..###", ".#.###", "#.#..#", "###.##"],
    1: ["..#..#", "#.#...", "....##", "#..###", ".#..#.", "##.##."],
}


def official_image(tag_id: int, px_per_cell: int, quiet_cells: int = 2) -> np.ndarray:
    """The official tag image built from OFFICIAL_DATA alone (no OpenCV drawing)."""
    cells = np.zeros((TAG_CELLS, TAG_CELLS), dtype=np.uint8)
    cells[1:-1, 1:-1] = [[255 if ch == "." else 0 for ch in row] for row in OFFICIAL_DATA[tag_id]]
    big = np.kron(cells, np.ones((px_per_cell, px_per_cell), dtype=np.uint8))
    return np.pad(big, quiet_cells * px_per_cell, constant_values=255)


@pytest.fixture(scope="module")
def detector() -> TagDetector:
    return TagDetector()


@pytest.mark.parametrize("tag_id", sorted(OFFICIAL_DATA))
def test_render_tag_is_the_official_image(tag_id):
    rendered = render_tag(tag_id, TAG_CELLS)
    assert np.array_equal(rendered, official_image(tag_id, 1, quiet_cells=0))
    assert rendered.shape == (8, 8) and rendered[0].max() == 0 and rendered[:, 0].max() == 0


def test_detecting_the_official_print_pins_the_corner_order(detector):
    # This pins OpenCV itself: if a later version draws or reads 36h11 the other way up,
    # corner 0 stops being the printed top-left here and the test fails.
    image = official_image(0, 20)  # black square from pixel 40 to 199
    (found,) = detector.detect(image)
    assert found.tag_id == 0
    expected = np.array([[39.5, 39.5], [199.5, 39.5], [199.5, 199.5], [39.5, 199.5]])  # TL, TR, BR, BL
    assert np.allclose(found.corners_px, expected, atol=0.3)


@pytest.mark.parametrize("quarter_turns", [1, 2, 3])
def test_corners_follow_the_printed_tag_when_it_turns(detector, quarter_turns):
    image = official_image(1, 20)
    n = image.shape[0]
    turned = np.ascontiguousarray(np.rot90(image, quarter_turns))
    (found,) = detector.detect(turned)
    printed = np.array([[39.5, 39.5], [199.5, 39.5], [199.5, 199.5], [39.5, 199.5]])
    expected = printed.copy()
    for _ in range(quarter_turns):  # np.rot90 (counter-clockwise) moves (x, y) to (y, n - 1 - x)
        expected = np.column_stack([expected[:, 1], n - 1 - expected[:, 0]])
    assert np.allclose(found.corners_px, expected, atol=0.3)
    # The printed top's direction (BL -> TL) turns with the image: up, left, down, right.
    up = found.corners_px[0] - found.corners_px[3]
    angle = np.radians(90 + 90 * quarter_turns)
    assert np.allclose(up / np.linalg.norm(up), [np.cos(angle), -np.sin(angle)], atol=0.01)  # image y is down


def test_detects_several_tags_sorted_and_nothing_in_noise(detector):
    image = np.full((300, 700), 255, dtype=np.uint8)
    for k, tag_id in enumerate([42, 7, 300]):
        image[70:230, 40 + 220 * k:200 + 220 * k] = render_tag(tag_id, 160)
    found = detector.detect(image)
    assert [d.tag_id for d in found] == [7, 42, 300]
    assert found[0].side_px == pytest.approx(160, abs=0.5)
    assert np.allclose(found[1].centre_px, [119.5, 149.5], atol=0.3)
    noise = np.random.default_rng(0).integers(0, 256, (480, 640), dtype=np.uint8)
    assert detector.detect(noise) == []
    assert detector.detect(np.full((100, 100), 128, dtype=np.uint8)) == []


def test_rejects_bad_inputs(detector):
    with pytest.raises(ValueError, match="587"):
        render_tag(587, 80)
    with pytest.raises(ValueError, match="size_px"):
        render_tag(0, 4)
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(np.zeros((50, 50), dtype=np.float32))


def test_edge_refinement_brings_small_tags_to_a_twentieth_of_a_pixel(detector):
    """A 100 mm tag at about 4 mm a pixel (3 px cells), tilted and blurred: OpenCV's corners
    are about 0.5 px off; the edge fit must bring them under 0.1 px RMS."""
    model = CameraModel(np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]]), np.array([-0.18, 0.05, 0, 0, 0]),
                        640, 480)
    camera = SyntheticCamera(model, CameraPose.looking_at((0.4, 0.3, 2.9), (0.5, 0.5, 0.0), (0.2, 1.0, 0.0)))
    errors = {True: [], False: []}
    for k, heading in enumerate(np.linspace(0.1, 6.0, 8)):
        corners = tag_corners((0.3 + 0.08 * k, 0.4 + 0.05 * k), heading, 0.1, 0.12)
        image = np.full((480, 640), 110.0, dtype=np.float32)
        plate = corners.mean(axis=0) + (corners - corners.mean(axis=0)) * 1.25
        texture = np.pad(render_tag(9, 128), 16, constant_values=255).astype(np.float32) * (210 / 255) + 25
        draw_plane(image, texture, plate, camera)
        frame = sensor(image, blur_sigma_px=0.6, noise_sigma=2.0, seed=k)
        truth = model.project(corners, camera.pose)
        for refine in (True, False):
            (found,) = TagDetector(refine_edges=refine).detect(frame)
            errors[refine].append(np.linalg.norm(found.corners_px - truth, axis=1))
    rms = {refine: float(np.sqrt(np.mean(np.square(e)))) for refine, e in errors.items()}
    assert rms[True] < 0.1
    assert rms[False] > 2 * rms[True]


def test_refine_corners_keeps_corners_it_cannot_fit():
    blank = np.full((100, 100), 200, dtype=np.uint8)
    rough = np.array([[[20.0, 20.0], [60.0, 20.0], [60.0, 60.0], [20.0, 60.0]]])
    assert np.array_equal(refine_corners(blank, rough), rough)


def test_png_sheet_prints_at_true_scale_and_upright(tmp_path, detector):
    dpi, size_m = 200, 0.05
    (path,) = write_tag_sheet([0, 5, 17, 586], tmp_path / "tags.png", size_m, dpi=dpi)
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert image.shape == pytest.approx((0.297 / 0.0254 * dpi, 0.210 / 0.0254 * dpi), abs=1)
    found = detector.detect(image)
    assert [d.tag_id for d in found] == [0, 5, 17, 586]
    for d in found:
        assert d.side_px == pytest.approx(size_m / 0.0254 * dpi, abs=1.0)
        # Printed upright: corner 0 is the top-left of the page's tag.
        assert np.argmin(d.corners_px.sum(axis=1)) == 0


def test_pdf_sheet_has_a_page_per_sheetful(tmp_path):
    (path,) = write_tag_sheet(range(40), tmp_path / "tags.pdf", 0.05)
    data = path.read_bytes()
    assert data.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page\b", data)) == 7  # 2 x 3 tags of 50 mm per A4 page


def test_sheet_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="outside"):
        write_tag_sheet([1, 999], tmp_path / "t.pdf", 0.1)
    with pytest.raises(ValueError, match=r"\.pdf or \.png"):
        write_tag_sheet([1], tmp_path / "t.svg", 0.1)
    with pytest.raises(ValueError, match="does not fit"):
        write_tag_sheet([1], tmp_path / "t.pdf", 0.5)


def test_detection_side_and_centre():
    d = Detection(3, np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]))
    assert d.side_px == 4.0
    assert np.array_equal(d.centre_px, [2.0, 2.0])
