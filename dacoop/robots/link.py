"""The host end of the serial link: commands out, telemetry in, surviving a port that vanishes.

A `RobotLink` owns one port (a USB serial adapter, a radio bridge carrying several robot
ids, or any pyserial URL such as loop:// or socket://). A reader thread decodes the
robots' Telemetry and keeps the latest per robot with its receive time. When the port
vanishes the link reports LinkState.DISCONNECTED and reopens the same path every
retry_interval_s until it is back; send calls never raise for a port problem, they return
False. `LinkGroup` puts several links (one port per robot) behind the same calls.

    >>> with RobotLink("/dev/ttyUSB0", robot_ids=[1, 2]) as link:   # doctest: +SKIP
    ...     link.send_heading(1, heading_rad=1.57, speed_mps=0.3)
    ...     report = link.telemetry(1)   # TelemetryReport or None
    ...     link.estop()                 # every robot on this port
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass, replace
from typing import Iterable, Mapping

from dacoop.robots.protocol import (
    BROADCAST_ID,
    SEQ_MODULUS,
    ClearEStop,
    DecoderStats,
    EStop,
    FrameDecoder,
    HeadingCommand,
    Heartbeat,
    Message,
    Stop,
    Telemetry,
    check_int,
    encode,
)

try:
    import serial
except ImportError as error:  # pragma: no cover - pyserial is a declared dependency
    raise ImportError("dacoop.robots.link needs pyserial: pip install pyserial") from error

READ_TIMEOUT_S = 0.05
"""How long the reader blocks for input; bounds how quickly close() returns."""
WRITE_TIMEOUT_S = 0.2


def _check_robot_id(robot_id: int) -> int:
    return check_int("robot_id", robot_id, 0, BROADCAST_ID - 1)


class LinkState(str, enum.Enum):
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    """The port is gone; the link retries opening it."""
    CLOSED = "closed"


@dataclass(frozen=True)
class TelemetryReport:
    """The latest Telemetry of one robot and when it arrived (time.monotonic() seconds)."""

    robot_id: int
    seq: int
    telemetry: Telemetry
    received_s: float


@dataclass(frozen=True)
class LinkCounters:
    frames_sent: int
    frames_received: int
    """Valid frames of any type (a half-duplex radio may echo the host's own)."""
    bad_frames: int
    reconnects: int
    """Times the port was reopened after it vanished."""
    send_failures: int
    """Send calls that returned False (no port, or the write failed)."""
    decoder: DecoderStats
    """The bad frames by kind."""


class RobotLink:
    """Host side of one serial port; every method is thread-safe.

    robot_ids are the robots close() stops; any robot commanded or heard is added to them.
    A URL pyserial cannot parse raises ValueError here; a port that cannot be opened yet
    (unplugged) only leaves the link DISCONNECTED, retrying.
    """

    def __init__(
        self,
        port: str,
        robot_ids: Iterable[int] = (),
        *,
        baudrate: int = 115200,
        retry_interval_s: float = 0.5,
    ) -> None:
        self.port = port
        self._baudrate = baudrate
        self._retry_interval_s = retry_interval_s
        self._lock = threading.Lock()  # guards the state, counters and reports
        self._write_lock = threading.Lock()  # guards the port, its writing and the sequence
        self._serial: serial.SerialBase | None = None
        self._broken = False
        self._state = LinkState.DISCONNECTED
        self._opened_once = False
        self._known = {_check_robot_id(r) for r in robot_ids}
        self._reports: dict[int, TelemetryReport] = {}
        self._seq = 0
        self._sent = self._failures = self._reconnects = 0
        self._decoder = FrameDecoder()
        self._connected = threading.Event()
        self._closing = threading.Event()
        self._open(raise_bad_url=True)
        self._reader = threading.Thread(target=self._run, name=f"robot-link {port}", daemon=True)
        self._reader.start()

    # --- commands ------------------------------------------------------------------------------

    def send_heading(self, robot_id: int, heading_rad: float, speed_mps: float) -> bool:
        """Command a heading (rad, world frame) and speed (m/s, >= 0). False if not sent."""
        return self._send(HeadingCommand(heading_rad, speed_mps), robot_id)

    def stop(self, robot_id: int) -> bool:
        """Stop one robot; it holds until a newer heading command."""
        return self._send(Stop(), robot_id)

    def estop(self, robot_id: int | None = None) -> bool:
        """Emergency-stop one robot, or (None) every robot on this port; latched."""
        return self._send(EStop(), BROADCAST_ID if robot_id is None else robot_id)

    def clear_estop(self, robot_id: int) -> bool:
        return self._send(ClearEStop(), robot_id)

    def heartbeat(self, robot_id: int | None = None) -> bool:
        """Ask one robot, or every robot, for Telemetry now. It does not keep a robot moving."""
        return self._send(Heartbeat(), BROADCAST_ID if robot_id is None else robot_id)

    # --- what the link knows -------------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        with self._lock:
            return self._state

    @property
    def robot_ids(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._known)

    def telemetry(self, robot_id: int) -> TelemetryReport | None:
        """The latest Telemetry from robot_id, None if none has arrived."""
        with self._lock:
            return self._reports.get(robot_id)

    def reports(self) -> dict[int, TelemetryReport]:
        """The latest Telemetry of every robot heard, by id."""
        with self._lock:
            return dict(self._reports)

    def counters(self) -> LinkCounters:
        with self._lock:
            stats = replace(self._decoder.stats)
            return LinkCounters(
                frames_sent=self._sent,
                frames_received=stats.frames_ok,
                bad_frames=stats.bad_frames,
                reconnects=self._reconnects,
                send_failures=self._failures,
                decoder=stats,
            )

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until the port is open (True) or timeout_s passes (False)."""
        return self._connected.wait(timeout_s)

    # --- lifecycle -----------------------------------------------------------------------------

    def close(self) -> None:
        """Send Stop to every known robot, then close the port. Idempotent."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._reader.join()
        for robot_id in sorted(self.robot_ids):
            self.stop(robot_id)
        with self._write_lock:
            if self._serial is not None:
                try:
                    self._serial.flush()  # the stops must leave before the port shuts
                except OSError:
                    pass
                self._serial.close()
                self._serial = None
        with self._lock:
            self._state = LinkState.CLOSED
        self._connected.clear()

    def __enter__(self) -> RobotLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals -----------------------------------------------------------------------------

    def _send(self, msg: Message, robot_id: int) -> bool:
        if robot_id != BROADCAST_ID:
            robot_id = _check_robot_id(robot_id)
            with self._lock:
                self._known.add(robot_id)
        sent = False
        # Numbering and writing under one lock, so frames leave in sequence order.
        with self._write_lock:
            self._seq = (self._seq + 1) % SEQ_MODULUS
            data = encode(msg, robot_id, self._seq)  # bad fields raise ValueError here
            if self._serial is not None and not self._broken:
                try:
                    self._serial.write(data)
                    sent = True
                except serial.SerialTimeoutException:
                    pass  # the far end is not reading; the port itself is fine
                except OSError:  # SerialException included: the port vanished
                    self._broken = True
        with self._lock:
            if sent:
                self._sent += 1
            else:
                self._failures += 1
            if self._broken and self._state == LinkState.CONNECTED:
                self._state = LinkState.DISCONNECTED
                self._connected.clear()
        return sent

    def _open(self, raise_bad_url: bool = False) -> bool:
        try:
            port = serial.serial_for_url(
                self.port, baudrate=self._baudrate,
                timeout=READ_TIMEOUT_S, write_timeout=WRITE_TIMEOUT_S,
            )
        except OSError:  # SerialException included: not there (yet)
            return False
        except ValueError:
            if raise_bad_url:
                raise
            return False
        with self._write_lock:
            self._serial = port
            self._broken = False
        with self._lock:
            self._decoder.reset()  # a partial frame from the old port must not join the new
            if self._opened_once:
                self._reconnects += 1
            self._opened_once = True
            self._state = LinkState.CONNECTED
        self._connected.set()
        return True

    def _discard_port(self) -> None:
        with self._write_lock:
            port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except OSError:
                pass
        with self._lock:
            if self._state == LinkState.CONNECTED:
                self._state = LinkState.DISCONNECTED
        self._connected.clear()

    def _run(self) -> None:
        while not self._closing.is_set():
            port = self._serial
            if port is None:
                if not self._open():
                    self._closing.wait(self._retry_interval_s)
                continue
            if self._broken:
                self._discard_port()
                continue
            try:
                data = port.read(max(1, port.in_waiting))
            except OSError:  # SerialException included
                self._discard_port()
                continue
            if data:
                self._receive(data)

    def _receive(self, data: bytes) -> None:
        now = time.monotonic()
        with self._lock:
            for frame in self._decoder.feed(data):
                if isinstance(frame.msg, Telemetry):
                    report = TelemetryReport(frame.robot_id, frame.seq, frame.msg, now)
                    self._reports[frame.robot_id] = report
                    self._known.add(frame.robot_id)


class LinkGroup:
    """Several RobotLinks (say one port per robot) behind one set of calls, routed by robot id."""

    def __init__(self, ports: Mapping[str, Iterable[int]], **link_options: object) -> None:
        """ports maps each port URL or path to the robot ids reached through it."""
        port_of: dict[int, str] = {}
        for port, robot_ids in ports.items():
            for robot_id in robot_ids:
                if robot_id in port_of:
                    raise ValueError(
                        f"robot id {robot_id} is listed on two ports: "
                        f"{port_of[robot_id]} and {port}"
                    )
                port_of[robot_id] = port
        self._links = [
            RobotLink(port, [r for r, p in port_of.items() if p == port], **link_options)
            for port in ports
        ]
        by_port = {link.port: link for link in self._links}
        self._route = {robot_id: by_port[port] for robot_id, port in port_of.items()}

    def link(self, robot_id: int) -> RobotLink:
        """The link that reaches robot_id; ValueError if none does."""
        try:
            return self._route[robot_id]
        except KeyError:
            known = sorted(self._route)
            raise ValueError(f"robot id {robot_id} is on no port; known ids: {known}") from None

    def send_heading(self, robot_id: int, heading_rad: float, speed_mps: float) -> bool:
        return self.link(robot_id).send_heading(robot_id, heading_rad, speed_mps)

    def stop(self, robot_id: int) -> bool:
        return self.link(robot_id).stop(robot_id)

    def estop(self, robot_id: int | None = None) -> bool:
        """Emergency-stop one robot, or (None) every robot on every port; True if all sent."""
        if robot_id is not None:
            return self.link(robot_id).estop(robot_id)
        return all([link.estop() for link in self._links])

    def clear_estop(self, robot_id: int) -> bool:
        return self.link(robot_id).clear_estop(robot_id)

    def heartbeat(self) -> bool:
        return all([link.heartbeat() for link in self._links])

    def telemetry(self, robot_id: int) -> TelemetryReport | None:
        return self.link(robot_id).telemetry(robot_id)

    def reports(self) -> dict[int, TelemetryReport]:
        return {rid: r for link in self._links for rid, r in link.reports().items()}

    def states(self) -> dict[str, LinkState]:
        """Each port's link state."""
        return {link.port: link.state for link in self._links}

    def close(self) -> None:
        for link in self._links:
            link.close()

    def __enter__(self) -> LinkGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
