"""Drawing one environment Snapshot in a viser scene: the nodes are made once, then updated.

`SceneView` owns every scene node of one arena and one team size. `draw(frame)` moves and
recolours those nodes from a `Frame` (a Snapshot plus what only the viewer knows: the
policy's Q-values and the teleop state); it never adds nodes, so a frame costs a few dozen
small messages, grouped in `server.atomic()` so a browser applies them together.

Node names (tests and the replay page rely on them): ``/robots/{i}`` is pursuer i (its
position is the pursuer's centre, z = 0), ``/robots/evader`` the evader, each with a child
``heading`` frame turned to the robot's heading. The force arrows are one node per kind,
``/forces/F_a``, ``/forces/F_r``, ``/forces/F_in`` and ``/forces/F``, drawn from each pursuer's
centre with ``ARROW_M_PER_UNIT`` metres per unit of force, capped at ``ARROW_MAX_M`` and
clipped to the arena's walls.

The world is the arena's plane z = 0 with +y up on screen; `top_down_camera` gives the
narrow-angle camera high above that shows the whole arena (viser has no orthographic camera).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from dacoop.sim.arena import Arena, Circle
from dacoop.sim.env import EVADER, Snapshot
from dacoop.sim.params import EVADER_SPEED_MPS, WorldParams
from dacoop.viewer.editor import snapped

LAYERS = ("sensing", "trails", "labels", "F_a", "F_r", "F_in", "F")
"""What the "Show" checkboxes switch on and off."""
FORCES = ("F_a", "F_r", "F_in", "F")

ARROW_M_PER_UNIT = 0.4
ARROW_MAX_M = 1.0
TRAIL_POINTS = 150
"""Drawn frames kept in each robot's trail."""
_WORLD = WorldParams()
_STEP_REACH_M = max(_WORLD.pursuer_speed_mps, EVADER_SPEED_MPS) * _WORLD.dt_s
"""No robot moves farther in one step: a bigger jump between drawn frames is a new episode."""
CAMERA_FOV_RAD = math.radians(20.0)
CAMERA_MARGIN = 1.15
"""The camera frames the arena's larger side times this."""

FLOOR = (246, 246, 242)
WALL = (70, 72, 82)
PURSUER = (40, 110, 230)
CAPTURED = (30, 165, 85)
EVADER_COLOR = (225, 45, 35)
NOSE = (255, 255, 255)
SENSING = (150, 185, 240)
TRAIL_PURSUER = (125, 165, 240)
TRAIL_EVADER = (240, 145, 135)
FORCE_COLORS = {"F_a": (0, 140, 50), "F_r": (215, 85, 0), "F_in": (125, 35, 185), "F": (25, 25, 25)}
WALL_FOLLOW_BY_HEADING = (245, 165, 0)
WALL_FOLLOW_BY_TEAMMATES = (220, 40, 180)
TELEOP = (250, 200, 0)

_ROBOT_RADIUS_M = _WORLD.robot_radius_m
_SENSING_RANGE_M = _WORLD.sensing_range_m
_BODY_HEIGHT_M = 0.04
_MARK_Z_M = 0.05
_ARROW_Z_M = {"F_a": 0.07, "F_r": 0.08, "F_in": 0.09, "F": 0.10}
_HIDDEN_Z_M = -1.0
"""Arrows that have nothing to show go under the opaque floor (an arrow always has a head)."""


@dataclass(frozen=True)
class Frame:
    """What one drawing shows: the environment's snapshot and the viewer's own state."""

    snapshot: Snapshot
    q_values: np.ndarray | None = None
    """(N, 24) Q-values of the step just taken (learned policies only)."""
    teleop_agent: int | str | None = None
    """The agent a user steers (pursuer index or "evader"), if any."""
    teleop_target: np.ndarray | None = None
    """(2,) the point it steers to, if one was clicked."""


