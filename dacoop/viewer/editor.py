"""Editing an arena in the browser: each edit is a pure function from an Arena to a new one.

`moved`, `resized`, `with_box` and `without` return the edited arena, checked as an arena file
is (dacoop.sim.arena: obstacles inside the walls, spawn regions clear, the evader within
reach) and, beyond that, with the edited obstacle overlapping none it did not overlap before
(`overlaps`; arena files may cross walls on purpose, and those stay); an edit that breaks any
of it raises ArenaError naming the problem, so the viewer keeps the arena it had. The viewer's
commands (dacoop.viewer.commands) apply them and save the result as a file.

>>> from dacoop.sim.arena import load_arena
>>> arena = moved(load_arena("training"), 0, (0.05, 0.0))
>>> arena.obstacles[0].x_m
(0.95, 1.6)
"""

from __future__ import annotations

import json

import numpy as np

from dacoop.sim.arena import TOLERANCE_M, Arena, ArenaError, Box, Circle, Polygon, parse_arena

EDITED = "edited arena"
"""How an edit's problems name the arena (ArenaError's source)."""
NEW_BOX_M = 0.3
"""Side of a box added in the browser."""
SNAP_M = 0.01
"""Drags move obstacles by whole centimetres, so the file keeps round numbers."""
NO_OBSTACLE = "none"
"""The "Obstacle" choice of no obstacle."""


def snapped(offset_m) -> np.ndarray:
    """An (x, y) offset in whole SNAP_M steps."""
    return np.round(np.asarray(offset_m, dtype=float) / SNAP_M) * SNAP_M


def obstacle_label(i: int, ob: Box | Polygon | Circle) -> str:
    """How the editor and its problems name obstacle i (as `dacoop arena check` does)."""
    return f"obstacles[{i}]" + (f" ({ob.name})" if ob.name else "")


def obstacle_options(arena: Arena) -> tuple[str, ...]:
    """The "Obstacle" choices: none, then each obstacle by its label."""
    return (NO_OBSTACLE, *(obstacle_label(i, ob) for i, ob in enumerate(arena.obstacles)))


def extent(ob: Box | Polygon | Circle) -> tuple[np.ndarray, np.ndarray]:
    """Centre and size (width along x, height along y) of the obstacle's bounding box, in metres."""
    if isinstance(ob, Circle):
        return np.array(ob.center_m), np.full(2, 2.0 * ob.radius_m)
    points = np.array(ob.polygon_vertices())
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2.0, hi - lo


def describe(ob: Box | Polygon | Circle) -> str:
    """One line: kind, size and place (what the editor shows of the selected obstacle)."""
    (x, y), (w, h) = extent(ob)
    size = f"{w:.2f} m across" if isinstance(ob, Circle) else f"{w:.2f} x {h:.2f} m"
    return f"{ob.type} {size}, centre ({x:.2f}, {y:.2f}) m"


# -- edits --------------------------------------------------------------------------------------


def moved(arena: Arena, index: int, offset_m) -> Arena:
    """The arena with obstacle `index` moved by offset_m = (dx, dy)."""
    ob = arena.obstacles[index]
    return _replaced(arena, index, _mapped(ob, lambda p: p + np.asarray(offset_m, dtype=float)))


def resized(arena: Arena, index: int, size_m) -> Arena:
    """The arena with obstacle `index` stretched about its centre to the bounding box size_m =
    (width, height); a circle takes the width as its diameter."""
    ob = arena.obstacles[index]
    centre, size = extent(ob)
    if isinstance(ob, Circle):
        data = ob.model_dump(mode="json", exclude_none=True) | {"radius_m": float(size_m[0]) / 2.0}
    else:
        data = _mapped(ob, lambda p: centre + (p - centre) * np.asarray(size_m, dtype=float) / size)
    return _replaced(arena, index, data)


def with_box(arena: Arena, centre_m, size_m=(NEW_BOX_M, NEW_BOX_M)) -> Arena:
    """The arena with a box of size_m added, centred on centre_m."""
    (x, y), (w, h) = centre_m, size_m
    data = _data(arena)
    data["obstacles"].append(_rounded({"type": "box", "x_m": [x - w / 2, x + w / 2], "y_m": [y - h / 2, y + h / 2]}))
    return _checked(data, len(arena.obstacles))


