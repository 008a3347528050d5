"""AprilTag 36h11 tags: detection with OpenCV's ArUco module, rendering, printable sheets.

Corner convention (pinned by tests/test_tags.py; everything downstream relies on it):
a detection's ``corners_px`` are, in this order, the printed **top-left, top-right,
bottom-right, bottom-left** corners of the tag's black square, where "top" is the top of
the official AprilTag image (the apriltag-imgs PNGs, the AprilRobotics detector's
renderer, and `render_tag` here). Going 0 -> 1 -> 2 -> 3 is clockwise as seen looking at
the printed face. Mounted on a robot, the printed top edge (corners 0-1) is the tag's
forward edge; the robot's heading is that direction plus its own heading offset.

OpenCV's `generateImageMarker` draws 36h11 tags turned 180 degrees relative to the
official images, so on an officially printed tag OpenCV's corner 0 is the printed
bottom-right. `_OPENCV_QUARTER_TURNS` is the only place that knows this; `render_tag` and
`detect` both derive from it. If a future OpenCV changes its drawing, the pinned test
(which compares against the official bit pattern) fails instead of headings silently
flipping.

Tag size (``tag_size_m``) is the side of the black square, the distance between the
detected corners, as in the AprilTag convention. Printing adds a white quiet zone of one
cell (1/8 of the tag size) around it.

    >>> detector = TagDetector()
    >>> image = np.pad(render_tag(3, 160), 40, constant_values=255)
    >>> [d.tag_id for d in detector.detect(image)]
    [3]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

TAG_FAMILY = cv2.aruco.DICT_APRILTAG_36h11
TAG_COUNT = 587
TAG_CELLS = 8
"""Cells across the black square (black border plus 6 x 6 data bits)."""
QUIET_ZONE_CELLS = 1
"""White cells needed around the black square for the tag to be detected."""

# The official image is OpenCV's marker image rotated counter-clockwise by this many
# quarter turns (np.rot90). Checked on OpenCV 5.1 against the official codes and bit layout.
_OPENCV_QUARTER_TURNS = 2

_dictionary = cv2.aruco.getPredefinedDictionary(TAG_FAMILY)


@dataclass(frozen=True, eq=False)
class Detection:
    """One tag seen in one image.

    corners_px: (4, 2) float64 pixel coordinates (x right, y down, pixel centres at
    integers) of the printed top-left, top-right, bottom-right, bottom-left corners.
    """

    tag_id: int
    corners_px: np.ndarray

    @property
    def centre_px(self) -> np.ndarray:
        return self.corners_px.mean(axis=0)

    @property
    def side_px(self) -> float:
        """Mean edge length in pixels: how large, and so how precise, the detection is."""
        edges = self.corners_px - np.roll(self.corners_px, 1, axis=0)
        return float(np.sqrt((edges**2).sum(axis=1)).mean())


def _check_id(tag_id: int) -> None:
    if not 0 <= tag_id < TAG_COUNT:
        raise ValueError(f"tag id {tag_id} is outside the 36h11 family (0..{TAG_COUNT - 1})")


class TagDetector:
    """AprilTag 36h11 detector for small tags (about 4 mm a pixel, 3 px a cell).

    OpenCV finds the tags: adaptiveThreshWinSizeMax=13 halves the time of its default
    (19.5 to 11 ms on a 1280x1024 frame) and CORNER_REFINE_SUBPIX is its cheap accurate
    refinement (CORNER_REFINE_APRILTAG costs 330+ ms a frame). On cells of 3 px its
    refinement window shrinks to a few pixels and leaves corners about 0.5 px off (1.3
    degrees of heading on a 100 mm tag); `refine_corners` then fits lines to the four outer
    edges, which brings them to about 0.05 px. Pass refine_edges=False for OpenCV's corners.
    """

    def __init__(self, adaptive_thresh_win_size_max: int = 13, refine_edges: bool = True):
        params = cv2.aruco.DetectorParameters()
        params.adaptiveThreshWinSizeMax = adaptive_thresh_win_size_max
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.refine_edges = refine_edges
        self._detector = cv2.aruco.ArucoDetector(_dictionary, params)

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Tags in a uint8 grey image, sorted by id, corners in the pinned order."""
        if image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError(f"need a 2-D uint8 grey image, got {image.dtype} of shape {image.shape}")
        corners, ids, _ = self._detector.detectMarkers(image)
        if ids is None or len(ids) == 0:
            return []
        pinned = np.roll(np.array(corners, dtype=np.float64).reshape(-1, 4, 2), -_OPENCV_QUARTER_TURNS, axis=1)
        if self.refine_edges:
            pinned = refine_corners(image, refine_corners(image, pinned, search_cells=0.9), search_cells=0.5)
        return sorted((Detection(int(i), c) for c, i in zip(pinned, ids.ravel())), key=lambda d: d.tag_id)