LEGEND = (
    (PURSUER, "pursuer (the white triangle: its heading)"),
    (CAPTURED, "a pursuer that has captured: it stops, and repels the others (a virtual obstacle)"),
    (EVADER_COLOR, "evader; its thin ring: the capture distance (0.2 m, 0.3 m after the first capture)"),
    (WALL, "walls and obstacles"),
    (FORCE_COLORS["F_a"], "F_a, attraction to the evader (unit length)"),
    (FORCE_COLORS["F_r"], "F_r, obstacle repulsion (0.4 m a unit, capped at 1 m)"),
    (FORCE_COLORS["F_in"], "F_in, teammates"),
    (FORCE_COLORS["F"], "F, the heading the pursuer follows"),
    (WALL_FOLLOW_BY_HEADING, "ring: wall following by its heading"),
    (WALL_FOLLOW_BY_TEAMMATES, "ring: wall following by its teammates (|F_in| at least B)"),
    (TELEOP, "thick ring: the agent under teleop; small mark: its clicked target"),
    (TRAIL_PURSUER, "pursuers' trails"),
    (TRAIL_EVADER, "the evader's trail"),
    (SENSING, "sensing range, 2 m (off by default)"),
)
"""Every colour and mark the arena view draws, in the words of the panel's legend."""


def legend_html() -> str:
    """The legend as HTML: a swatch of each colour and what it marks (styled by web/dacoop.css)."""
    rows = "".join(f'<div class="dacoop-legend-row"><span class="dacoop-swatch" style="background:rgb{color}">'
                   f'</span><span>{text}</span></div>' for color, text in LEGEND)
    return f'<div class="dacoop-legend">{rows}</div>'


def top_down_camera(arena: Arena) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of a camera with CAMERA_FOV_RAD that sees the whole arena from above."""
    width, height = arena.size_m
    half_view_m = CAMERA_MARGIN * max(width, height) / 2.0
    distance_m = half_view_m / math.tan(CAMERA_FOV_RAD / 2.0)
    return (width / 2.0, height / 2.0, distance_m), (width / 2.0, height / 2.0, 0.0)


def ring(radius_m: float, segments: int = 48, z_m: float = 0.0) -> np.ndarray:
    """(segments, 2, 3) line segments of a circle around the origin."""
    angles = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    points = np.stack([radius_m * np.cos(angles), radius_m * np.sin(angles), np.full(segments + 1, z_m)], axis=1)
    return np.stack([points[:-1], points[1:]], axis=1)


def prism(vertices: list[tuple[float, float]], height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a convex counter-clockwise polygon extruded from z = 0 to height_m."""
    outline = np.asarray(vertices, dtype=float)
    n = len(outline)
    bottom = np.column_stack([outline, np.zeros(n)])
    top = np.column_stack([outline, np.full(n, height_m)])
    faces = [(n, n + i, n + i + 1) for i in range(1, n - 1)]  # top fan
    faces += [(0, i + 1, i) for i in range(1, n - 1)]  # bottom fan, facing down
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + j), (i, n + j, n + i)]
    return np.vstack([bottom, top]), np.asarray(faces, dtype=np.uint32)


