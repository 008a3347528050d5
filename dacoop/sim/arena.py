"""Arenas as data: the JSON format, its validation, loading and spawn rule (spec section 1).

An arena is a rectangle `size_m` = [width_x, height_y] with walls on all four sides and the
origin at its lower-left corner, a list of convex obstacles (boxes, convex polygons, circles),
and two spawn regions: ranges of robot *centres* for the pursuers' row and for the evader.
docs/arena-format.md describes the file format; arenas/arena.schema.json is generated from
the models here (`python -m dacoop.sim.arena --write-schema`) so editors can check files as
they are typed.

Loading never raises anything but `ArenaError`, whose message has one line per problem,
`file: field.path[i]: reason`. The models are pure data: geometry is exposed exactly
(`polygon_vertices()`, or `center_m` and `radius_m`) for the physics to build its shapes.

>>> arena = load_arena("training")
>>> arena.size_m, len(arena.obstacles), arena.max_pursuers()
((3.6, 5.0), 5, 9)
"""

from __future__ import annotations

import argparse
import importlib.resources
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, TextIO, Union

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from dacoop.files import UserFileError, read_user_file
from dacoop.sim.params import ROBOT_RADIUS_M

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

MAX_COORDINATE_M = 1000.0
"""Bound on every number in an arena file; keeps the geometry below free of overflow."""
TOLERANCE_M = 1e-9
"""Slack for touching contacts, so float rounding (3.4 - 0.2 < 3.2) does not reject them."""
SCHEMA_FILE = "arena.schema.json"
OBSTACLE_TYPES = ("box", "polygon", "circle")

# Source checkouts and editable installs: setuptools' editable finder cannot map a package
# without __init__.py, so there `dacoop.arenas` does not import, but the files sit here.
_SOURCE_ARENAS = Path(__file__).resolve().parents[2] / "arenas"

Xy = tuple[float, float]


class ArenaError(ValueError):
    """An arena that cannot be used; `problems` holds (field path, reason) pairs ("" = whole file)."""

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        super().__init__("\n".join(f"{source}: {path}: {reason}" if path else f"{source}: {reason}"
                                   for path, reason in problems))


class GeometryProblems(ValueError):
    """Raised inside validation so the field paths of cross-field checks survive pydantic."""

    def __init__(self, problems: list[tuple[str, str]]):
        self.problems = problems
        super().__init__("; ".join(f"{path}: {reason}" for path, reason in problems))


def _increasing(pair: Xy) -> Xy:
    if not pair[0] < pair[1]:
        raise ValueError(f"need lo < hi, got [{pair[0]:g}, {pair[1]:g}]")
    return pair


def _convex(points: tuple[Xy, ...]) -> tuple[Xy, ...]:
    n = len(points)
    if n < 3:
        raise ValueError(f"need at least 3 points, got {n}")
    turns = []
    for i in range(n):
        (ax, ay), (bx, by), (cx, cy) = points[i - 1], points[i], points[(i + 1) % n]
        ux, uy, vx, vy = bx - ax, by - ay, cx - bx, cy - by
        turns.append((ux * vy - uy * vx, ux * vx + uy * vy))
    for i, (cross, _) in enumerate(turns):
        if cross == 0.0:
            raise ValueError(f"degenerate at vertex {i}: it repeats or lines up with its neighbours")
    signs = [cross > 0.0 for cross, _ in turns]
    if len(set(signs)) > 1:
        odd = signs.index(sum(signs) * 2 < n)
        raise ValueError(f"not convex: the outline turns the other way at vertex {odd}")
    # Same-sign turns can still wind twice (a pentagram); a convex outline turns once.
    winding = abs(sum(math.atan2(cross, dot) for cross, dot in turns)) / (2.0 * math.pi)
    if abs(winding - 1.0) > 1e-6:
        raise ValueError(f"not convex: the outline crosses itself (winds {winding:.0f} times)")
    return points


Metres = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Length = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=MAX_COORDINATE_M)]
Point = Annotated[tuple[Metres, Metres], Field(description="[x, y] in metres")]
Range = Annotated[tuple[Metres, Metres], AfterValidator(_increasing),
                  Field(description="[lo, hi] in metres, lo < hi")]