def refine_corners(image: np.ndarray, corners: np.ndarray, search_cells: float = 0.5,
                   samples_per_edge: int = 10) -> np.ndarray:
    """Corners (T, 4, 2) moved to the intersections of lines fitted to the tags' outer edges.

    Along each edge of the black square, intensity profiles across the edge (search_cells
    cells either side of the current estimate; `TagDetector` runs a pass at 0.9 and one
    at 0.5) locate where it rises from ink to paper
    level; a line through those points, refitted without outliers, gives the edge, and
    neighbouring edges meet at the corner. Going outward, the only dark-to-bright step
    within a cell of the edge is the edge itself (the black border is a cell wide and the
    quiet zone a cell of white), so the search cannot lock onto data cells for estimates
    up to a cell off. A tag whose edges cannot be fitted, or whose corners would move by
    more than 0.8 cell, keeps its corners.
    """
    c = np.asarray(corners, dtype=np.float64)
    if len(c) == 0:
        return c
    start, end = c, np.roll(c, -1, axis=1)  # edge k runs from corner k to corner k + 1
    length = np.linalg.norm(end - start, axis=-1)
    direction = (end - start) / length[..., None]
    normal = np.stack([direction[..., 1], -direction[..., 0]], axis=-1)
    outward = (((start + end) / 2 - c.mean(axis=1, keepdims=True)) * normal).sum(axis=-1, keepdims=True)
    normal *= np.sign(outward)
    cell = length.mean(axis=1) / TAG_CELLS

    # Profiles: (tags, 4 edges, samples along, steps across), about 0.3 px a step.
    along = np.linspace(0.15, 0.85, samples_per_edge)
    points = start[:, :, None, :] + along[None, None, :, None] * (end - start)[:, :, None, :]
    steps = int(np.clip(np.ceil(2 * search_cells * cell.max() / 0.3), 8, 60)) + 1
    across = np.linspace(-search_cells, search_cells, steps)
    offsets = across[None, :] * cell[:, None]
    samples = points[:, :, :, None, :] + offsets[:, None, None, :, None] * normal[:, :, None, None, :]
    flat = samples.reshape(1, -1, 2).astype(np.float32)
    profile = cv2.remap(image, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).astype(np.float64).reshape(samples.shape[:-1])

    # The rising crossing of the mid level nearest the current estimate.
    level = (profile.min(axis=-1, keepdims=True) + profile.max(axis=-1, keepdims=True)) / 2
    f0, f1 = profile[..., :-1], profile[..., 1:]
    rising = (f0 < level) & (f1 >= level)
    position = np.arange(steps - 1) + np.clip((level - f0) / np.where(f1 > f0, f1 - f0, 1.0), 0.0, 1.0)
    distance = np.where(rising, np.abs(position - (steps - 1) / 2), np.inf)
    nearest = np.argmin(distance, axis=-1)[..., None]
    found = np.isfinite(np.take_along_axis(distance, nearest, axis=-1)[..., 0])
    shift = (across[0] + np.take_along_axis(position, nearest, axis=-1)[..., 0] * (across[1] - across[0]))
    edge_points = points + (shift * cell[:, None, None])[..., None] * normal[:, :, None, :]

    # Total-least-squares line per edge, refitted once without outliers.
    weight = found.astype(np.float64)
    for _ in range(2):
        centre = (edge_points * weight[..., None]).sum(axis=2) / np.maximum(weight.sum(-1), 1e-9)[..., None]
        spread = (edge_points - centre[:, :, None, :]) * np.sqrt(weight)[..., None]
        line = np.linalg.eigh(np.einsum("tkmi,tkmj->tkij", spread, spread))[1][..., 1]
        offset = edge_points - centre[:, :, None, :]
        residual = np.abs(line[:, :, None, 0] * offset[..., 1] - line[:, :, None, 1] * offset[..., 0])
        limit = np.maximum(0.15 * cell[:, None, None], 3 * np.median(residual, axis=-1, keepdims=True))
        weight *= residual < limit

    # Corner k is where edge k - 1 meets edge k.
    prev_centre, prev_line = np.roll(centre, 1, axis=1), np.roll(line, 1, axis=1)
    system = np.stack([prev_line, -line], axis=-1)
    parallel = np.abs(np.linalg.det(system)) < 1e-6
    system[parallel] = np.eye(2)
    t = np.linalg.solve(system, (centre - prev_centre)[..., None])[..., 0, 0]
    refined = prev_centre + t[..., None] * prev_line
    good = ((weight.sum(axis=-1).min(axis=-1) >= samples_per_edge // 2) & ~parallel.any(axis=-1)
            & (np.linalg.norm(refined - c, axis=-1).max(axis=-1) < 0.8 * cell))
    return np.where(good[:, None, None], refined, c)


def render_tag(tag_id: int, size_px: int) -> np.ndarray:
    """The tag's black square in the official orientation, size_px square, uint8 0/255.

    Cells are as even as the size allows (exact when size_px is a multiple of 8). Corner 0
    of a detection is this image's top-left corner.
    """
    _check_id(tag_id)
    if size_px < TAG_CELLS:
        raise ValueError(f"size_px must be at least {TAG_CELLS}, got {size_px}")
    cells = np.rot90(cv2.aruco.generateImageMarker(_dictionary, tag_id, TAG_CELLS), _OPENCV_QUARTER_TURNS)
    return cv2.resize(np.ascontiguousarray(cells), (size_px, size_px), interpolation=cv2.INTER_NEAREST)


A4_M = (0.210, 0.297)


def write_tag_sheet(
    ids: Iterable[int],
    path: str | Path,
    tag_size_m: float,
    dpi: int = 300,
    page_size_m: tuple[float, float] = A4_M,
    margin_m: float = 0.01,
) -> list[Path]:
    """Write printable tags at true scale to a PDF (one file, a page per sheet) or PNG.

    Each tag is drawn as vector cells with its id, its size and an arrow pointing to the
    printed top (the robot's forward edge when the heading offset is zero). PNG sheets are
    rasterised at `dpi`; when the tags need several pages, PNG pages are written as
    name-1.png, name-2.png, ... Print at 100 % scale and measure the black square.
    Returns the files written.
    """
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as VectorPath

    ids = list(ids)
    for tag_id in ids:
        _check_id(tag_id)
    if not ids:
        raise ValueError("no tag ids to print")
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".pdf", ".png"):
        raise ValueError(f"{path}: tag sheets are written as .pdf or .png")
    width_m, height_m = page_size_m
    cell_m = tag_size_m / TAG_CELLS
    label_m = 0.008
    pitch_x = tag_size_m + 2 * cell_m * QUIET_ZONE_CELLS + 0.004
    pitch_y = pitch_x + label_m
    cols = int((width_m - 2 * margin_m) // pitch_x)
    rows = int((height_m - 2 * margin_m) // pitch_y)
    if cols < 1 or rows < 1:
        raise ValueError(f"a {tag_size_m * 1000:.0f} mm tag does not fit on a {width_m} x {height_m} m page")
    per_page = cols * rows
    pages = [ids[i : i + per_page] for i in range(0, len(ids), per_page)]

    def draw_page(page_ids: Sequence[int]):
        fig = Figure(figsize=(width_m / 0.0254, height_m / 0.0254), dpi=dpi)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.set_xlim(0, width_m)
        ax.set_ylim(height_m, 0)  # y down, so cell rows read like the image
        ax.set_axis_off()
        for n, tag_id in enumerate(page_ids):
            r, c = divmod(n, cols)
            x0 = margin_m + c * pitch_x + cell_m * QUIET_ZONE_CELLS
            y0 = margin_m + r * pitch_y + label_m + cell_m * QUIET_ZONE_CELLS
            # All black cells as one path, so touching cells leave no antialiasing seams.
            cell_rows, cell_cols = np.nonzero(render_tag(tag_id, TAG_CELLS) < 128)
            square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=np.float64)
            vertices = (np.stack([cell_cols, cell_rows], axis=-1)[:, None, :] + square[None]) * cell_m + (x0, y0)
            codes = np.tile([VectorPath.MOVETO] + [VectorPath.LINETO] * 3 + [VectorPath.CLOSEPOLY], len(cell_rows))
            ax.add_patch(PathPatch(VectorPath(vertices.reshape(-1, 2), codes), facecolor="black", edgecolor="none"))
            ax.annotate("", xy=(x0 + tag_size_m / 2, y0 - label_m * 0.85),
                        xytext=(x0 + tag_size_m / 2, y0 - label_m * 0.15),
                        arrowprops=dict(arrowstyle="->", lw=0.8, color="0.4"))
            ax.text(x0, y0 - label_m * 0.5, f"36h11 id {tag_id}", fontsize=6, va="center", color="0.3")
            ax.text(x0 + tag_size_m, y0 - label_m * 0.5, f"{tag_size_m * 1000:g} mm", fontsize=6,
                    va="center", ha="right", color="0.3")
        return fig

    written: list[Path] = []
    if suffix == ".pdf":
        with PdfPages(path) as pdf:
            for page_ids in pages:
                pdf.savefig(draw_page(page_ids))
        written.append(path)
    else:
        for k, page_ids in enumerate(pages, start=1):
            out = path if len(pages) == 1 else path.with_name(f"{path.stem}-{k}{path.suffix}")
            draw_page(page_ids).savefig(out, dpi=dpi)
            written.append(out)
    return written
