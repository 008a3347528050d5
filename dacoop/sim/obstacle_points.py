"""The release's view of walls: points sampled along every boundary (spec section 1, "Obstacle points").

The authors' release has no solid walls; each boundary is a cloud of sample points, and
everything that asks for "the nearest obstacle point" asks it of those samples: a pursuer's
F_r, wall following and observation numbers 0-1 use the nearest sample, and the evader
averages its repulsion over its 10 nearest. With the outer walls sampled 51 mm apart that
average is much weaker than the nearest point's law, so the release's evader lets itself be
pressed against the walls; the authors' checkpoint was trained against that evader.

The physics stays solid (dacoop.sim.physics): only what the robots *sense* comes from here.

`NearestPoints` answers the queries fast and exactly. The samples come in runs, each a line
of equally spaced points (a box's edge, a polygon's edge) or a circle of them; the nearest k
of one run to a point are the k consecutive ones around its projection onto the run, found
without measuring the others. The arena is cut into square cells, and each cell keeps the
runs that can hold one of the k nearest samples of any point inside it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from dacoop.sim.arena import Arena

WALL_STEP_M = 0.051
"""Sample spacing along the four outer walls (the release's `generate_boundary(..., 51)`, mm)."""
OBSTACLE_STEP_M = 0.011
"""Sample spacing along each obstacle's outline (the release's step of 11 mm)."""
EVADER_POINTS = 10
"""The evader's repulsion is the mean over this many nearest samples (spec section 6, step 3)."""
_TOLERANCE_M = 1e-9


def _count(length: float, step: float) -> int:
    """Samples at 0, step, ... while <= length (the release's np.arange(a, b + 1, step) in mm)."""
    return int(math.floor(length / step + _TOLERANCE_M)) + 1


@dataclass(frozen=True, slots=True)
class Run:
    """Samples `start + i * step * direction` for i in 0..count-1 (a line), or, with
    `radius_m` set, `count` points at equal angles on a circle about `start` from angle 0."""

    start: tuple[float, float]
    direction: tuple[float, float]
    step_m: float
    count: int
    radius_m: float | None = None

    def points(self) -> np.ndarray:
        i = np.arange(self.count)
        if self.radius_m is not None:
            angles = 2.0 * math.pi * i / self.count
            return np.column_stack([self.start[0] + self.radius_m * np.cos(angles),
                                    self.start[1] + self.radius_m * np.sin(angles)])
        return np.asarray(self.start) + np.outer(i * self.step_m, self.direction)

    def nearest(self, x: float, y: float) -> tuple[float, float, float]:
        """The sample of this run nearest (x, y), as (squared distance, x, y)."""
        sx, sy = self.start
        if self.radius_m is None:
            dx, dy = self.direction
            step = self.step_m
            t = ((x - sx) * dx + (y - sy) * dy) / step
            i = 0 if t <= 0.0 else self.count - 1 if t >= self.count - 1 else round(t)
            px, py = sx + i * step * dx, sy + i * step * dy
        else:
            angle_step = 2.0 * math.pi / self.count
            a = round(math.atan2(y - sy, x - sx) / angle_step) * angle_step
            px, py = sx + self.radius_m * math.cos(a), sy + self.radius_m * math.sin(a)
        return (px - x) ** 2 + (py - y) ** 2, px, py

    def k_nearest(self, x: float, y: float, k: int) -> list[tuple[float, float, float]]:
        """The k samples of this run nearest (x, y) (all, if it has fewer), as (squared
        distance, x, y): the k consecutive ones around the point's projection."""
        k = min(k, self.count)
        sx, sy = self.start
        if self.radius_m is None:
            dx, dy = self.direction
            t = ((x - sx) * dx + (y - sy) * dy) / self.step_m
            first = min(max(math.floor(t - (k - 1) / 2.0 + 0.5), 0), self.count - k)
            xs = [sx + i * self.step_m * dx for i in range(first, first + k)]
            ys = [sy + i * self.step_m * dy for i in range(first, first + k)]
        else:
            angle_step = 2.0 * math.pi / self.count
            first = math.floor(math.atan2(y - sy, x - sx) / angle_step - (k - 1) / 2.0 + 0.5)
            angles = [(i % self.count) * angle_step for i in range(first, first + k)]
            xs = [sx + self.radius_m * math.cos(a) for a in angles]
            ys = [sy + self.radius_m * math.sin(a) for a in angles]
        return [((px - x) ** 2 + (py - y) ** 2, px, py) for px, py in zip(xs, ys)]

    def distance_bound(self, points: np.ndarray) -> np.ndarray:
        """A lower bound on the distance from each of points (M, 2) to any sample of the run:
        the distance to its segment, or to its circle."""
        if self.radius_m is not None:
            return np.abs(np.hypot(points[:, 0] - self.start[0], points[:, 1] - self.start[1]) - self.radius_m)
        a = np.asarray(self.start)
        length = (self.count - 1) * self.step_m
        t = np.clip((points - a) @ np.asarray(self.direction), 0.0, length)
        return np.hypot(*(points - a - np.outer(t, self.direction)).T)


def box_runs(x_m: tuple[float, float], y_m: tuple[float, float], step_m: float) -> list[Run]:
    """A box's outline by the release's rule: counter-clockwise from the lower-left corner,
    the bottom edge from x_min in steps while x <= x_max, the right edge at x_max from y_min,
    the top edge over the bottom's x values reversed, the left edge over the right's y values
    reversed (so corners may appear twice, and the top-right one may be missing)."""
    (x0, x1), (y0, y1) = x_m, y_m
    nx, ny = _count(x1 - x0, step_m), _count(y1 - y0, step_m)
    x_last, y_last = x0 + (nx - 1) * step_m, y0 + (ny - 1) * step_m
    return [Run((x0, y0), (1.0, 0.0), step_m, nx), Run((x1, y0), (0.0, 1.0), step_m, ny),
            Run((x_last, y1), (-1.0, 0.0), step_m, nx), Run((x0, y_last), (0.0, -1.0), step_m, ny)]


def polygon_runs(vertices: list[tuple[float, float]], step_m: float) -> list[Run]:
    """A polygon's outline, edge by edge from each vertex in steps of step_m (the last step of
    an edge short, the next edge starting at its end), for shapes the release never had."""
    runs = []
    for a, b in zip(vertices, vertices[1:] + vertices[:1]):
        length = math.dist(a, b)
        if length > _TOLERANCE_M:
            count = _count(length, step_m)
            count -= count > 1 and (count - 1) * step_m > length - _TOLERANCE_M  # b belongs to the next edge
            runs.append(Run(tuple(a), ((b[0] - a[0]) / length, (b[1] - a[1]) / length), step_m, count))
    return runs


def circle_run(center_m: tuple[float, float], radius_m: float, step_m: float) -> Run:
    """A circle's outline at equal arc steps of at most step_m."""
    count = max(8, int(math.ceil(2.0 * math.pi * radius_m / step_m)))
    return Run(tuple(center_m), (1.0, 0.0), 2.0 * math.pi * radius_m / count, count, radius_m)


def arena_runs(arena: Arena, wall_step_m: float = WALL_STEP_M, obstacle_step_m: float = OBSTACLE_STEP_M) -> list[Run]:
    """Every sample run of an arena: the outer walls as one box, then each obstacle."""
    width, height = arena.size_m
    runs = box_runs((0.0, width), (0.0, height), wall_step_m)
    for obstacle in arena.obstacles:
        if obstacle.type == "box":
            runs += box_runs(obstacle.x_m, obstacle.y_m, obstacle_step_m)
        elif obstacle.type == "circle":
            runs.append(circle_run(obstacle.center_m, obstacle.radius_m, obstacle_step_m))
        else:
            runs += polygon_runs(obstacle.polygon_vertices(), obstacle_step_m)
    return runs


def arena_points(arena: Arena) -> np.ndarray:
    """Every sample point (M, 2) of an arena, in the release's order."""
    return np.concatenate([run.points() for run in arena_runs(arena)])


CELL_M = 0.05
MAX_CELLS = 40_000
"""An arena larger than 100 m^2 gets larger cells (and more runs per cell)."""


class NearestPoints:
    """The nearest and the k nearest sample points of an arena, for points inside it.

    Exact: a query gives the points that measuring every sample would (tested). Each cell
    keeps the runs whose lower distance bound from its centre is within d_k(centre) + 2 h
    (h the cell's half-diagonal): a point x in the cell has d_k(x) <= d_k(centre) + h, and
    any sample of a run lies at least bound(centre) - h from x. Two such tables: for the
    nearest sample (k = 1, most cells keep one run) and for the k nearest.
    """

    def __init__(self, runs: list[Run], size_m: tuple[float, float], k: int = EVADER_POINTS):
        points = np.concatenate([run.points() for run in runs])
        if len(points) < k:
            raise ValueError(f"need at least {k} sample points, got {len(points)}")
        self.k = k
        width, height = size_m
        self.cell_m = max(CELL_M, math.sqrt(width * height / MAX_CELLS))
        self.shape = (int(math.ceil(width / self.cell_m)), int(math.ceil(height / self.cell_m)))
        ix, iy = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        centres = (np.column_stack([ix.ravel(), iy.ravel()]) + 0.5) * self.cell_m
        first, kth = [], []
        for c in np.array_split(centres, max(1, len(centres) * len(points) // 2_000_000)):
            d = np.hypot(c[:, None, 0] - points[:, 0], c[:, None, 1] - points[:, 1])
            first.append(d.min(axis=1))
            kth.append(np.partition(d, k - 1, axis=1)[:, k - 1])
        bounds = np.column_stack([run.distance_bound(centres) for run in runs])
        margin = math.sqrt(2.0) * self.cell_m + _TOLERANCE_M
        self.cells_1, self.cells_k = ([tuple(run for run, keep in zip(runs, row) if keep)
                                       for row in (bounds <= np.concatenate(reach)[:, None] + margin).tolist()]
                                      for reach in (first, kth))

    def _cell(self, x: float, y: float) -> int:
        i, j = int(x // self.cell_m), int(y // self.cell_m)
        nx, ny = self.shape
        if not (0 <= i < nx and 0 <= j < ny):  # outside the arena (a query on a wall's far side)
            i, j = min(max(i, 0), nx - 1), min(max(j, 0), ny - 1)
        return i * ny + j

    def nearest(self, x: float, y: float) -> tuple[float, float, float]:
        """The nearest sample (x, y) to (x, y) and its distance."""
        runs = self.cells_1[self._cell(x, y)]
        best = runs[0].nearest(x, y)
        for run in runs[1:]:
            other = run.nearest(x, y)
            if other < best:
                best = other
        return best[1], best[2], math.sqrt(best[0])

    def k_nearest(self, x: float, y: float) -> list[tuple[float, float]]:
        """The k samples nearest (x, y), in no particular order."""
        runs = self.cells_k[self._cell(x, y)]
        if len(runs) == 1:  # most cells: its k nearest are the answer
            return [(px, py) for _, px, py in runs[0].k_nearest(x, y, self.k)]
        ranked = sorted(item for run in runs for item in run.k_nearest(x, y, self.k))
        return [(px, py) for _, px, py in ranked[:self.k]]


@functools.lru_cache(maxsize=32)
def arena_index(arena: Arena) -> NearestPoints:
    """The NearestPoints of an arena's samples, built once per arena (arenas are frozen, so
    equal arenas share one)."""
    return NearestPoints(arena_runs(arena), arena.size_m, EVADER_POINTS)
