"""The robot side of the serial protocol, in Python: the reference firmware behaviour.

`FakeRobot` is what a robot's firmware must do (docs/protocol.md states the same rules):

- decode every byte it hears and keep the frames addressed to its id or to BROADCAST_ID;
- accept a frame only if its sequence number is newer than the last accepted one (wrapping
  u16), except Stop and EStop, which are always obeyed; after WATCHDOG_TIMEOUT_S without an
  accepted frame it forgets the last number, so a restarted host is heard;
- track the latest HeadingCommand with an onboard heading PID on a differential drive;
- latch Stop (until a newer HeadingCommand) and EStop (until ClearEStop);
- stop by itself, state WATCHDOG, when no HeadingCommand has arrived for WATCHDOG_TIMEOUT_S;
- send Telemetry at TELEMETRY_HZ, and one more at once in answer to a Heartbeat.

`FakeRobot.step(dt_s)` advances it by explicit time, for deterministic tests.
`FakeRobotServer` runs one or several FakeRobots in real time on the far end of a
pseudo-terminal, so a host opens `server.path` exactly as it would open /dev/ttyUSB0, and
offers fault hooks (line noise, a vanishing port, a robot that stops responding).

    >>> robot = FakeRobot(robot_id=1)
    >>> _ = robot.receive(encode(HeadingCommand(heading_rad=0.0, speed_mps=0.3), 1, seq=1))
    >>> _ = robot.step(0.1)
    >>> robot.state.name, round(robot.pose.x_m, 3)
    ('MOVING', 0.03)
"""

from __future__ import annotations

import math
import os
import select
import tempfile
import threading
import time
import tty
from dataclasses import dataclass, replace
from typing import Iterable

from dacoop.robots.protocol import (
    BROADCAST_ID,
    TELEMETRY_HZ,
    WATCHDOG_TIMEOUT_S,
    ClearEStop,
    DecoderStats,
    EStop,
    Frame,
    FrameDecoder,
    HeadingCommand,
    Heartbeat,
    Message,
    RobotState,
    Stop,
    Telemetry,
    check_int,
    encode,
    seq_newer,
)
from dacoop.sim.geometry import wrap_angle


def _wrap(angle_rad: float) -> float:
    """wrap_angle of one float without numpy's cost a call: a robot wraps twice every 5 ms substep."""
    return (angle_rad + math.pi) % math.tau - math.pi


@dataclass(frozen=True)
class Pose:
    """Planar pose in the world frame; theta counter-clockwise from +x, in [-pi, pi)."""

    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class DriveParams:
    """The differential drive and its firmware's constants."""

    wheel_base_m: float = 0.16
    """Distance between the wheels' contact points."""
    max_wheel_speed_mps: float = 0.4
    max_turn_rate_radps: float = 4.0
    kp: float = 6.0
    """Heading PID gains: turn rate (rad/s) per rad of heading error, ..."""
    ki: float = 1.0
    kd: float = 0.1
    """... and the derivative gain, applied to the measured turn rate (no kick on a new heading)."""
    integral_limit_rad_s: float = 0.5
    """Bound on the error integral, against wind-up."""
    watchdog_s: float = WATCHDOG_TIMEOUT_S
    telemetry_hz: float = TELEMETRY_HZ
    substep_s: float = 0.005
    """Longest internal integration step, so results barely depend on how step() is called."""