def heading_wxyz(headings: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions turning +x to each (N, 2) heading about +z."""
    half = np.arctan2(headings[:, 1], headings[:, 0]) / 2.0
    return np.column_stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)])


def clip_to_arena(starts: np.ndarray, ends: np.ndarray, size_m: tuple[float, float]) -> np.ndarray:
    """(N, 2) ends of the segments from (N, 2) starts inside the rectangle [0, width] x [0, height],
    shortened where they would cross its walls."""
    delta = ends - starts
    limits = np.where(delta > 0.0, np.asarray(size_m) - starts, -starts)  # how far each axis may go
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(delta != 0.0, limits / delta, np.inf)
    t = np.clip(reach.min(axis=1), 0.0, 1.0)
    return starts + delta * t[:, None]


def force_arrows(positions: np.ndarray, forces: np.ndarray, z_m: float, shown: np.ndarray,
                 size_m: tuple[float, float]) -> np.ndarray:
    """(N, 2, 3) arrow start and end points, clipped to the arena of size_m; rows not shown (or
    zero) go under the floor."""
    length = np.sqrt((forces**2).sum(axis=1))
    drawn = np.minimum(ARROW_M_PER_UNIT * length, ARROW_MAX_M)
    scale = np.divide(drawn, length, out=np.zeros_like(length), where=length > 0.0)
    points = np.empty((len(positions), 2, 3))
    points[:, 0, :2] = positions
    points[:, 1, :2] = clip_to_arena(positions, positions + forces * scale[:, None], size_m)
    visible = shown & (length > 0.0)
    points[:, :, 2] = np.where(visible, z_m, _HIDDEN_Z_M)[:, None]
    return points


def pursuer_label(i: int, s: Snapshot, teleop: bool) -> str:
    """The text beside pursuer i: its (eta, lambda) and its marks."""
    lines = [f"P{i}  η {s.eta[i]:.2f}  λ {s.lam[i]:.2f}"]
    if s.captured[i]:
        lines.append("captured")
    elif s.wall_following[i]:
        lines.append("wall-follow: " + ("by teammates" if s.wall_follow_by_teammates[i] else "by heading"))
    if teleop:
        lines.append("TELEOP")
    return "\n".join(lines)


def evader_label(s: Snapshot, teleop: bool) -> str:
    return f"evader: {s.evader_mode}" + ("\nTELEOP" if teleop else "")


class SceneView:
    """The scene nodes of one arena and team; `draw` updates them, `remove` deletes them.

    With `edit` (a function taking a command, see dacoop.viewer.commands), the obstacles answer
    the mouse: a click gives ``edit("select_obstacle", k)``; a drag selects obstacle k, moves it
    on screen in whole SNAP_M steps and, on release, gives ``edit("move_obstacle", k, (dx, dy))``.
    """

    def __init__(self, server, arena: Arena, n_pursuers: int, shown: dict[str, bool] | None = None, edit=None):
        self.server, self.arena, self.n, self.edit = server, arena, n_pursuers, edit
        self.shown = {layer: True for layer in LAYERS} | (shown or {})
        self._handles: list = []
        self._last: dict = {}
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._last_step = -1
        with server.atomic():
            self._add_arena()
            self._add_robots()
            self._add_overlays()
        self._apply_visibility()

    def _add(self, method: str, name: str, *args, **kwargs):
        handle = getattr(self.server.scene, method)(name, *args, **kwargs)
        self._handles.append(handle)
        return handle

    # -- building --------------------------------------------------------------------------

    def _add_arena(self) -> None:
        width, height = self.arena.size_m
        wall_m = 0.05
        self._add("add_box", "/arena/floor", color=FLOOR, dimensions=(width, height, 0.02),
                  position=(width / 2, height / 2, -0.011), cast_shadow=False, receive_shadow=False)
        for k, (cx, cy, sx, sy) in enumerate([
            (width / 2, -wall_m / 2, width + 2 * wall_m, wall_m),
            (width / 2, height + wall_m / 2, width + 2 * wall_m, wall_m),
            (-wall_m / 2, height / 2, wall_m, height),
            (width + wall_m / 2, height / 2, wall_m, height),
        ]):
            self._add("add_box", f"/arena/walls/{k}", color=WALL, dimensions=(sx, sy, 0.1),
                      position=(cx, cy, 0.05), cast_shadow=False, receive_shadow=False)
        for k, obstacle in enumerate(self.arena.obstacles):
            name = f"/arena/obstacles/{k}"
            if isinstance(obstacle, Circle):
                (x, y), r = obstacle.center_m, obstacle.radius_m
                handle = self._add("add_cylinder", name, radius=r, height=0.1, color=WALL, position=(x, y, 0.05),
                                   cast_shadow=False, receive_shadow=False)
            else:
                vertices, faces = prism(obstacle.polygon_vertices(), 0.1)
                handle = self._add("add_mesh_simple", name, vertices, faces, color=WALL, flat_shading=True,
                                   cast_shadow=False, receive_shadow=False)
            if self.edit is not None:
                self._make_editable(k, handle)

    def _make_editable(self, k: int, handle) -> None:
        # Async callbacks run in order on viser's event loop (threaded ones may not); they only
        # move this node on screen and queue commands.
        at_rest = np.array(handle.position)
        grab = {}

        @handle.on_click
        async def _(event) -> None:
            self.edit("select_obstacle", k)

        @handle.on_drag
        async def _(event) -> None:
            if event.phase == "start":
                grab["xy"] = np.array(event.start_position[:2])
                self.edit("select_obstacle", k)
            offset = snapped(np.array(event.end_position[:2]) - grab["xy"])
            if not self._handles:  # the scene was rebuilt meanwhile
                return
            # Released, the node goes back to rest: the edited arena's scene replaces it, and a
            # refused edit leaves the obstacle where it was.
            handle.position = at_rest + ((0.0, 0.0, 0.0) if event.phase == "end" else (*offset, 0.0))
            if event.phase == "end" and offset.any():
                self.edit("move_obstacle", k, tuple(float(v) for v in offset))

    def _add_robot(self, key: str, color, label: str) -> dict:
        root = f"/robots/{key}"
        robot = {"frame": self._add("add_frame", root, show_axes=False)}
        robot["heading"] = self._add("add_frame", f"{root}/heading", show_axes=False)
        robot["body"] = self._add("add_cylinder", f"{root}/heading/body", radius=_ROBOT_RADIUS_M, height=_BODY_HEIGHT_M,
                                  color=color, position=(0.0, 0.0, _BODY_HEIGHT_M / 2),
                                  cast_shadow=False, receive_shadow=False)
        nose = np.array([[0.03, -0.045, 0.0], [0.095, 0.0, 0.0], [0.03, 0.045, 0.0]])
        self._add("add_mesh_simple", f"{root}/heading/nose", nose, np.array([[0, 1, 2]]), color=NOSE,
                  position=(0.0, 0.0, _BODY_HEIGHT_M + 0.002), side="double", cast_shadow=False, receive_shadow=False)
        robot["teleop"] = self._add("add_line_segments", f"{root}/teleop", ring(0.17, z_m=_MARK_Z_M), TELEOP,
                                    thickness=0.035, visible=False)
        robot["label"] = self._add("add_label", f"{root}/label", label, position=(0.0, -0.14, 0.2),
                                   anchor="top-center", font_screen_scale=0.8)
        return robot

    def _add_robots(self) -> None:
        self._pursuers = []
        for i in range(self.n):
            robot = self._add_robot(str(i), PURSUER, f"P{i}")
            robot["sensing"] = self._add("add_line_segments", f"/robots/{i}/sensing", ring(_SENSING_RANGE_M, 96),
                                         SENSING, thickness=0.012)
            robot["wall_heading"] = self._add("add_line_segments", f"/robots/{i}/wall_follow_heading",
                                              ring(0.135, z_m=_MARK_Z_M), WALL_FOLLOW_BY_HEADING, thickness=0.03,
                                              visible=False)
            robot["wall_teammates"] = self._add("add_line_segments", f"/robots/{i}/wall_follow_teammates",
                                                ring(0.135, z_m=_MARK_Z_M), WALL_FOLLOW_BY_TEAMMATES,
                                                thickness=0.03, visible=False)
            self._pursuers.append(robot)
        self._evader = self._add_robot(EVADER, EVADER_COLOR, "evader")
        self._capture_ring = self._add("add_line_segments", "/robots/evader/capture", ring(1.0, 64, _MARK_Z_M / 2),
                                       EVADER_COLOR, thickness=0.008, scale=_WORLD.capture_distance_m)

    def _add_overlays(self) -> None:
        n = self.n
        self._arrows = {
            kind: self._add("add_arrows", f"/forces/{kind}", np.zeros((n, 2, 3)), FORCE_COLORS[kind],
                            shaft_radius=0.012, head_radius=0.035, head_length=0.07)
            for kind in FORCES
        }
        agents = n + 1
        colors = np.array([TRAIL_PURSUER] * n + [TRAIL_EVADER], dtype=np.uint8)
        segment_colors = np.broadcast_to(colors[None, :, None, :], (TRAIL_POINTS - 1, agents, 2, 3))
        self._trails = self._add("add_line_segments", "/trails", np.zeros(((TRAIL_POINTS - 1) * agents, 2, 3)),
                                 np.ascontiguousarray(segment_colors.reshape(-1, 2, 3)), thickness=0.015)
        # Room for a cross on every pursuer; the crosses not in use wait under the floor.
        cross = 0.16
        self._virtual_shape = np.array([[[-cross, -cross, 0], [cross, cross, 0]],
                                        [[-cross, cross, 0], [cross, -cross, 0]]])
        self._virtual = self._add("add_line_segments", "/virtual_obstacles", np.zeros((2 * n, 2, 3)), WALL,
                                  thickness=0.025)
        self._target = self._add("add_line_segments", "/teleop/target",
                                 np.concatenate([ring(0.06, 24, _MARK_Z_M), self._virtual_shape * 0.5]), TELEOP,
                                 thickness=0.02, visible=False)

    # -- updating --------------------------------------------------------------------------

    def set_visible(self, layer: str, visible: bool) -> None:
        if layer not in LAYERS:
            raise ValueError(f"unknown layer {layer!r}; choose one of {LAYERS}")
        self.shown[layer] = bool(visible)
        self._apply_visibility()

    def _apply_visibility(self) -> None:
        shown = self.shown
        with self.server.atomic():
            for kind in FORCES:
                self._arrows[kind].visible = shown[kind]
            self._trails.visible = shown["trails"]
            for robot in self._pursuers:
                robot["sensing"].visible = shown["sensing"]
            for robot in self._pursuers + [self._evader]:
                robot["label"].visible = shown["labels"]

    def _set(self, key, handle, attribute: str, value) -> None:
        """Assign only what changed: labels and marks change far less often than positions."""
        if self._last.get(key) != value:
            self._last[key] = value
            setattr(handle, attribute, value)

    def draw(self, frame: Frame) -> None:
        s = frame.snapshot
        if (s.arena is not self.arena and s.arena != self.arena) or len(s.pursuer_positions) != self.n:
            raise ValueError("this SceneView was built for another arena or team size; make a new one")
        positions, n = s.pursuer_positions, self.n
        agents = np.vstack([positions, s.evader_position[None]])
        reach_m = _STEP_REACH_M * (s.step - self._last_step) + 0.01
        if s.step < self._last_step or not self._trail or np.abs(agents - self._trail[-1]).max() > reach_m:
            self._trail.clear()
            self._trail.extend([agents] * TRAIL_POINTS)
        elif s.step != self._last_step:
            self._trail.append(agents)
        self._last_step = s.step
        wxyz = heading_wxyz(np.vstack([s.pursuer_headings, s.evader_heading[None]]))
        with self.server.atomic():
            for k, robot in enumerate(self._pursuers + [self._evader]):
                robot["frame"].position = np.append(agents[k], 0.0)
                robot["heading"].wxyz = wxyz[k]
            active = ~s.captured
            for kind in FORCES:
                if self.shown[kind]:
                    self._arrows[kind].points = force_arrows(positions, getattr(s, kind), _ARROW_Z_M[kind],
                                                             active, self.arena.size_m)
            if self.shown["trails"]:
                trail = np.concatenate([np.asarray(self._trail), np.zeros((TRAIL_POINTS, n + 1, 1))], axis=2)
                self._trails.points = np.stack([trail[:-1], trail[1:]], axis=2).reshape(-1, 2, 3)
            self._draw_marks(frame)

    def _draw_marks(self, frame: Frame) -> None:
        s, n = frame.snapshot, self.n
        teleop = frame.teleop_agent
        for i, robot in enumerate(self._pursuers):
            captured = bool(s.captured[i])
            follows = bool(s.wall_following[i]) and not captured
            by_teammates = follows and bool(s.wall_follow_by_teammates[i])
            self._set(("color", i), robot["body"], "color", CAPTURED if captured else PURSUER)
            self._set(("wall_heading", i), robot["wall_heading"], "visible", follows and not by_teammates)
            self._set(("wall_teammates", i), robot["wall_teammates"], "visible", by_teammates)
            self._set(("teleop", i), robot["teleop"], "visible", teleop == i)
            if self.shown["labels"]:
                self._set(("label", i), robot["label"], "text", pursuer_label(i, s, teleop == i))
        self._set(("teleop", EVADER), self._evader["teleop"], "visible", teleop == EVADER)
        if self.shown["labels"]:
            self._set(("label", EVADER), self._evader["label"], "text", evader_label(s, teleop == EVADER))
        self._set("capture", self._capture_ring, "scale", float(s.capture_distance_m))
        virtual = s.virtual_obstacles
        if self._last.get("virtual") != virtual.tobytes():
            self._last["virtual"] = virtual.tobytes()
            centres = np.zeros((n, 3))
            centres[:, 2] = _HIDDEN_Z_M
            centres[: len(virtual), :2] = virtual
            centres[: len(virtual), 2] = _MARK_Z_M + 0.01
            self._virtual.points = (centres[:, None, None, :] + self._virtual_shape[None]).reshape(-1, 2, 3)
        target = frame.teleop_target if teleop is not None else None
        self._set("target_visible", self._target, "visible", target is not None)
        if target is not None:
            self._set("target", self._target, "position", (float(target[0]), float(target[1]), 0.0))

    def remove(self) -> None:
        with self.server.atomic():
            for handle in reversed(self._handles):
                handle.remove()
        self._handles.clear()