def without(arena: Arena, index: int) -> Arena:
    """The arena less obstacle `index`."""
    data = _data(arena)
    del data["obstacles"][index]
    return _checked(data)


def _replaced(arena: Arena, index: int, obstacle: dict) -> Arena:
    data = _data(arena)
    data["obstacles"][index] = obstacle
    return _checked(data, index, arena)


def _data(arena: Arena) -> dict:
    """The arena as the JSON data of its file."""
    return arena.model_dump(mode="json", exclude_none=True)


def _mapped(ob: Box | Polygon | Circle, move) -> dict:
    """The obstacle's data with its points (box corners, vertices, circle centre) passed through
    move, an (N, 2) -> (N, 2) function."""
    data = ob.model_dump(mode="json", exclude_none=True)
    if isinstance(ob, Box):
        (x0, x1), (y0, y1) = ob.x_m, ob.y_m
        (x0, y0), (x1, y1) = move(np.array([[x0, y0], [x1, y1]]))
        data["x_m"], data["y_m"] = [x0, x1], [y0, y1]
    elif isinstance(ob, Polygon):
        data["vertices_m"] = move(np.array(ob.vertices_m)).tolist()
    else:
        data["center_m"] = move(np.array([ob.center_m]))[0].tolist()
    return _rounded(data)


def _rounded(data):
    """Floats to the micrometre, so sums such as 0.9 + 0.05 are written as 0.95."""
    if isinstance(data, dict):
        return {key: _rounded(value) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [_rounded(value) for value in data]
    return round(float(data), 6) if isinstance(data, (float, np.floating)) else data


def _checked(data: dict, index: int | None = None, before: Arena | None = None) -> Arena:
    """The arena of this data, checked as an arena file is and, for the edited obstacle `index`,
    for overlaps it had not in the arena `before` the edit (None: a new obstacle)."""
    arena = parse_arena(json.dumps(data), EDITED)
    if index is not None:
        kept = set() if before is None else set(overlaps(before, index))
        problems = [(f"obstacles[{index}]", f"overlaps {obstacle_label(j, arena.obstacles[j])} by {depth:.3g} m")
                    for j, depth in overlaps(arena, index).items() if j not in kept]
        if problems:
            raise ArenaError(EDITED, problems)
    return arena


# -- overlaps -----------------------------------------------------------------------------------


def overlaps(arena: Arena, index: int) -> dict[int, float]:
    """The obstacles that obstacle `index` overlaps (touching is fine), and by how far."""
    ob = arena.obstacles[index]
    depths = {j: overlap_m(ob, other) for j, other in enumerate(arena.obstacles) if j != index}
    return {j: depth for j, depth in depths.items() if depth > TOLERANCE_M}


def overlap_m(a: Box | Polygon | Circle, b: Box | Polygon | Circle) -> float:
    """How far two obstacles overlap, by separating axes: the least shift along any axis that
    parts them; 0 or less where they touch or are apart."""
    (pa, ra), (pb, rb) = _outline(a), _outline(b)
    axes = [_edge_normals(pa), _edge_normals(pb)]
    if ra or rb:  # a circle's own axes: from its centre to the other's vertices (or centre)
        between = (pb[None, :, :] - pa[:, None, :]).reshape(-1, 2)
        lengths = np.linalg.norm(between, axis=1)
        axes.append(between[lengths > 0.0] / lengths[lengths > 0.0, None])
    axes = np.vstack(axes)
    if not len(axes):  # two circles on one centre
        return ra + rb
    sa, sb = pa @ axes.T, pb @ axes.T
    gaps = np.maximum(sb.min(axis=0) - rb - sa.max(axis=0) - ra, sa.min(axis=0) - ra - sb.max(axis=0) - rb)
    return float(-gaps.max())


def _outline(ob: Box | Polygon | Circle) -> tuple[np.ndarray, float]:
    """A polygon's vertices with radius 0, or a circle's centre with its radius."""
    if isinstance(ob, Circle):
        return np.array([ob.center_m]), ob.radius_m
    return np.array(ob.polygon_vertices()), 0.0


def _edge_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals of a polygon's edges; none for a single point."""
    if len(points) < 2:
        return np.empty((0, 2))
    edges = np.roll(points, -1, axis=0) - points
    normals = np.column_stack([edges[:, 1], -edges[:, 0]])
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)
