"""The endgame: once the evader stands still, a planned way onto the capture ring.

Not part of DACOOP (the spec has no such layer; ``--endgame`` turns it on, with the safety
shield). After the first capture the evader stops moving (spec section 6), so what is left
is a static problem: each pursuer still hunting must get within the capture distance of a
fixed point without touching anything. The potential field pulls straight at the evader,
and the captured teammates around it are obstacle points that it cannot plan around: many
of the shield's time-outs end with the last pursuer stalled outside a ring that has room,
or sliding up and down a wall. On a grid of ``cell_m`` cells the endgame

1. marks the *free* cells, where a robot keeps more than ``margin_m`` of clearance from
   walls, obstacles and every captured teammate;
2. takes as *spots* the free points of a ring ``inset_m`` inside the capture distance,
   and, while two or more pursuers are still hunting, only those spots that leave room on
   the ring for all the others (``ring_capacity``), so that no capture closes the ring to
   the last pursuer;
3. computes the geodesic distance to the spots over the free cells (``distance_field``), a
   few sweeps a step (``Wave``), so that no step waits for a whole plan (the pursuers keep
   their policy's actions for the few steps until it is complete);
4. heads each hunting pursuer towards the lowest point of that field around it
   (``descent_heading``). The shield checks these headings one step ahead like any other
   (``dacoop.control.shield``, ``wanted``), against walls, obstacles and the moving teammates.

The plan is made again whenever a pursuer captures. Where no spot is free (an evader in a
corner, with the first captor across the diagonal, leaves none) the pursuers keep their
policy's actions.

    planner = EndgamePlanner()
    wanted = planner.headings(env.lookahead(), env.arena.size_m, env.obstacle_clearance)
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dacoop.sim.lookahead import Clearance, Lookahead

GRID_CELLS_PER_STEP = 4000
"""Cells of the clearance grid filled in per step before the first capture (about 8 ms)."""
GRID_SLICE_CELLS = 500
"""Cells filled in at a time when a step's work is bounded by time (step_budget_s)."""

_NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]


