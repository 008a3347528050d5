"""Procedural arenas: varied, valid rooms for training and testing beyond the shipped ones.

``generate_arena(seed, family)`` draws a room of 3-5 m by 4-6 m, the pursuers' spawn row along
its bottom and the evader's region along its top (more than 3 m apart), and obstacles in the
band between them, by family:

- ``gaps``: walls from one side, or from both, with gaps of 0.4-1.0 m;
- ``dead-ends``: a wall from a side with a stub hanging from its free end, which makes a
  pocket that a wall follower can enter and not leave;
- ``staggered``: walls from the left and the right in turn;
- ``crossing``: two walls that cross, and a wall from a side;
- ``pillars``: boxes and circles of 0.1-0.3 m scattered;
- ``blocks``: two to four large boxes;
- ``polygons``: convex polygons (three to six vertices);
- ``mixed``: a wall family and pillars together.

Every arena passes the loader's checks, reachability included: a draw that fails them is drawn
again (attempt 1, 2, ... of the same seed), so a seed always gives the same arena. Seeds are
split so that training, selection and test arenas never share one (``SEEDS``).
"""

from __future__ import annotations

import math

import numpy as np

from dacoop.sim.arena import Arena, GeometryProblems

FAMILIES = ("gaps", "dead-ends", "staggered", "crossing", "pillars", "blocks", "polygons", "mixed")
SEEDS = {"train": range(0, 100_000), "select": range(100_000, 100_100), "test": range(200_000, 200_020)}
"""Disjoint seed ranges: training draws from "train", checkpoints are scored on "select", and
suites/generated.json holds the "test" arenas."""
WALL_M = 0.1
"""Thickness of generated walls (as the paper's)."""
BAND_MARGIN_M = 0.9
"""Obstacles keep this far from the bottom and top walls, where the spawn regions are."""
MAX_ATTEMPTS = 200


def generate_arena(seed: int, family: str | None = None) -> Arena:
    """A valid arena of the family (None: one drawn from the seed), the same for the same seed."""
    if family is not None and family not in FAMILIES:
        raise ValueError(f"family must be one of {', '.join(FAMILIES)}, got {family!r}")
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, attempt])
        kind = family or FAMILIES[int(rng.integers(len(FAMILIES)))]
        width, height = round(float(rng.uniform(3.0, 5.0)), 2), round(float(rng.uniform(4.0, 6.0)), 2)
        obstacles = _OBSTACLES[kind](rng, width, height)
        data = {
            "name": f"generated-{kind}-{seed}",
            "description": f"dacoop arena generate --seed {seed} --family {kind}",
            "size_m": [width, height],
            "obstacles": obstacles,
            "spawn": {"pursuers": {"x_m": [0.2, round(width - 0.2, 3)], "y_m": [0.2, 0.6], "row_spacing_m": 0.4},
                      "evader": {"x_m": [0.2, round(width - 0.2, 3)], "y_m": [round(height - 0.6, 3),
                                                                              round(height - 0.2, 3)]}},
            "default_pursuers": 3,
        }
        try:
            return Arena.model_validate(data)
        except (GeometryProblems, ValueError):  # pydantic's ValidationError is a ValueError
            continue
    raise RuntimeError(f"no valid {family or 'generated'} arena in {MAX_ATTEMPTS} draws of seed {seed}")


def _r(x: float) -> float:
    return round(float(x), 3)


def _box(x0: float, x1: float, y0: float, y1: float) -> dict:
    return {"type": "box", "x_m": [_r(min(x0, x1)), _r(max(x0, x1))], "y_m": [_r(min(y0, y1)), _r(max(y0, y1))]}


def _rows(rng: np.random.Generator, height: float, count: int) -> list[float]:
    """count wall heights spread over the band, at least 0.8 m apart."""
    low, high = BAND_MARGIN_M + 0.1, height - BAND_MARGIN_M - 0.1
    slots = np.linspace(low, high, count + 2)[1:-1] if count > 1 else np.array([(low + high) / 2])
    jitter = min(0.25, (high - low) / (count + 1) / 4)
    return [float(y + rng.uniform(-jitter, jitter)) for y in slots]


def _side_wall(rng: np.random.Generator, width: float, y: float, from_left: bool) -> dict:
    gap = rng.uniform(0.4, 1.0)
    return _box(0.0, width - gap, y, y + WALL_M) if from_left else _box(gap, width, y, y + WALL_M)