class _Data(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Box(_Data):
    """Axis-aligned box, x-range by y-range."""

    type: Literal["box"]
    name: str | None = None
    x_m: Range
    y_m: Range

    def polygon_vertices(self) -> list[Xy]:
        """Corners, counter-clockwise from the lower-left one."""
        (x0, x1), (y0, y1) = self.x_m, self.y_m
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


class Polygon(_Data):
    """Convex polygon; the vertices may wind either way."""

    type: Literal["polygon"]
    name: str | None = None
    vertices_m: Annotated[tuple[Point, ...], AfterValidator(_convex),
                          Field(description="at least 3 [x, y] points of a convex outline",
                                json_schema_extra={"minItems": 3})]

    def polygon_vertices(self) -> list[Xy]:
        """Vertices, counter-clockwise."""
        pts = list(self.vertices_m)
        twice_area = sum(ax * by - bx * ay for (ax, ay), (bx, by) in zip(pts, pts[1:] + pts[:1]))
        return pts if twice_area > 0.0 else pts[::-1]


class Circle(_Data):
    """Disc."""

    type: Literal["circle"]
    name: str | None = None
    center_m: Point
    radius_m: Length


Obstacle = Annotated[Union[Box, Polygon, Circle], Field(discriminator="type")]


class PursuerSpawn(_Data):
    """Ranges of the pursuers' centres; they start in a row along +x."""

    x_m: Range
    y_m: Range
    row_spacing_m: Length = Field(0.4, description="x distance between neighbours in the row")


class EvaderSpawn(_Data):
    """Ranges of the evader's centre."""

    x_m: Range
    y_m: Range


class Spawn(_Data):
    pursuers: PursuerSpawn
    evader: EvaderSpawn


class Arena(_Data):
    """A walled rectangle with obstacles and spawn regions; origin at the lower-left corner."""

    schema_path: str | None = Field(None, alias="$schema", exclude=True,
                                    description="JSON Schema of this file, for editors; ignored")
    name: str = Field(description="short name, shown by `dacoop arena check` and in logs")
    description: str = ""
    size_m: Annotated[tuple[Length, Length], Field(description="[width along x, height along y]")]
    obstacles: tuple[Obstacle, ...] = Field((), description="boxes, convex polygons and circles inside the walls")
    spawn: Spawn
    default_pursuers: int = Field(ge=1, description="team size when none is asked for")

    @model_validator(mode="after")
    def _check_geometry(self) -> Arena:
        problems = _geometry_problems(self)
        if problems:
            raise GeometryProblems(problems)
        return self

    def max_pursuers(self) -> int:
        """How many pursuers fit in the spawn row."""
        p = self.spawn.pursuers
        return 1 + int((p.x_m[1] - p.x_m[0] + TOLERANCE_M) / p.row_spacing_m)

    def check_pursuers(self, n: int) -> None:
        """Raise ValueError unless a team of n pursuers can spawn here."""
        if n < 1 or n > self.max_pursuers():
            p = self.spawn.pursuers
            raise ValueError(
                f"arena {self.name!r} fits 1 to {self.max_pursuers()} pursuers in its spawn row "
                f"(x {p.x_m[0]:g}-{p.x_m[1]:g} m at {p.row_spacing_m:g} m spacing), got {n}")

    def spawn_positions(self, n_pursuers: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Start centres by the spawn rule: ((n, 2) pursuers, (2,) evader).

        Draw order: the first pursuer's x then y, then the evader's x then y.
        """
        self.check_pursuers(n_pursuers)
        p, e = self.spawn.pursuers, self.spawn.evader
        row_m = p.row_spacing_m * (n_pursuers - 1)
        first = np.array([rng.uniform(p.x_m[0], max(p.x_m[0], p.x_m[1] - row_m)), rng.uniform(*p.y_m)])
        pursuers = first + np.outer(np.arange(n_pursuers), [p.row_spacing_m, 0.0])
        evader = np.array([rng.uniform(*e.x_m), rng.uniform(*e.y_m)])
        return pursuers, evader


# --- exact geometry for validation (a few vertices each, so plain floats) ---------------------

def _interval_gap(a: Xy, b: Xy) -> float:
    """Distance between two closed intervals (0 where they overlap)."""
    return max(0.0, b[0] - a[1], a[0] - b[1])


def _bounds(ob: Box | Polygon | Circle) -> tuple[float, float, float, float]:
    if isinstance(ob, Circle):
        (x, y), r = ob.center_m, ob.radius_m
        return x - r, y - r, x + r, y + r
    xs, ys = zip(*ob.polygon_vertices())
    return min(xs), min(ys), max(xs), max(ys)


def _point_segment_distance(x, y, a: Xy, b: Xy):
    """Distance from the point (x, y), floats or arrays of points, to the segment a-b."""
    ex, ey, px, py = b[0] - a[0], b[1] - a[1], x - a[0], y - a[1]
    length2 = ex * ex + ey * ey
    t = np.clip((px * ex + py * ey) / length2, 0.0, 1.0) if length2 > 0.0 else 0.0
    return np.hypot(px - t * ex, py - t * ey)


def _separated(a: list[Xy], b: list[Xy]) -> bool:
    """Separating-axis test for two convex CCW polygons (touching is not separated)."""
    for poly in (a, b):
        for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
            nx, ny = y1 - y0, x0 - x1
            pa = [nx * x + ny * y for x, y in a]
            pb = [nx * x + ny * y for x, y in b]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return True
    return False


def _convex_distance(a: list[Xy], b: list[Xy]) -> float:
    """Distance between two convex CCW polygons; 0 when they overlap or touch."""
    if not _separated(a, b):
        return 0.0
    return min(float(_point_segment_distance(*p, q0, q1))
               for poly, other in ((a, b), (b, a)) for p in poly
               for q0, q1 in zip(other, other[1:] + other[:1]))


def _region_distance(ob: Box | Polygon | Circle, x_m: Xy, y_m: Xy) -> float:
    """Distance from the rectangle x_m by y_m to the obstacle's surface."""
    if isinstance(ob, Circle):
        (cx, cy), r = ob.center_m, ob.radius_m
        dx, dy = max(x_m[0] - cx, 0.0, cx - x_m[1]), max(y_m[0] - cy, 0.0, cy - y_m[1])
        return max(0.0, math.hypot(dx, dy) - r)
    rect = [(x_m[0], y_m[0]), (x_m[1], y_m[0]), (x_m[1], y_m[1]), (x_m[0], y_m[1])]
    return _convex_distance(ob.polygon_vertices(), rect)


def _label(i: int, ob: Box | Polygon | Circle) -> str:
    return f"obstacles[{i}]" + (f" ({ob.name})" if ob.name else "")


def _geometry_problems(arena: Arena) -> list[tuple[str, str]]:
    """Cross-field checks: obstacles inside the walls, spawn regions clear, the row fits, and
    then the evader's region within the pursuers' reach."""
    width, height = arena.size_m
    r = ROBOT_RADIUS_M
    problems = []
    for i, ob in enumerate(arena.obstacles):
        x0, y0, x1, y1 = _bounds(ob)
        if x0 < -TOLERANCE_M or y0 < -TOLERANCE_M or x1 > width + TOLERANCE_M or y1 > height + TOLERANCE_M:
            problems.append((f"obstacles[{i}]", f"outside the arena [0, {width:g}] x [0, {height:g}] m: "
                             f"spans x {x0:g}-{x1:g}, y {y0:g}-{y1:g}"))
    for key in ("pursuers", "evader"):
        region = getattr(arena.spawn, key)
        (x0, x1), (y0, y1) = region.x_m, region.y_m
        if x0 < r - TOLERANCE_M or y0 < r - TOLERANCE_M or x1 > width - r + TOLERANCE_M or y1 > height - r + TOLERANCE_M:
            problems.append((f"spawn.{key}", f"centres must keep the robot radius {r:g} m from the walls: "
                             f"need x within {r:g}-{width - r:g}, y within {r:g}-{height - r:g}, "
                             f"got x {x0:g}-{x1:g}, y {y0:g}-{y1:g}"))
        for i, ob in enumerate(arena.obstacles):
            clearance = _region_distance(ob, region.x_m, region.y_m)
            if clearance < r - TOLERANCE_M:
                problems.append((f"spawn.{key}", f"overlaps {_label(i, ob)}: a robot centred in the region "
                                 f"comes within {clearance:.3g} m of it, need at least {r:g} m"))
    p, e = arena.spawn.pursuers, arena.spawn.evader
    gap = math.hypot(_interval_gap(p.x_m, e.x_m), _interval_gap(p.y_m, e.y_m))
    if gap < 2.0 * r - TOLERANCE_M:
        # Refused rather than drawn apart: a redraw would change the spawn rule's draw order
        # (spec section 1), and two regions this close are a mistake in the file.
        problems.append(("spawn.evader", f"comes within {gap:.3g} m of spawn.pursuers: the evader could start "
                         f"inside a pursuer; keep the regions at least two robot radii ({2.0 * r:g} m) apart"))
    if p.row_spacing_m < 2.0 * r - TOLERANCE_M:
        problems.append(("spawn.pursuers.row_spacing_m", f"must be at least two robot radii ({2.0 * r:g} m) "
                         f"so pursuers do not overlap, got {p.row_spacing_m:g}"))
    elif arena.default_pursuers > arena.max_pursuers():
        problems.append(("spawn.pursuers.x_m", f"too narrow for a row of {arena.default_pursuers} pursuers "
                         f"(default_pursuers) at {p.row_spacing_m:g} m spacing: {p.x_m[1] - p.x_m[0]:g} m wide, "
                         f"fits up to {arena.max_pursuers()}"))
    if not problems and not _reachable(arena, arena.spawn.pursuers, arena.spawn.evader):
        problems.append(("spawn.evader", f"out of the pursuers' reach: no way from their spawn row to this region "
                         f"is wide enough for a robot ({2 * r:g} m across)"))
    return problems


REACH_CELL_M = 0.02
"""Grid of the reachability check. A cell is open where its centre is within the robot radius
less one cell of no wall or obstacle, so the check only refuses what is certainly closed: a gap
narrower than about 0.16 m (a robot is 0.2 m across) or none at all."""
REACH_MAX_CELLS = 1_000_000
"""Above this (arenas larger than 20 x 50 m) the cells grow, and the check with them refuses less."""


def _reachable(arena: Arena, start: PursuerSpawn, goal: EvaderSpawn) -> bool:
    """Whether a robot's centre can move through open cells from the start region to the goal."""
    width, height = arena.size_m
    cell_m = max(REACH_CELL_M, math.sqrt(width * height / REACH_MAX_CELLS))
    xs = (np.arange(math.ceil(width / cell_m)) + 0.5) * cell_m
    ys = (np.arange(math.ceil(height / cell_m)) + 0.5) * cell_m
    clear_m = ROBOT_RADIUS_M - cell_m
    open_ = np.outer((xs >= clear_m) & (xs <= width - clear_m), (ys >= clear_m) & (ys <= height - clear_m))
    for ob in arena.obstacles:
        # Only the cells near the obstacle can be closed by it.
        x0, y0, x1, y1 = _bounds(ob)
        i = slice(*np.searchsorted(xs, (x0 - clear_m, x1 + clear_m)))
        j = slice(*np.searchsorted(ys, (y0 - clear_m, y1 + clear_m)))
        x, y = np.meshgrid(xs[i], ys[j], indexing="ij")
        open_[i, j] &= _surface_distance(ob, x, y) >= clear_m

    def cells(region: PursuerSpawn | EvaderSpawn) -> np.ndarray:
        # Within half a cell of the region: every region has some, and they are open, for the
        # region keeps the full radius clear.
        (x0, x1), (y0, y1) = region.x_m, region.y_m
        half = cell_m / 2
        return open_ & np.outer((xs >= x0 - half) & (xs <= x1 + half), (ys >= y0 - half) & (ys <= y1 + half))

    reach, goal_cells = cells(start), cells(goal)
    if not (reach.any() and goal_cells.any()):
        return True  # (float rounding at a grid edge) nothing certain to refuse
    # Each pass opens every run of open cells that a reached cell lies on, along x, then along
    # y: as many passes as the way has turns, not as many as it has cells.
    runs = [_runs(open_, axis) for axis in (0, 1)]
    while not (reach & goal_cells).any():
        grown = reach
        for ids in runs:
            hit = np.zeros(ids.max() + 1, dtype=bool)
            hit[ids[grown]] = True
            grown = hit[ids] & open_
        if np.array_equal(grown, reach):
            return False
        reach = grown
    return True


def _runs(open_: np.ndarray, axis: int) -> np.ndarray:
    """Cell ids, equal for the cells of one run of open cells along axis, and distinct otherwise."""
    breaks = ~open_
    breaks[(slice(None), 0) if axis == 1 else (0, slice(None))] = True  # no run goes past the grid's edge
    order = "C" if axis == 1 else "F"
    return np.cumsum(breaks.ravel(order=order)).reshape(open_.shape, order=order)


def _surface_distance(ob: Box | Polygon | Circle, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance from each point (x, y) to the obstacle; 0 inside it."""
    if isinstance(ob, Circle):
        (cx, cy), r = ob.center_m, ob.radius_m
        return np.maximum(np.hypot(x - cx, y - cy) - r, 0.0)
    vertices = ob.polygon_vertices()
    inside = np.ones(x.shape, dtype=bool)
    distance = np.full(x.shape, np.inf)
    for a, b in zip(vertices, vertices[1:] + vertices[:1]):
        # Left of every edge of a counter-clockwise outline.
        inside &= (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]) >= 0.0
        distance = np.minimum(distance, _point_segment_distance(x, y, a, b))
    return np.where(inside, 0.0, distance)


# --- loading -----------------------------------------------------------------------------------

def _field_path(loc: tuple[int | str, ...]) -> str:
    # Pydantic puts the union's tag after an obstacle's index (obstacles, 2, "polygon", ...);
    # the file has no such level.
    if len(loc) > 2 and loc[0] == "obstacles":
        loc = loc[:2] + loc[3:]
    path = ""
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        elif part.isidentifier() or part == "$schema":
            path += f".{part}" if path else part
        else:  # an unknown key may hold anything, line breaks included
            path += f"[{json.dumps(part)}]"
    return path


def validation_problems(error: ValidationError) -> list[tuple[str, str]]:
    problems = []
    for e in error.errors(include_url=False):
        cause = e.get("ctx", {}).get("error")
        if isinstance(cause, GeometryProblems):
            problems.extend(cause.problems)
            continue
        path, kind, value = _field_path(e["loc"]), e["type"], e["input"]
        if kind == "value_error":
            reason = str(cause)
        elif kind == "missing":
            reason = "missing item" if isinstance(e["loc"][-1], int) else "missing required key"
        elif kind == "extra_forbidden":
            reason = "unknown key"
        elif kind == "union_tag_not_found":
            path, reason = f"{path}.type", f"missing required key, one of {', '.join(OBSTACLE_TYPES)}"
        elif kind == "union_tag_invalid":
            path, reason = f"{path}.type", f"need one of {', '.join(OBSTACLE_TYPES)}, got {_short(value['type'])}"
        else:
            reason = e["msg"][:1].lower() + e["msg"][1:]
            if kind != "json_invalid" and not isinstance(value, (dict, list)):
                reason += f", got {_short(value)}"
        problems.append((path, reason))
    return problems


def _short(value: object) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def parse_arena(text: str | bytes, source: str = "<string>") -> Arena:
    """Arena from JSON text; any problem raises ArenaError naming `source`."""
    try:
        return Arena.model_validate_json(text, strict=True)
    except ValidationError as error:
        raise ArenaError(source, validation_problems(error)) from None


class ShippedFiles:
    """JSON files shipped in a top-level folder of the repository that installs as a package
    (arenas/ as dacoop.arenas, labs/ as dacoop.labs), and how a source names one of them.

    A string without a directory part or suffix is a shipped name; anything else is a path
    (write ./lab for a file called lab).
    """

    def __init__(self, package: str, source_dir: Path, kind: str, exclude: tuple[str, ...] = ()):
        self.package, self.source_dir, self.kind, self.exclude = package, source_dir, kind, exclude

    def folder(self) -> Traversable:
        try:
            return importlib.resources.files(self.package)
        except ModuleNotFoundError:
            # Source checkouts and editable installs (see _SOURCE_ARENAS).
            return self.source_dir

    def names(self) -> list[str]:
        return sorted(f.name[: -len(".json")] for f in self.folder().iterdir()
                      if f.name.endswith(".json") and f.name not in self.exclude)

    @staticmethod
    def is_name(source: str | os.PathLike) -> bool:
        return isinstance(source, str) and "/" not in source and os.sep not in source and not Path(source).suffix

    def file(self, source: str | os.PathLike) -> Path:
        """The file of a shipped name or a path; an unknown name raises ArenaError listing the shipped ones."""
        if not self.is_name(source):
            return Path(source)
        if source not in self.names():
            raise ArenaError(source, [("", f"no shipped {self.kind} of that name; shipped: {', '.join(self.names())} "
                                           "(or give the path of a .json file)")])
        return Path(str(self.folder().joinpath(f"{source}.json")))


ARENAS = ShippedFiles("dacoop.arenas", _SOURCE_ARENAS, "arena", exclude=(SCHEMA_FILE,))


def shipped_arenas() -> list[str]:
    """Names of the arenas shipped in arenas/ (the package dacoop.arenas)."""
    return ARENAS.names()


def load_arena(source: Arena | str | os.PathLike[str]) -> Arena:
    """An Arena as is, a shipped arena by name ("training"), or an arena file by path.

    A string without a directory part or suffix is a name; write ./lab for a file called lab.
    """
    if isinstance(source, Arena):
        return source
    file = ARENAS.file(source)
    try:
        data = read_user_file(file)
    except UserFileError as error:
        raise ArenaError(str(file), [("", error.reason)]) from None
    return parse_arena(data, str(file))


def arena_schema() -> dict:
    """JSON Schema of arena files, generated from the models."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **Arena.model_json_schema()}


def arena_summary(arena: Arena) -> str:
    width, height = arena.size_m
    n_obstacles, n_pursuers = len(arena.obstacles), arena.default_pursuers
    return (f"{arena.name}, {width} x {height} m, {n_obstacles} obstacle{'s' * (n_obstacles != 1)}, "
            f"{n_pursuers} pursuer{'s' * (n_pursuers != 1)} (fits up to {arena.max_pursuers()})")


def check_files(paths: Sequence[str], out: TextIO | None = None) -> int:
    """`dacoop arena check`: one line per file (one per problem for a broken one); 1 if any failed."""
    out = sys.stdout if out is None else out
    failed = False
    for path in paths:
        try:
            arena = load_arena(path)
        except ArenaError as error:
            failed = True
            for field, reason in error.problems:
                print(f"{path}: error: {field}: {reason}" if field else f"{path}: error: {reason}", file=out)
        else:
            print(f"{path}: ok — {arena_summary(arena)}", file=out)
            if arena.schema_path and Path(path).is_file() and not (Path(path).parent / arena.schema_path).is_file():
                # A file copied out of arenas/ keeps a relative path that no longer leads anywhere.
                print(f"{path}: warning: $schema {arena.schema_path!r} is not a file beside it, so editors "
                      f"cannot check it; write one with `dacoop arena schema --out "
                      f"{Path(path).parent / SCHEMA_FILE}`, or drop the field", file=out)
    return int(failed)


def write_schema(path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(arena_schema(), indent=2) + "\n", encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dacoop.sim.arena",
                                     description="Check arena files, or regenerate the arena JSON Schema.")
    parser.add_argument("files", nargs="*", metavar="FILE", help="arena files (or shipped names) to check")
    parser.add_argument("--write-schema", nargs="?", const=str(_SOURCE_ARENAS / SCHEMA_FILE), metavar="PATH",
                        help=f"write the schema (default: {_SOURCE_ARENAS / SCHEMA_FILE}) and exit")
    args = parser.parse_args(argv)
    if args.write_schema:
        write_schema(args.write_schema)
        print(f"wrote {args.write_schema}")
        return 0
    if not args.files:
        parser.error("give arena files to check, or --write-schema")
    return check_files(args.files)


if __name__ == "__main__":
    sys.exit(main())
