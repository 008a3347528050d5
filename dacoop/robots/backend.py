"""Real robots behind the physics interface: `PursuitEnv(backend=RobotBackend(...))`.

The environment drives its backend with `step(velocities, dt_s)` and reads `positions`,
as it does with the pymunk `dacoop.sim.physics.Physics`; this backend turns each robot's
velocity into a heading reference and a speed on the serial link, waits for the next tick
of its clock (the real-time one, or `dacoop.robots.clock.VirtualClock`), and returns the
robots' tracked positions. So the environment,
observations, controllers and capture rules are the ones of the simulation (style.md,
point 9). Geometry queries (`nearest_obstacles`) go to a pymunk Physics of the same arena,
which also moves a simulated evader when the lab has no evader robot. Contacts come from
the tracked positions: a centre within the robot radius (plus a margin) of an obstacle or
closer than two radii to a teammate.

Perception: a `CameraFeed` thread per camera reads frames, detects tags and turns them
into pose estimates (`dacoop.robots.tracking`); each tick the backend fuses what arrived
in a `Tracker`. A camera that stops or fails to open is retried, never waited for.

Safety rules, applied to every command (`hold_reason`): a robot whose tag has not been seen
for `tag_lost_s` is sent Stop each tick until it is seen again; one whose tracked centre
leaves the safe area (the arena shrunk by `safe_margin_m`) is stopped and held until
released (teleop may still drive it back); while the e-stop is latched every robot gets
EStop each tick. Speeds are capped at `max_speed_mps`. The robot's own 300 ms watchdog
covers a host that dies.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Protocol, Sequence

import numpy as np

from dacoop.robots.camera import CameraError, FrameSource
from dacoop.robots.clock import REAL_CLOCK, Clock
from dacoop.robots.tags import TagDetector
from dacoop.robots.tracking import (
    CameraModel,
    CameraPose,
    PoseEstimate,
    ReferenceTag,
    RobotTag,
    Track,
    Tracker,
    TrackingError,
    robot_poses,
    solve_camera_pose,
)
from dacoop.sim.arena import Arena
from dacoop.sim.physics import Contacts, Physics

TAG_LOST = "tag lost"
OUTSIDE = "outside the safe area"
ESTOP = "e-stop"
MAX_CATCH_UP_TICKS = 8
"""Ticks late after a stall run at once, so the rate holds; a loop further behind than this
(about 0.5 s at 15 Hz) gives up catching up and restarts its clock."""
_MAX_PENDING = 64
_STATS_WINDOW = 2000


@dataclass(frozen=True)
class SafetyLimits:
    """The limits the backend enforces on every command (lab file, key "safety")."""

    tag_lost_s: float = 0.5
    safe_margin_m: float = 0.05
    max_speed_mps: float = 0.4
    contact_margin_m: float = 0.0


def inside_safe_area(points: np.ndarray, size_m: tuple[float, float], margin_m: float) -> np.ndarray:
    """(M,) bool: which centres (M, 2) lie in the arena rectangle shrunk by margin_m."""
    width, height = size_m
    x, y = points[:, 0], points[:, 1]
    return (x >= margin_m) & (x <= width - margin_m) & (y >= margin_m) & (y <= height - margin_m)


def turn_aware_speed(speed_mps: float, heading_rad: float, facing_rad: float) -> float:
    """The speed to command a robot facing facing_rad that is to head heading_rad: the share of
    speed_mps along the new heading, none while it still faces more than 90 degrees away.

    The simulator's robots face a new heading at once; a robot's heading PID turns at a bounded
    rate and drives on along its old heading meanwhile, off the way the controller (and the
    shield's look-ahead) took. With this speed it turns (nearly) in place first.
    """
    return speed_mps * max(0.0, math.cos(heading_rad - facing_rad))


def hold_reason(estopped: bool, unseen_s: float, left_area: bool, manual: bool, limits: SafetyLimits) -> str | None:
    """Why a robot must not move now (None: it may): e-stop, then a lost tag, then the safe area.

    unseen_s: time since its tag was last seen (inf if never). A robot held for leaving the
    safe area may still be driven by teleop (manual), so the operator can bring it back.
    """
    if estopped:
        return ESTOP
    if not unseen_s <= limits.tag_lost_s:
        return TAG_LOST
    if left_area and not manual:
        return OUTSIDE
    return None


class RobotCommands(Protocol):
    """What the backend needs of the serial link (a `LinkGroup`)."""

    def send_heading(self, robot_id: int, heading_rad: float, speed_mps: float) -> bool: ...
    def stop(self, robot_id: int) -> bool: ...
    def estop(self, robot_id: int | None = None) -> bool: ...
    def clear_estop(self, robot_id: int) -> bool: ...
    def close(self) -> None: ...


class EstimateSource(Protocol):
    """What the backend needs of a camera feed."""

    name: str

    def take(self) -> list[PoseEstimate]: ...
    def check(self) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class FeedStatus:
    name: str
    state: str
    """"starting", "running", "waiting for reference tags", "stopped: <why>" or "finished"."""
    frames: int
    restarts: int
    detect_ms: tuple[float, ...]
    """Detection plus pose time of recent frames, milliseconds."""


class CameraFeed:
    """One camera in its own thread: frames -> tag detections -> pose estimates.

    open_source() makes the FrameSource (again after a CameraError, every retry_interval_s).
    The camera's pose is solved from the reference tags in its first frame that shows at
    least two of them, then kept (cameras are fixed). An unexpected exception in the thread
    is kept and raised by check(), so the control loop fails loudly (and stops the robots).
    """

    def __init__(self, name: str, open_source: Callable[[], FrameSource], model: CameraModel,
                 robots: Sequence[RobotTag], reference_tags: Sequence[ReferenceTag], retry_interval_s: float = 1.0):
        self.name = name
        self.model = model
        self._open, self._robots, self._references = open_source, tuple(robots), tuple(reference_tags)
        self._retry_s = retry_interval_s
        self._lock = threading.Lock()
        self._pending: deque[PoseEstimate] = deque(maxlen=_MAX_PENDING)
        self._detect_s: deque[float] = deque(maxlen=_STATS_WINDOW)
        self._frames = self._restarts = 0
        self._state = "starting"
        self._error: BaseException | None = None
        self.pose: CameraPose | None = None
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-feed {name}", daemon=True)

    def start(self) -> CameraFeed:
        self._thread.start()
        return self

    def take(self) -> list[PoseEstimate]:
        """The estimates that arrived since the last call, oldest first."""
        with self._lock:
            out = list(self._pending)
            self._pending.clear()
        return out

    def check(self) -> None:
        """Raise the exception that ended the feed's thread, if one did."""
        if self._error is not None:
            raise RuntimeError(f"camera {self.name}: {type(self._error).__name__}: {self._error}") from self._error

    def status(self) -> FeedStatus:
        with self._lock:
            return FeedStatus(self.name, self._state, self._frames, self._restarts,
                              tuple(1000.0 * s for s in self._detect_s))

    def close(self) -> None:
        self._closing.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _set_state(self, state: str) -> None:
        with self._lock:
            self._state = state

    def _run(self) -> None:
        detector = TagDetector()  # one per thread: the OpenCV detector is not shared
        source: FrameSource | None = None
        try:
            while not self._closing.is_set():
                if source is None:
                    try:
                        source = self._open()
                    except (CameraError, OSError) as error:
                        self._set_state(f"stopped: {error}")
                        self._closing.wait(self._retry_s)
                        continue
                try:
                    frame = source.read()
                except CameraError as error:
                    self._set_state(f"stopped: {error}")
                    source.close()
                    source = None
                    with self._lock:
                        self._restarts += 1
                    self._closing.wait(self._retry_s)
                    continue
                if frame is None:
                    self._set_state("finished")
                    return
                self._process(detector, frame.image, frame.capture_time_s)
        except BaseException as error:  # reported by check() in the control loop
            self._error = error
            self._set_state(f"failed: {error}")
        finally:
            if source is not None:
                source.close()

    def _process(self, detector: TagDetector, image: np.ndarray, capture_time_s: float) -> None:
        if image.shape != (self.model.height, self.model.width):
            raise CameraError(f"frames are {image.shape[1]}x{image.shape[0]}, the intrinsics are for "
                              f"{self.model.width}x{self.model.height}")
        start = time.perf_counter()
        detections = detector.detect(image)
        if self.pose is None:
            try:
                self.pose = solve_camera_pose(detections, self._references, self.model)
            except TrackingError:
                self._set_state("waiting for reference tags")
                return
        estimates = robot_poses(detections, self.pose, self.model, self._robots, capture_time_s, self.name)
        elapsed = time.perf_counter() - start
        with self._lock:
            self._pending.extend(estimates.values())
            self._frames += 1
            self._detect_s.append(elapsed)
            self._state = "running"


@dataclass(frozen=True)
class RobotStatus:
    """What the loop shows about one real robot."""

    agent: int | str
    robot_id: int
    unseen_s: float
    """Time since its tag was last seen (inf before the first sighting)."""
    hold: str | None
    """Why it is held still (TAG_LOST, OUTSIDE, ESTOP), None when it may move."""


class RobotBackend:
    """Tracked real robots, and optionally a simulated evader, as an environment backend.

    robots: the real robots' tags in agent order, pursuers first, then the evader robot if
    the evader is real (simulated_evader=False). Their RobotTag.robot_id is the protocol id.
    clock is the real-time clock (REAL_CLOCK); tests and `dacoop.robots.virtual` pass a
    VirtualClock. observer(now, estimates) is called after every fusion. turn_aware: command
    turn_aware_speed from each robot's tracked heading, not the velocity's speed.
    """

    def __init__(self, arena: Arena, robots: Sequence[RobotTag], link: RobotCommands, feeds: Sequence[EstimateSource],
                 *, simulated_evader: bool = True, limits: SafetyLimits = SafetyLimits(),
                 robot_radius_m: float = 0.1, clock: Clock = REAL_CLOCK,
                 observer: Callable[[float, list[PoseEstimate]], None] | None = None, turn_aware: bool = False):
        self.robots = tuple(robots)
        self.n_pursuers = len(self.robots) - (0 if simulated_evader else 1)
        if self.n_pursuers < 1:
            raise ValueError("need at least one pursuer robot")
        self.simulated_evader = simulated_evader
        self.arena, self.link, self.feeds, self.limits = arena, link, tuple(feeds), limits
        self.radius = robot_radius_m
        self.clock, self.observer, self.turn_aware = clock, observer, turn_aware
        self.geometry = Physics(arena, self.n_pursuers, robot_radius_m)
        self.tracker = Tracker(self.robots, lost_after_s=limits.tag_lost_s)
        self.positions = np.zeros((self.n_pursuers + 1, 2))
        self.manual: frozenset[int | str] = frozenset()
        """Agents under teleop in the coming step (set by the loop)."""
        self._lock = threading.Lock()  # guards the e-stop and area latches and the stop times (operator threads)
        self._estopped = False
        self._left_area: set[int] = set()
        self._holds: dict[int, str | None] = {r.robot_id: None for r in self.robots}
        self._stopped_s: dict[int, float] = {}
        """Per robot told to stand still (Stop or EStop since its last heading): when it first was."""
        self._deadline: float | None = None
        self._last_sense_s: float | None = None
        self._fresh_capture_s: float | None = None
        self._last_command_s: float | None = None
        self.ticks = self.late_ticks = 0
        self.max_gap_s = 0.0
        """Longest time between two rounds of commands (a stalled loop shows here, not in the rate)."""
        self.latencies_s: deque[float] = deque(maxlen=_STATS_WINDOW * 10)
        """Per tick that had new estimates: the newest frame's capture to the tick's last command on the wire."""

    # -- the physics interface -------------------------------------------------------------

    def reset(self, pursuers: np.ndarray, evader: np.ndarray) -> None:
        """Start an episode where the robots are: real ones cannot be placed, so the given
        positions must be their tracked ones (`start_positions`); a simulated evader is put
        at `evader`."""
        given = np.vstack([np.asarray(pursuers, dtype=float).reshape(-1, 2),
                           np.asarray(evader, dtype=float).reshape(1, 2)])
        self._sense(np.zeros(2), 0.0)
        for agent, robot in enumerate(self.robots):
            if np.linalg.norm(given[agent] - self.positions[agent]) > 0.05:
                raise ValueError(f"robot {robot.robot_id} is at {self.positions[agent].round(3).tolist()}, not at "
                                 f"{given[agent].round(3).tolist()}: real robots cannot be placed; reset the "
                                 "environment with options=backend.start_options()")
        for agent in range(self.n_pursuers):
            self.geometry.place(agent, self.positions[agent])
        if self.simulated_evader:
            self.geometry.place(self.n_pursuers, given[-1])
            self.positions[-1] = given[-1]
        self._deadline = None

    def place(self, robot: int, position: np.ndarray) -> None:
        """Only a simulated evader can be moved at once; a real robot cannot."""
        if robot == self.n_pursuers and self.simulated_evader:
            self.geometry.place(robot, position)
            self.positions[robot] = position
            return
        raise RuntimeError(f"agent {robot} is a real robot and cannot be placed (use the environment's eval mode)")

    def step(self, velocities: np.ndarray, dt_s: float) -> Contacts:
        """Send each real robot its velocity (safety permitting), wait for the next tick of
        dt_s, then fuse the camera estimates and move a simulated evader."""
        velocities = np.asarray(velocities, dtype=float)
        if self._deadline is None:
            self._deadline = self.clock.now()
        self._command(velocities)
        self._deadline += dt_s
        wait = self._deadline - self.clock.now()
        if wait > 0.0:
            self.clock.sleep(wait)
        else:
            self.late_ticks += 1
            if wait < -MAX_CATCH_UP_TICKS * dt_s:
                self._deadline = self.clock.now()
        self.ticks += 1
        evader_velocity = velocities[self.n_pursuers] if self.simulated_evader else np.zeros(2)
        self._sense(evader_velocity, 3.0 * dt_s)
        return self._contacts()

    def nearest_obstacles(self, points: np.ndarray, signed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        return self.geometry.nearest_obstacles(points, signed)

    # -- robots ----------------------------------------------------------------------------

    def start_positions(self, timeout_s: float, cancel: Callable[[], bool] = lambda: False,
                        poll_s: float = 0.05) -> np.ndarray | None:
        """Wait until every real robot is tracked and every port open; the robots' positions
        (agent order), or None if cancel() turned true meanwhile. RuntimeError naming the
        unseen robots and closed ports after timeout_s."""
        deadline = self.clock.now() + timeout_s
        while not cancel():
            self._sense(np.zeros(2), 0.0)
            now = self.clock.now()
            missing = [r.robot_id for r in self.robots if not self._unseen_s(r.robot_id, now) <= self.limits.tag_lost_s]
            states = self.link.states() if hasattr(self.link, "states") else {}
            closed = sorted(port for port, state in states.items() if state.value != "connected")
            if not missing and not closed:
                return self.positions[: len(self.robots)].copy()
            if now > deadline:
                cameras = "; ".join(f"{f.name}: {f.status().state}" for f in self.feeds if hasattr(f, "status"))
                problems = ([f"robots {missing} not seen (cameras: {cameras or 'none'})"] if missing else []) + (
                    [f"ports {closed} not open"] if closed else [])
                raise RuntimeError(f"not ready within {timeout_s:g} s: {'; '.join(problems)}")
            self.clock.sleep(poll_s)
        return None

    def start_options(self, evader_start: Sequence[float] | None = None, timeout_s: float = 10.0,
                      cancel: Callable[[], bool] = lambda: False) -> dict | None:
        """PursuitEnv.reset options that start where the robots are (evader_start: the simulated
        evader's, None for the spawn rule); None if cancelled while waiting for the robots."""
        tracked = self.start_positions(timeout_s, cancel)
        if tracked is None:
            return None
        options = {"pursuers": tracked[: self.n_pursuers]}
        if not self.simulated_evader:
            options["evader"] = tracked[self.n_pursuers]
        elif evader_start is not None:
            options["evader"] = np.asarray(evader_start, dtype=float)
        return options

    def estop(self) -> None:
        """Latch the e-stop and send EStop to every robot now (any thread)."""
        with self._lock:
            self._estopped = True
            now = self.clock.now()
            for robot in self.robots:
                self._stopped_s.setdefault(robot.robot_id, now)
        self.link.estop()

    def release(self) -> None:
        """Clear the e-stop and the safe-area holds (any thread); robots move again next tick."""
        with self._lock:
            was_estopped, self._estopped = self._estopped, False
            self._left_area.clear()
        if was_estopped:
            for robot in self.robots:
                self.link.clear_estop(robot.robot_id)

    @property
    def estopped(self) -> bool:
        with self._lock:
            return self._estopped

    def statuses(self) -> list[RobotStatus]:
        now = self.clock.now()
        agents = list(range(self.n_pursuers)) + ([] if self.simulated_evader else ["evader"])
        return [RobotStatus(agent, r.robot_id, self._unseen_s(r.robot_id, now), self._holds[r.robot_id])
                for agent, r in zip(agents, self.robots)]

    def stop_all(self) -> None:
        """Send Stop to every real robot (twice: one lost frame must not leave one moving)."""
        for _ in range(2):
            for robot in self.robots:
                self.link.stop(robot.robot_id)

    def close(self) -> None:
        """Close the feeds and the link; closing the link sends Stop to every robot once more."""
        try:
            for feed in self.feeds:
                feed.close()
        finally:
            self.link.close()

    # -- internals -------------------------------------------------------------------------

    def _unseen_s(self, robot_id: int, now: float) -> float:
        track = self.tracker.tracks.get(robot_id)
        return math.inf if track is None else now - track.last_seen_s

    def _command(self, velocities: np.ndarray) -> None:
        for feed in self.feeds:
            feed.check()
        now = self.clock.now()
        with self._lock:
            estopped, left = self._estopped, set(self._left_area)
        agents = list(range(self.n_pursuers)) + ([] if self.simulated_evader else [self.n_pursuers])
        for agent, robot in zip(agents, self.robots):
            rid = robot.robot_id
            manual = (agent if agent < self.n_pursuers else "evader") in self.manual
            hold = hold_reason(estopped, self._unseen_s(rid, now), rid in left, manual, self.limits)
            self._holds[rid] = hold
            vx, vy = velocities[agent]
            speed = min(math.hypot(vx, vy), self.limits.max_speed_mps)
            still = hold is not None or speed <= 1e-9
            if hold == ESTOP:
                self.link.estop(rid)
            elif still:
                self.link.stop(rid)
            else:
                heading = math.atan2(vy, vx)
                if self.turn_aware:  # held robots are not, so seen ones: tracked
                    speed = turn_aware_speed(speed, heading, self.tracked_pose(self.tracker.tracks[rid], now)[2])
                self.link.send_heading(rid, heading, speed)
            with self._lock:
                if still:
                    self._stopped_s.setdefault(rid, now)
                else:
                    self._stopped_s.pop(rid, None)
        sent_s = self.clock.now()
        if self._fresh_capture_s is not None:
            self.latencies_s.append(sent_s - self._fresh_capture_s)
        if self._last_command_s is not None:
            self.max_gap_s = max(self.max_gap_s, sent_s - self._last_command_s)
        self._last_command_s = sent_s

    def _sense(self, evader_velocity: np.ndarray, max_elapsed_s: float) -> None:
        now = self.clock.now()
        estimates = [e for feed in self.feeds for e in feed.take()]
        self._fresh_capture_s = max((e.capture_time_s for e in estimates), default=None)
        tracks = self.tracker.update(estimates, now)
        positions = self.positions.copy()
        fresh = []
        for agent, robot in enumerate(self.robots):
            track = tracks.get(robot.robot_id)
            if track is None:
                continue
            positions[agent] = self.tracked_pose(track, now)[:2]
            if now - track.last_seen_s <= self.limits.tag_lost_s:
                fresh.append(agent)
        outside = ~inside_safe_area(positions, self.arena.size_m, self.limits.safe_margin_m)
        with self._lock:
            self._left_area.update(self.robots[a].robot_id for a in fresh if outside[a])
        if self.simulated_evader and self._last_sense_s is not None and max_elapsed_s > 0.0:
            n = self.n_pursuers
            velocities = np.zeros((n + 1, 2))
            velocities[n] = 0.0 if self.estopped else evader_velocity
            self.geometry.step(velocities, min(now - self._last_sense_s, max_elapsed_s))
            positions[n] = self.geometry.positions[n]
        self._last_sense_s = now
        self.positions = positions
        if self.observer is not None:
            self.observer(now, estimates)

    def tracked_pose(self, track: Track, now: float) -> tuple[float, float, float]:
        """Where the loop takes a tracked robot to be at now: its track extrapolated to now, but
        no further than when the robot was told to stand still (it halts then, while the
        track's velocity, a running mean, would carry it on for a few frames), nor than
        tag_lost_s past its last sighting (a lost robot has been stopped by then)."""
        until = min(now, track.last_seen_s + self.limits.tag_lost_s)
        with self._lock:
            stopped_s = self._stopped_s.get(track.robot_id)
        if stopped_s is not None:
            until = min(until, max(track.last_seen_s, stopped_s))
        return track.pose_at(until)

    def _contacts(self) -> Contacts:
        n = self.n_pursuers
        pursuers = self.positions[:n]
        _, distance = self.nearest_obstacles(pursuers)
        touching = self.radius + self.limits.contact_margin_m
        diff = pursuers[:, None, :] - pursuers[None, :, :]
        pair = np.sqrt((diff**2).sum(axis=2)) + np.where(np.eye(n, dtype=bool), np.inf, 0.0)
        return Contacts(distance <= touching, (pair <= 2.0 * touching).any(axis=1))


def link_ports(robots: Iterable[tuple[str, int]]) -> dict[str, list[int]]:
    """LinkGroup's ports mapping from (port, robot id) pairs: robots on one port share it."""
    ports: dict[str, list[int]] = {}
    for port, robot_id in robots:
        ports.setdefault(port, []).append(robot_id)
    return ports


def link_counters(link, robot_ids: Iterable[int]) -> Mapping[str, int]:
    """Frames sent and received, bad frames, reconnects and failed sends summed over the
    ports of a LinkGroup."""
    links = {id(link.link(r)): link.link(r) for r in robot_ids}
    totals = dict(frames_sent=0, frames_received=0, bad_frames=0, reconnects=0, send_failures=0)
    for one in links.values():
        c = one.counters()
        for key in totals:
            totals[key] += getattr(c, key)
    return totals