@dataclass(frozen=True)
class EndgameParams:
    cell_m: float = 0.02
    """Grid cell size, metres."""
    margin_m: float = 0.02
    """Clearance the planned way keeps from walls, obstacles and captured teammates (surface to surface)."""
    inset_m: float = 0.02
    """How far inside the capture distance the spots lie, so a pursuer captures on its way to one."""
    ring_samples: int = 360
    """Points of the ring checked for spots."""
    sweeps_per_step: int = 40
    """Distance field sweeps per step (about 0.3 ms each on the training arena's grid), so no
    step waits for a whole plan. Until the field is complete (up to some 250 sweeps on the
    training arena: 7 steps) the pursuers keep their policy's actions; a partial field is
    followed by nobody."""
    step_budget_s: float | None = None
    """Wall time a step may spend on the grid or the sweeps instead of the fixed amounts
    (GRID_CELLS_PER_STEP, sweeps_per_step), with at least one slice or sweep a step: the
    robot loop sets it to keep its rate on any machine (40 sweeps took up to 130 ms a
    step there, beside its cameras). None keeps the work, and so an evaluation's
    episodes, the same on every machine."""

    def __post_init__(self):
        for name in ("cell_m", "inset_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.margin_m >= 0.0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        if self.ring_samples < 8:
            raise ValueError(f"ring_samples must be at least 8, got {self.ring_samples}")
        if self.sweeps_per_step < 1:
            raise ValueError(f"sweeps_per_step must be at least 1, got {self.sweeps_per_step}")
        if self.step_budget_s is not None and not self.step_budget_s > 0.0:
            raise ValueError(f"step_budget_s must be > 0 or None, got {self.step_budget_s}")


def distance_field(free: np.ndarray, goals: np.ndarray, cell_m: float) -> np.ndarray:
    """Shortest 8-connected path length (m) from each free cell to the nearest free goal cell
    over free cells (inf where none leads). Rows are y, columns x."""
    wave = Wave(free, goals, cell_m)
    while not wave.spread(1000):
        pass
    return wave.field


class Wave:
    """The distance field of distance_field, worked out a few sweeps at a time: each sweep
    relaxes every cell against its 8 neighbours, so after k sweeps every cell whose shortest
    way has at most k steps is exact, a cell reached by longer ways only shows the length of
    one of them, and the cells no way of k steps reaches are still inf."""

    def __init__(self, free: np.ndarray, goals: np.ndarray, cell_m: float):
        self.free = free
        self._padded = np.full((free.shape[0] + 2, free.shape[1] + 2), np.inf)
        self.field = self._padded[1:-1, 1:-1]
        """The field so far (a view that later sweeps update)."""
        self.field[goals & free] = 0.0
        self._steps = [(di, dj, cell_m * float(np.hypot(di, dj))) for di, dj in _NEIGHBOURS]
        self.done = False

    def spread(self, sweeps: int, deadline: float | None = None) -> bool:
        """Up to sweeps more sweeps, and none begun after time.perf_counter() passes deadline
        but the first; True once a sweep changes nothing (the field is exact)."""
        rows, cols = self.free.shape
        for k in range(sweeps):
            if self.done or (k and deadline is not None and time.perf_counter() > deadline):
                break
            relaxed = self.field.copy()
            for di, dj, cost in self._steps:
                np.minimum(relaxed, self._padded[1 + di:rows + 1 + di, 1 + dj:cols + 1 + dj] + cost, out=relaxed)
            relaxed[~self.free] = np.inf
            self.done = np.array_equal(relaxed, self.field)
            self.field[...] = relaxed
        return self.done


def ring_capacity(free: np.ndarray, spacing_rad: float) -> int:
    """How many robots fit on a circle at angular spacing spacing_rad, given which of its
    len(free) evenly spaced sample points are free: each run of free samples holds one robot
    and one more per spacing it spans."""
    free = np.asarray(free, dtype=bool)
    step = 2.0 * np.pi / len(free)
    if free.all():
        return int(2.0 * np.pi // spacing_rad)
    # Runs of consecutive free samples, read from just after a blocked one.
    start = int(np.flatnonzero(~free)[0])
    edges = np.flatnonzero(np.diff(np.r_[False, np.roll(free, -start), False].astype(int)))
    lengths = edges[1::2] - edges[::2]
    return int(sum(int(((n - 1) * step + 1e-9) // spacing_rad) + 1 for n in lengths))


def spots_leaving_room(ring: np.ndarray, free: np.ndarray, others: int, gap_m: float) -> np.ndarray:
    """Which free points of a ring (complex (K,), evenly spaced on a circle) a pursuer may
    capture at so that `others` more still fit on the free rest of it, gap_m apart (centre
    to centre) and gap_m from it."""
    free = np.asarray(free, dtype=bool)
    if others <= 0:
        return free
    radius = float(np.abs(ring[0] - ring.mean()))
    spacing = 2.0 * np.arcsin(min(1.0, gap_m / (2.0 * radius)))
    return np.array([free[k] and ring_capacity(free & (np.abs(ring - ring[k]) > gap_m), spacing) >= others
                     for k in range(len(ring))], dtype=bool)


def descent_heading(field: np.ndarray, cell_m: float, position: complex, fan: int = 72) -> complex | None:
    """Unit heading from position towards the lowest field value among fan points around it
    (at 2.5 cells, and farther while none is finite); None where no finite value is near."""
    directions = np.exp(2j * np.pi * np.arange(fan) / fan)
    for reach in (2.5, 5.0, 10.0):
        values = sample_field(field, cell_m, position + reach * cell_m * directions)
        if np.isfinite(values).any():
            return complex(directions[values.argmin()])
    return None


def sample_field(field: np.ndarray, cell_m: float, points: np.ndarray) -> np.ndarray:
    """The field (values at cell centres) interpolated bilinearly at complex points over the
    finite ones of the four cells around each point; inf where none is finite or the point is
    off the grid. (Requiring all four would hide the one-cell-wide free strips that the
    spots beside a captured teammate or a wall often are.)"""
    u, v = points.real / cell_m - 0.5, points.imag / cell_m - 0.5
    j, i = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - j, v - i
    rows, cols = field.shape
    inside = (i >= 0) & (i + 1 < rows) & (j >= 0) & (j + 1 < cols)
    values = np.full(points.shape, np.inf)
    i, j, fu, fv = i[inside], j[inside], fu[inside], fv[inside]
    corners = np.array([field[i, j], field[i, j + 1], field[i + 1, j], field[i + 1, j + 1]])
    weights = np.array([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
    finite = np.isfinite(corners)
    weights = np.where(finite, weights, 0.0)
    total = weights.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        blend = (weights * np.where(finite, corners, 0.0)).sum(axis=0) / total
    values[inside] = np.where(finite.any(axis=0) & (total > 0.0), blend, np.inf)
    return values


class EndgamePlanner:
    """The endgame of the module docstring: keeps the arena's clearance grid, and the distance
    field until the captured pursuers change."""

    def __init__(self, params: EndgameParams = EndgameParams()):
        self.params = params
        self._source: tuple | None = None
        """(size_m, clearance) the grid was made for."""
        self._built = 0
        """How many cells of the grid (row-major) are filled in."""
        self._cells: np.ndarray | None = None
        """(rows, cols) complex centres of the grid cells."""
        self._clear: np.ndarray | None = None
        """(rows, cols) bool: a robot there keeps margin_m from walls and obstacles."""
        self._plan_for: tuple | None = None
        """(active, [evader, captured...], capture distance) the field was made for."""
        self._wave: Wave | None = None

    def headings(self, look: Lookahead, size_m: tuple[float, float], clearance: Clearance) -> dict[int, complex]:
        """Wanted unit headings for the pursuers still hunting, once one has captured (else none)."""
        captured = ~look.active
        planning = captured.any() and not captured.all()
        budget = self.params.step_budget_s
        deadline = None if budget is None else time.perf_counter() + budget
        # Before the first capture the grid is built a slice a step, so a robot loop never
        # waits for the whole of it (about 80 ms on the training arena); with a deadline, the
        # plan waits for the grid too.
        self._build_grid(size_m, clearance, None if planning else GRID_CELLS_PER_STEP, deadline)
        if not planning or self._built < self._clear.size:
            return {}
        field = self._plan(look, deadline)
        if field is None:
            return {}
        wanted = {}
        for i in np.flatnonzero(look.active):
            heading = descent_heading(field, self.params.cell_m, complex(look.positions[i]))
            if heading is not None:
                wanted[int(i)] = heading
        return wanted

    def _build_grid(self, size_m: tuple[float, float], clearance: Clearance, cells: int | None,
                    deadline: float | None = None) -> None:
        """Fill in `cells` more cells of this arena's clearance grid (None: all the rest), or
        with a deadline, slices of GRID_SLICE_CELLS until it passes (at least one)."""
        p = self.params
        if (size_m, clearance) != self._source:
            self._source, self._plan_for, self._built = (size_m, clearance), None, 0
            cols, rows = (max(1, int(round(s / p.cell_m))) for s in size_m)
            x, y = np.meshgrid((np.arange(cols) + 0.5) * p.cell_m, (np.arange(rows) + 0.5) * p.cell_m)
            self._cells = x + 1j * y
            self._clear = np.zeros(self._cells.shape, dtype=bool)
        if deadline is None:
            self._fill(self._clear.size if cells is None else cells, clearance)
            return
        self._fill(GRID_SLICE_CELLS, clearance)
        while self._built < self._clear.size and time.perf_counter() < deadline:
            self._fill(GRID_SLICE_CELLS, clearance)

    def _fill(self, cells: int, clearance: Clearance) -> None:
        """Fill in the next `cells` cells of the grid (row-major)."""
        flat, centres = self._clear.reshape(-1), self._cells.reshape(-1)
        end = min(len(flat), self._built + cells)
        if end > self._built:
            flat[self._built:end] = clearance(centres[self._built:end]) > self.params.margin_m
            self._built = end

    def _plan(self, look: Lookahead, deadline: float | None) -> np.ndarray | None:
        """The field for this state once complete (None before): made again when a pursuer
        captures, or when the evader or a captured pursuer has moved by half a cell since
        (tracked robots jitter by less)."""
        points = np.r_[look.evader, look.positions[~look.active]]
        plan_for = self._plan_for
        if (plan_for is None or not np.array_equal(plan_for[0], look.active) or plan_for[2] != look.capture_distance_m
                or np.abs(points - plan_for[1]).max() > 0.5 * self.params.cell_m):
            self._plan_for = (look.active.copy(), points, look.capture_distance_m)
            captured = points[1:]
            self._wave = Wave(self._free(self._cells, captured, look), self._spots(captured, look), self.params.cell_m)
        # With a deadline, as many sweeps as it allows (no shortest way has more steps than cells).
        sweeps = self.params.sweeps_per_step if deadline is None else self._wave.free.size
        return self._wave.field if self._wave.spread(sweeps, deadline) else None

    def _free(self, points: np.ndarray, captured: np.ndarray, look: Lookahead) -> np.ndarray:
        """Whether each point is in a free cell and clear of the captured teammates."""
        p = self.params
        i, j = self._cell_of(points)
        rows, cols = self._clear.shape
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        free = np.zeros(points.shape, dtype=bool)
        free[inside] = self._clear[i[inside], j[inside]]
        for mate in captured:
            free &= np.abs(points - mate) > 2.0 * look.robot_radius_m + p.margin_m
        return free

    def _spots(self, captured: np.ndarray, look: Lookahead) -> np.ndarray:
        """Grid cells (bool, the grid's shape) of the spots that leave room for the other hunters."""
        p = self.params
        radius = look.capture_distance_m - p.inset_m
        ring = look.evader + radius * np.exp(2j * np.pi * np.arange(p.ring_samples) / p.ring_samples)
        # A pursuer captures where its way crosses the capture distance, up to about a margin
        # from its spot: the spots are kept two margins apart beyond contact.
        gap = 2.0 * look.robot_radius_m + 2.0 * p.margin_m
        spots = ring[spots_leaving_room(ring, self._free(ring, captured, look), int(look.active.sum()) - 1, gap)]
        cells = np.zeros(self._cells.shape, dtype=bool)
        cells[self._cell_of(spots)] = True
        return cells

    def _cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of the grid cell holding each complex point (off the grid for points outside it)."""
        return (np.floor(points.imag / self.params.cell_m).astype(int),
                np.floor(points.real / self.params.cell_m).astype(int))
