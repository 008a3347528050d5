"""The physical arena in pymunk: solid walls and obstacles, solid circular robots, contacts.

This is the only module that imports pymunk. It owns bodies, shapes and contact detection;
what the robots want to do (headings, speeds) comes from above as velocities.

Robots are dynamic circles with infinite moment driven at a commanded velocity each step.
Before a step, the part of each robot's velocity that pushes into a surface it touched in
the previous step is removed, so it slides along walls instead of being pushed back and
forth by the solver (engineering notes: without it a robot sinks about 65 mm into a wall).
Pursuers collide with obstacles and with each other; the evader collides with obstacles
only (capture is an exact distance test in the environment, not a contact).

``KinematicPhysics`` moves the robots as the authors' release does, by velocity * dt with
nothing solid, for comparisons (``PursuitEnv(backend=...)``; scripts/release_rules.py).

>>> from dacoop.sim.arena import load_arena
>>> world = Physics(load_arena("training"), n_pursuers=3)
>>> world.reset(np.array([[0.5, 0.5], [0.9, 0.5], [1.3, 0.5]]), np.array([1.8, 4.5]))
>>> contacts = world.step(np.array([[0.0, 0.3], [0.0, 0.3], [0.0, 0.3], [0.4, 0.0]]), 0.1)
>>> world.positions[0].round(3).tolist()
[0.5, 0.53]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pymunk
from pymunk._chipmunk import ffi, lib

from dacoop.sim.arena import Arena

OBSTACLE_CATEGORY = 0b001
PURSUER_CATEGORY = 0b010
EVADER_CATEGORY = 0b100

_OBSTACLE_TYPE, _PURSUER_TYPE, _EVADER_TYPE = 1, 2, 3
_WALL_THICKNESS_M = 1.0
_ALL_CATEGORIES = 0xFFFFFFFF
# cpPointQueryInfo {shape pointer; point (x, y); distance; gradient (x, y)} as float64 slots.
_INFO_FLOATS = ffi.sizeof("cpPointQueryInfo") // 8
_INFO_POINT = ffi.offsetof("cpPointQueryInfo", "point") // 8
_INFO_DISTANCE = ffi.offsetof("cpPointQueryInfo", "distance") // 8
assert ffi.sizeof("cpPointQueryInfo") % 8 == 0 and ffi.offsetof("cpPointQueryInfo", "point") % 8 == 0


class Contacts(NamedTuple):
    """What touched what during one step, per pursuer."""

    obstacle: Sequence[bool]
    """One per pursuer: it touched a wall or an obstacle."""
    teammate: Sequence[bool]
    """One per pursuer: it touched another pursuer."""


def _record_pursuer_obstacle(arbiter: pymunk.Arbiter, space: pymunk.Space, world: Physics) -> None:
    robot = arbiter.shapes[0].robot_index
    world._obstacle_contact[robot] = True
    # The normal points from the first shape (the pursuer) into the obstacle.
    world._contact_normals[robot].append(tuple(arbiter.normal))


def _record_pursuer_pursuer(arbiter: pymunk.Arbiter, space: pymunk.Space, world: Physics) -> None:
    a, b = (s.robot_index for s in arbiter.shapes)
    world._teammate_contact[a] = world._teammate_contact[b] = True
    n = tuple(arbiter.normal)
    world._contact_normals[a].append(n)
    world._contact_normals[b].append((-n[0], -n[1]))


def _record_evader_obstacle(arbiter: pymunk.Arbiter, space: pymunk.Space, world: Physics) -> None:
    world._contact_normals[arbiter.shapes[0].robot_index].append(tuple(arbiter.normal))


class Physics:
    """The pymunk space of one arena with N pursuers (robots 0..N-1) and the evader (robot N)."""

    def __init__(self, arena: Arena, n_pursuers: int, robot_radius_m: float = 0.1, substeps: int = 1):
        self.arena = arena
        self.n_pursuers = n_pursuers
        self.radius = robot_radius_m
        self.substeps = substeps
        self.space = space = pymunk.Space()
        # pymunk's defaults assume pixels; 0.1 of slop would be 10 cm here.
        space.collision_slop = 0.0005
        self._add_static_geometry(arena)
        self.bodies: list[pymunk.Body] = []
        for i in range(n_pursuers + 1):
            body = pymunk.Body(1.0, math.inf)
            shape = pymunk.Circle(body, robot_radius_m)
            shape.robot_index = i
            shape.friction = 0.0
            if i < n_pursuers:
                shape.collision_type = _PURSUER_TYPE
                shape.filter = pymunk.ShapeFilter(categories=PURSUER_CATEGORY, mask=OBSTACLE_CATEGORY | PURSUER_CATEGORY)
            else:
                shape.collision_type = _EVADER_TYPE
                shape.filter = pymunk.ShapeFilter(categories=EVADER_CATEGORY, mask=OBSTACLE_CATEGORY)
            space.add(body, shape)
            self.bodies.append(body)
        space.on_collision(_PURSUER_TYPE, _OBSTACLE_TYPE, pre_solve=_record_pursuer_obstacle, data=self)
        space.on_collision(_PURSUER_TYPE, _PURSUER_TYPE, pre_solve=_record_pursuer_pursuer, data=self)
        space.on_collision(_EVADER_TYPE, _OBSTACLE_TYPE, pre_solve=_record_evader_obstacle, data=self)
        self.positions = np.zeros((n_pursuers + 1, 2))
        self._obstacle_contact = [False] * n_pursuers
        self._teammate_contact = [False] * n_pursuers
        self._contact_normals: list[list[tuple[float, float]]] = [[] for _ in self.bodies]
        self._cbodies = [body._body for body in self.bodies]
        self._query_infos = ffi.new("cpPointQueryInfo[]", n_pursuers + 1)
        self._query_filter = ffi.new("cpShapeFilter *", (0, _ALL_CATEGORIES, OBSTACLE_CATEGORY))[0]

    def _add_static_geometry(self, arena: Arena) -> None:
        body = self.space.static_body
        w, h = arena.size_m
        t = _WALL_THICKNESS_M
        walls = [(-t, -t, w + t, 0.0), (-t, h, w + t, h + t), (-t, 0.0, 0.0, h), (w, 0.0, w + t, h)]
        shapes = [pymunk.Poly.create_box_bb(body, pymunk.BB(*bb)) for bb in walls]
        for obstacle in arena.obstacles:
            if obstacle.type == "circle":
                shapes.append(pymunk.Circle(body, obstacle.radius_m, tuple(obstacle.center_m)))
            else:
                shapes.append(pymunk.Poly(body, obstacle.polygon_vertices()))
        for shape in shapes:
            shape.collision_type = _OBSTACLE_TYPE
            shape.filter = pymunk.ShapeFilter(categories=OBSTACLE_CATEGORY)
            shape.friction = 0.0
        self.space.add(*shapes)

    def reset(self, pursuers: np.ndarray, evader: np.ndarray) -> None:
        """Place the robots, at rest, with no contacts remembered."""
        for i, p in enumerate(pursuers):
            self.place(i, p)
        self.place(self.n_pursuers, evader)
        for normals in self._contact_normals:
            normals.clear()

    def place(self, robot: int, position: np.ndarray) -> None:
        """Move a robot to a position at once (spawn, reset to spawn, tracked pose)."""
        body = self.bodies[robot]
        body.position = (float(position[0]), float(position[1]))
        body.velocity = (0.0, 0.0)
        # Chipmunk keeps the position correction of a body's last contact (its v_bias, which
        # pymunk can neither read nor set) and applies it in the next step: a moved body
        # would jump by up to a centimetre, and an episode would depend on how the one
        # before it ended. A position update over no time (p += (v + v_bias) 0) clears it.
        lib.cpBodyUpdatePosition(body._body, 0.0)
        self.space.reindex_shapes_for_body(body)
        self.positions[robot] = position
        self._contact_normals[robot].clear()

    def step(self, velocities: Sequence, dt_s: float) -> Contacts:
        """Drive every robot at its velocity for dt_s (N+1 (vx, vy) pairs: an array or a list);
        return the contacts seen."""
        self._obstacle_contact = [False] * self.n_pursuers
        self._teammate_contact = [False] * self.n_pursuers
        # Bodies are read and written through chipmunk directly (as in nearest_obstacles): the
        # property wrappers cost more than the physics step itself at this size.
        set_velocity, get_position = lib.cpBodySetVelocity, lib.cpBodyGetPosition
        if isinstance(velocities, np.ndarray):
            velocities = velocities.tolist()
        for body, (vx, vy), normals in zip(self._cbodies, velocities, self._contact_normals):
            if normals:
                for nx, ny in normals:
                    into = vx * nx + vy * ny
                    if into > 0.0:
                        vx -= into * nx
                        vy -= into * ny
                normals.clear()
            set_velocity(body, (vx, vy))
        # cpSpaceStep itself, not Space.step: the wrapper checks the bodies' masses (fixed here)
        # and handles shapes added or removed during the step (none: the callbacks only record),
        # and that costs as much as the step.
        h = dt_s / self.substeps
        for _ in range(self.substeps):
            lib.cpSpaceStep(self.space._space, h)
        positions = [get_position(b) for b in self._cbodies]
        self.positions = np.array([(p.x, p.y) for p in positions])
        return Contacts(self._obstacle_contact, self._teammate_contact)

    def nearest_obstacles(self, points: np.ndarray, signed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Nearest points of the exact wall and obstacle geometry to points (M, 2), and centre
        distances (M,); signed: negative for points inside a wall (which are 1 m thick, outside
        the arena) or an obstacle."""
        # Chipmunk's query called directly: pymunk's wrapper costs 3.5 us a call against 0.9 us,
        # and the environment makes N + 1 of them every step. The results land in one C array
        # of cpPointQueryInfo read back as floats (reading struct fields one by one from Python
        # costs as much as the queries). The points equal
        # space.point_query_nearest(p, inf, ShapeFilter(mask=OBSTACLE_CATEGORY)).point (tested).
        m = len(points)
        if len(self._query_infos) < m:
            self._query_infos = ffi.new("cpPointQueryInfo[]", m)
        query, space, infos, only_obstacles = lib.cpSpacePointQueryNearest, self.space._space, self._query_infos, self._query_filter
        for k, p in enumerate(points.tolist()):
            query(space, p, math.inf, only_obstacles, infos + k)
        table = np.frombuffer(ffi.buffer(infos), dtype=np.float64).reshape(-1, _INFO_FLOATS)[:m]
        # The distance is signed (negative inside a shape); its size is |p - point|.
        distances = table[:, _INFO_DISTANCE].copy()
        return table[:, _INFO_POINT:_INFO_POINT + 2].copy(), distances if signed else np.abs(distances)


class KinematicPhysics(Physics):
    """Robots moved by velocity * dt with nothing solid, as in the authors' release: a robot may
    overlap a wall or another, and no contact is reported, so a collision is the environment's
    distance test alone. Only the walls' shapes are used, for the obstacle queries (the robots'
    bodies stay where they were placed)."""

    def step(self, velocities: Sequence, dt_s: float) -> Contacts:
        self.positions = self.positions + np.asarray(velocities, dtype=float) * dt_s
        return Contacts([False] * self.n_pursuers, [False] * self.n_pursuers)