def _gaps(rng, width, height) -> list[dict]:
    walls = []
    for y in _rows(rng, height, int(rng.integers(1, 4))):
        if rng.random() < 0.5:
            walls.append(_side_wall(rng, width, y, bool(rng.random() < 0.5)))
        else:  # from both sides, the gap somewhere between
            gap = rng.uniform(0.4, 1.0)
            left = rng.uniform(0.4, width - gap - 0.4)
            walls += [_box(0.0, left, y, y + WALL_M), _box(left + gap, width, y, y + WALL_M)]
    return walls


def _dead_ends(rng, width, height) -> list[dict]:
    walls = []
    for y in _rows(rng, height, int(rng.integers(1, 3))):
        from_left = bool(rng.random() < 0.5)
        wall = _side_wall(rng, width, y, from_left)
        end = wall["x_m"][1] if from_left else wall["x_m"][0]
        stub = rng.uniform(0.4, 0.8) * (1 if rng.random() < 0.5 else -1)  # hanging down or up from the end
        x0 = end - WALL_M if from_left else end
        walls += [wall, _box(x0, x0 + WALL_M, y + (0 if stub < 0 else WALL_M), y + stub + (0 if stub < 0 else WALL_M))]
    return walls


def _staggered(rng, width, height) -> list[dict]:
    left = bool(rng.random() < 0.5)
    walls = []
    for y in _rows(rng, height, int(rng.integers(2, 4))):
        walls.append(_side_wall(rng, width, y, left))
        left = not left
    return walls


def _crossing(rng, width, height) -> list[dict]:
    cx, cy = rng.uniform(1.2, width - 1.2), rng.uniform(BAND_MARGIN_M + 0.8, height - BAND_MARGIN_M - 0.8)
    half_x, half_y = rng.uniform(0.4, min(1.0, cx - 0.5, width - cx - 0.5)), rng.uniform(0.4, 0.8)
    walls = [_box(cx - half_x, cx + half_x, cy - WALL_M / 2, cy + WALL_M / 2),
             _box(cx - WALL_M / 2, cx + WALL_M / 2, cy - half_y, cy + half_y)]
    y = cy + half_y + 0.6 if rng.random() < 0.5 else cy - half_y - 0.6
    if BAND_MARGIN_M < y < height - BAND_MARGIN_M - WALL_M:
        walls.append(_side_wall(rng, width, y, bool(rng.random() < 0.5)))
    return walls


def _pillars(rng, width, height) -> list[dict]:
    out = []
    for _ in range(int(rng.integers(3, 9))):
        x, y = rng.uniform(0.5, width - 0.5), rng.uniform(BAND_MARGIN_M + 0.3, height - BAND_MARGIN_M - 0.3)
        size = rng.uniform(0.1, 0.3)
        if rng.random() < 0.5:
            out.append({"type": "circle", "center_m": [_r(x), _r(y)], "radius_m": _r(size)})
        else:
            out.append(_box(x - size, x + size, y - size, y + size))
    return out


def _blocks(rng, width, height) -> list[dict]:
    out = []
    for _ in range(int(rng.integers(2, 5))):
        w, h = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.9)
        x = rng.uniform(0.3, width - 0.3 - w)
        y = rng.uniform(BAND_MARGIN_M + 0.2, height - BAND_MARGIN_M - 0.2 - h)
        out.append(_box(x, x + w, y, y + h))
    return out


def _polygons(rng, width, height) -> list[dict]:
    out = []
    for _ in range(int(rng.integers(2, 6))):
        cx, cy = rng.uniform(0.8, width - 0.8), rng.uniform(BAND_MARGIN_M + 0.5, height - BAND_MARGIN_M - 0.5)
        count, radius = int(rng.integers(3, 7)), rng.uniform(0.15, 0.45)
        angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, count))
        if np.diff(np.append(angles, angles[0] + 2 * math.pi)).max() >= math.pi:  # keep the centre inside
            angles = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False) + rng.uniform(0, math.pi)
        out.append({"type": "polygon", "vertices_m": [[_r(cx + radius * math.cos(a)), _r(cy + radius * math.sin(a))]
                                                       for a in angles]})
    return out


def _mixed(rng, width, height) -> list[dict]:
    walls = [_gaps, _dead_ends, _staggered][int(rng.integers(3))](rng, width, height)
    return walls + _pillars(rng, width, height)[: int(rng.integers(1, 4))]


_OBSTACLES = {"gaps": _gaps, "dead-ends": _dead_ends, "staggered": _staggered, "crossing": _crossing,
              "pillars": _pillars, "blocks": _blocks, "polygons": _polygons, "mixed": _mixed}


def arena_json(arena: Arena) -> str:
    """An arena as the text of an arena file (what `dacoop arena generate --out` writes)."""
    return arena.model_dump_json(indent=2, exclude_none=True) + "\n"