class FakeRobot:
    """One simulated robot: protocol state machine, heading PID and differential drive.

    Not thread-safe; FakeRobotServer serialises access. Time is the robot's own clock,
    advanced only by step()."""

    def __init__(
        self,
        robot_id: int,
        pose: Pose = Pose(0.0, 0.0, 0.0),
        params: DriveParams = DriveParams(),
        battery_v: float = 7.4,
    ) -> None:
        self.robot_id = check_int("robot_id", robot_id, 0, BROADCAST_ID - 1)
        self.params = params
        self.pose = replace(pose, theta_rad=float(wrap_angle(pose.theta_rad)))
        self.battery_v = battery_v
        self.time_s = 0.0
        self.state = RobotState.IDLE
        self.target_heading_rad = self.pose.theta_rad
        self.target_speed_mps = 0.0
        self.speed_mps = 0.0
        self.turn_rate_radps = 0.0
        self._integral = 0.0
        self._decoder = FrameDecoder()
        self._last_seq: int | None = None
        self._last_accept_s = -math.inf
        self._last_command_s = -math.inf
        self._telemetry_seq = 0
        self._next_telemetry_s = 0.0

    @property
    def stats(self) -> DecoderStats:
        """What this robot's decoder has seen of the byte stream."""
        return self._decoder.stats

    @property
    def last_seq(self) -> int:
        return 0 if self._last_seq is None else self._last_seq

    def telemetry(self) -> Telemetry:
        return Telemetry(
            applied_heading_rad=self.target_heading_rad,
            speed_mps=self.speed_mps,
            battery_v=self.battery_v,
            state=self.state,
            last_seq=self.last_seq,
        )

    def receive(self, data: bytes) -> bytes:
        """Consume bytes heard on the line; returns the bytes to send back (Heartbeat answers)."""
        reply = b""
        for frame in self._decoder.feed(data):
            if self._accept(frame) and isinstance(frame.msg, Heartbeat):
                reply += self._telemetry_frame()
        return reply

    def step(self, dt_s: float) -> bytes:
        """Advance the robot by dt_s seconds; returns the Telemetry frames due meanwhile."""
        if dt_s < 0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        out = b""
        n = max(1, math.ceil(dt_s / self.params.substep_s - 1e-9))
        for _ in range(n):
            self._substep(dt_s / n)
            if self.time_s >= self._next_telemetry_s:
                out += self._telemetry_frame()
                period = 1.0 / self.params.telemetry_hz
                # A starved caller gets one frame late, not a burst of catch-up frames.
                self._next_telemetry_s = max(self._next_telemetry_s + period, self.time_s)
        return out

    # --- protocol ------------------------------------------------------------------------------

    def _accept(self, frame: Frame) -> bool:
        """Apply frame if it is for this robot and passes the sequence rule."""
        if frame.robot_id not in (self.robot_id, BROADCAST_ID) or isinstance(frame.msg, Telemetry):
            return False
        fresh = (
            self._last_seq is None
            or seq_newer(frame.seq, self._last_seq)
            or self.time_s - self._last_accept_s >= self.params.watchdog_s
        )
        if not fresh and not isinstance(frame.msg, (Stop, EStop)):
            return False  # a duplicate or a late frame; safety messages are obeyed regardless
        if fresh:
            self._last_seq = frame.seq
            self._last_accept_s = self.time_s
        self._apply(frame.msg)
        return True

    def _apply(self, msg: Message) -> None:
        if isinstance(msg, EStop):
            self._halt(RobotState.ESTOPPED)
        elif self.state == RobotState.ESTOPPED:
            if isinstance(msg, ClearEStop):
                self.state = RobotState.IDLE
        elif isinstance(msg, Stop):
            self._halt(RobotState.STOPPED)
        elif isinstance(msg, HeadingCommand):
            self.target_heading_rad = msg.heading_rad
            self.target_speed_mps = msg.speed_mps
            self._last_command_s = self.time_s
            self.state = RobotState.MOVING

    def _halt(self, state: RobotState) -> None:
        self.state = state
        self.speed_mps = 0.0
        self.turn_rate_radps = 0.0
        self._integral = 0.0

    def _telemetry_frame(self) -> bytes:
        self._telemetry_seq = (self._telemetry_seq + 1) % 65536
        return encode(self.telemetry(), self.robot_id, self._telemetry_seq)

    # --- physics -------------------------------------------------------------------------------

    def _substep(self, h: float) -> None:
        stale = self.time_s - self._last_command_s >= self.params.watchdog_s
        if self.state == RobotState.MOVING and stale:
            self._halt(RobotState.WATCHDOG)
        if self.state == RobotState.MOVING:
            self._control(h)
        theta = self.pose.theta_rad
        mid = theta + 0.5 * self.turn_rate_radps * h
        self.pose = Pose(
            self.pose.x_m + self.speed_mps * math.cos(mid) * h,
            self.pose.y_m + self.speed_mps * math.sin(mid) * h,
            _wrap(theta + self.turn_rate_radps * h),
        )
        self.time_s += h

    def _control(self, h: float) -> None:
        """Heading PID -> turn rate, then the wheel speed cap: turning has priority over speed."""
        p = self.params
        error = _wrap(self.target_heading_rad - self.pose.theta_rad)
        max_turn = min(p.max_turn_rate_radps, 2.0 * p.max_wheel_speed_mps / p.wheel_base_m)
        limit = p.integral_limit_rad_s
        integral = min(max(self._integral + error * h, -limit), limit)
        command = p.kp * error + p.ki * integral - p.kd * self.turn_rate_radps
        if abs(command) <= max_turn or command * error < 0:
            self._integral = integral  # integrate only while unsaturated (anti-wind-up)
        self.turn_rate_radps = min(max(command, -max_turn), max_turn)
        wheel_offset = 0.5 * abs(self.turn_rate_radps) * p.wheel_base_m
        self.speed_mps = min(self.target_speed_mps, p.max_wheel_speed_mps - wheel_offset)


class FakeRobotServer:
    """FakeRobots on the far end of a real pseudo-terminal, run by a thread in real time.

    The host opens `path`, a symlink in a temporary directory that points at the current pty
    slave, the way a udev rule gives a radio a stable name. drop_port() closes the pty and
    removes the link (a USB radio unplugged); restore_port() makes a new pty and points the
    link at it (plugged back in), so a host retrying `path` reconnects. Several robots on one
    server share the line like robots on one radio bridge.
    """

    def __init__(self, robots: Iterable[FakeRobot], *, tick_s: float = 0.005) -> None:
        self._robots = list(robots)
        ids = [r.robot_id for r in self._robots]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"robots must be a non-empty list with distinct ids, got ids {ids}")
        self._tick_s = tick_s
        self._dir = tempfile.mkdtemp(prefix="dacoop-fake-robot-")
        self.path = os.path.join(self._dir, "ttyFAKE0")
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self._responding = True
        self._noise_to_host = b""
        self._running = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-robot-server", daemon=True)
        self.restore_port()

    # --- lifecycle -----------------------------------------------------------------------------

    def start(self) -> FakeRobotServer:
        self._running.set()
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, close the pty and remove the temporary directory."""
        if self._thread.is_alive():
            self._running.clear()
            self._thread.join()
        self.drop_port()
        os.rmdir(self._dir)

    def __enter__(self) -> FakeRobotServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- what others read ----------------------------------------------------------------------

    @property
    def slave_path(self) -> str | None:
        """The current pty slave (/dev/pts/N), None while the port is dropped."""
        with self._lock:
            return None if self._slave is None else os.ttyname(self._slave)

    def poses(self) -> dict[int, Pose]:
        """True pose of every robot, by id."""
        with self._lock:
            return {r.robot_id: r.pose for r in self._robots}

    def states(self) -> dict[int, RobotState]:
        with self._lock:
            return {r.robot_id: r.state for r in self._robots}

    def decoder_stats(self) -> dict[int, DecoderStats]:
        """A copy of what each robot's decoder has seen (bad frames included)."""
        with self._lock:
            return {r.robot_id: replace(r.stats) for r in self._robots}

    # --- fault hooks ---------------------------------------------------------------------------

    def inject_noise(self, data: bytes, toward: str = "host") -> None:
        """Line noise: sent to the host between two frames, or fed to every robot's receiver."""
        if toward not in ("host", "robots"):
            raise ValueError(f"toward must be 'host' or 'robots', got {toward!r}")
        with self._lock:
            if toward == "host":
                self._noise_to_host += bytes(data)
            else:
                for robot in self._robots:
                    robot.receive(bytes(data))

    def set_responding(self, responding: bool) -> None:
        """False: the robots hear nothing and send nothing (a radio gone deaf and mute); they
        keep running, so their watchdog stops them."""
        with self._lock:
            self._responding = responding

    def drop_port(self) -> None:
        """Close the pty and remove the link at `path`, as when a USB radio is unplugged."""
        with self._lock:
            if os.path.lexists(self.path):
                os.remove(self.path)
            for fd in (self._master, self._slave):
                if fd is not None:
                    os.close(fd)
            self._master = self._slave = None

    def restore_port(self) -> None:
        """Open a fresh pty and point `path` at its slave (a no-op while one is open)."""
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line editing: all 256 byte values pass
            os.set_blocking(master, False)
            # The server keeps the slave open, so the master never reads EIO between hosts.
            self._master, self._slave = master, slave
            staging = self.path + ".new"
            os.symlink(os.ttyname(slave), staging)
            os.replace(staging, self.path)

    # --- the thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        last = time.monotonic()
        while self._running.is_set():
            with self._lock:
                master = self._master
            readable = False
            if master is None:
                time.sleep(self._tick_s)
            else:
                try:
                    readable = bool(select.select([master], [], [], self._tick_s)[0])
                except (OSError, ValueError):  # closed by drop_port meanwhile
                    pass
            with self._lock:
                now = time.monotonic()
                out = b"".join(robot.step(now - last) for robot in self._robots)
                last = now
                if self._master is None or self._master != master:
                    continue
                if readable:
                    out += self._read_and_dispatch()
                if self._responding:
                    self._write(self._noise_to_host + out)
                self._noise_to_host = b""

    def _read_and_dispatch(self) -> bytes:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return b""
        if not self._responding:
            return b""
        return b"".join(robot.receive(data) for robot in self._robots)

    def _write(self, data: bytes) -> None:
        # A UART drops what its buffer cannot take; so does this, rather than block the robots.
        try:
            if data:
                os.write(self._master, data)
        except (BlockingIOError, OSError):
            pass
