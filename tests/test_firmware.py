"""The reference firmware (firmware/), compiled with gcc and run as a process on a real
pseudo-terminal, driven by the host's RobotLink as `dacoop robots` drives real robots.

The native build simulates the robot's motion and logs it (firmware/native/main.c), so the
tests check what the wheels did in the firmware's own clock, which a loaded machine does not
disturb, and what the host heard over the line."""

from __future__ import annotations

import itertools
import math
import os
import random
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from test_link import Commander, wait_until

from dacoop.robots import protocol
from dacoop.robots.fake_robot import FakeRobot
from dacoop.robots.link import RobotLink
from dacoop.robots.protocol import (
    TELEMETRY_HZ,
    WATCHDOG_TIMEOUT_S,
    FrameDecoder,
    HeadingCommand,
    Heartbeat,
    RobotState,
    Stop,
    encode,
)

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
ID = 3
LOG_PERIOD_S = 1 / TELEMETRY_HZ
"""The pose log has a line per Telemetry frame."""
STEP_S = 0.005
"""The native build's control step: the firmware checks its watchdog once per step."""
BAD_FRAME_COUNTERS = ("crc_errors", "bad_length", "unknown_type", "bad_version", "bad_value", "oversize")


@pytest.fixture(scope="module")
def program(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed, so the reference firmware cannot be compiled")
    out = tmp_path_factory.mktemp("firmware") / "dacoop_robot_sim"
    command = [gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(out),
               str(FIRMWARE / "native" / "main.c"), str(FIRMWARE / "dacoop_robot.c"), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 0 and not result.stderr, result.stderr
    return out


class NativeRobot:
    """The native firmware as a process on a pty of its own; its event log goes to a file."""

    def __init__(self, program: Path, log_path: Path) -> None:
        self.log_path = log_path
        with open(log_path, "w") as log:
            self.process = subprocess.Popen(
                [str(program), str(ID)], stdout=subprocess.PIPE, stderr=log, text=True
            )
        self.path = self.process.stdout.readline().strip()
        assert self.path.startswith("/dev/"), log_path.read_text()

    def log(self) -> list[tuple[str, dict[str, float]]]:
        """The complete lines of the log so far: (kind, {field: value})."""
        text = self.log_path.read_text()
        events = []
        for line in text[:text.rfind("\n") + 1].splitlines():
            kind, *fields = line.split()
            events.append((kind, {k: float(v) for k, v in (f.split("=") for f in fields)}))
        return events

    def events(self, kind: str) -> list[dict[str, float]]:
        return [fields for k, fields in self.log() if k == kind]

    def write(self, data: bytes) -> None:
        """Bytes onto the line beside the host's: noise, or frames the host would not send."""
        fd = os.open(self.path, os.O_WRONLY | os.O_NOCTTY)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)

    def stop(self) -> dict[str, float]:
        """SIGTERM; the firmware's decoder counts, which it logs as it exits."""
        if self.process.poll() is None:
            self.process.terminate()
        assert self.process.wait(timeout=10) == 0, "the firmware did not exit cleanly"
        self.process.stdout.close()
        (stats,) = self.events("stats")
        return stats


@pytest.fixture
def robot(program, tmp_path):
    robot = NativeRobot(program, tmp_path / "robot.log")
    yield robot
    robot.stop()


@pytest.fixture
def link(robot):
    with RobotLink(robot.path, robot_ids=[ID]) as link:
        yield link


def reported(link: RobotLink) -> protocol.Telemetry | None:
    report = link.telemetry(ID)
    return None if report is None else report.telemetry


def frame_of(payload: bytes) -> bytes:
    """A frame around payload (header and body) with a correct CRC, however wrong the rest."""
    payload += protocol.crc16(payload).to_bytes(2, "little")
    return b"\x00" + protocol.cobs_encode(payload) + b"\x00"


def with_bad_crc(msg: protocol.Message, seq: int) -> bytes:
    """The frame of msg with one bit of its CRC flipped, as line noise would."""
    payload = bytearray(protocol.cobs_decode(encode(msg, ID, seq)[1:-1]))
    payload[-1] ^= 0x01
    return b"\x00" + protocol.cobs_encode(bytes(payload)) + b"\x00"


def replay_on_fake(log, msg: protocol.Message) -> list[float]:
    """The Python reference robot's x, y, theta at each of the firmware's pose lines, given msg
    at each time the firmware accepted a frame."""
    fake, poses = FakeRobot(ID), []
    for kind, event in log:
        fake.step(max(0.0, event["t_s"] - fake.time_s))
        if kind == "rx":
            fake.receive(encode(msg, ID, int(event["last_seq"])))
        elif kind == "pose":
            poses += [fake.pose.x_m, fake.pose.y_m, fake.pose.theta_rad]
    return poses


def test_heading_commands_are_tracked_like_the_python_fake(robot, link):
    command = HeadingCommand(math.pi / 2, 0.3)
    with Commander(link, [ID], command.heading_rad, command.speed_mps):
        assert wait_until(
            lambda: any(abs(p["theta_rad"] - math.pi / 2) < 0.05 for p in robot.events("pose")),
            timeout_s=5.0,
        )
        time.sleep(0.3)
        log = robot.log()
    report = link.telemetry(ID)
    assert report.telemetry.state == RobotState.MOVING
    assert report.telemetry.applied_heading_rad == pytest.approx(math.pi / 2, abs=1e-4)
    assert report.telemetry.speed_mps == pytest.approx(0.3)
    assert report.telemetry.last_seq >= 5
    assert link.counters().bad_frames == 0

    # The turn as tests/test_fake_robot.py asks of the fake: settled to within 5 degrees in
    # 0.39-0.65 s (here plus the log's period), overshoot under 2 degrees.
    started = next(e["t_s"] for kind, e in log if kind == "rx")
    poses = [e for kind, e in log if kind == "pose" and e["t_s"] >= started]
    errors = [abs(math.pi / 2 - p["theta_rad"]) for p in poses]
    settled_at = poses[max(i for i, e in enumerate(errors) if e > math.radians(5)) + 1]["t_s"]
    assert 0.39 <= settled_at - started <= 0.65 + LOG_PERIOD_S
    assert max(p["theta_rad"] for p in poses) - math.pi / 2 < math.radians(2)
    assert poses[-1]["speed_mps"] == pytest.approx(0.3)
    assert poses[-1]["y_m"] > 0.05 and abs(poses[-1]["x_m"]) < 0.1  # up +y after the turn
    # And all along the same path as the Python fake given the same commands at the same times.
    path = [e[k] for kind, e in log if kind == "pose" for k in ("x_m", "y_m", "theta_rad")]
    assert path == pytest.approx(replay_on_fake(log, command), abs=0.005)


def test_a_frame_with_a_bad_crc_is_neither_answered_nor_obeyed(robot, link):
    assert link.send_heading(ID, 1.0, 0.2)
    assert wait_until(lambda: reported(link) is not None and reported(link).last_seq == 1)
    # Numbered well ahead of the host's count, so that only their CRC keeps them out.
    robot.write(with_bad_crc(Heartbeat(), seq=100) + with_bad_crc(HeadingCommand(-1.0, 0.2), seq=101))
    end = time.monotonic() + 0.5
    while time.monotonic() < end:  # an answer or an obeyed command would move last_seq
        telemetry = reported(link)
        assert telemetry.last_seq == 1
        assert telemetry.applied_heading_rad == pytest.approx(1.0, abs=1e-4)
        time.sleep(0.01)
    assert link.heartbeat(ID)  # the firmware still answers the host
    assert wait_until(lambda: reported(link).last_seq == 2)
    assert [e["type"] for e in robot.events("rx")] == [1, 5]
    link.close()
    stats = robot.stop()
    assert {k: stats[k] for k in BAD_FRAME_COUNTERS} == {k: (2 if k == "crc_errors" else 0)
                                                         for k in BAD_FRAME_COUNTERS}


def test_garbage_between_frames_is_counted_as_the_host_counts_it_and_skipped(robot, link):
    noise = [
        random.Random(30).randbytes(300),  # some zero bytes, so many runs
        bytes(range(1, 65)),  # as long as a receiver buffers
        bytes(range(1, 66)),  # one byte longer
        frame_of(bytes([2, 0x01, ID, 0x10, 0, 0, 0, 0, 0])),  # version 2
        frame_of(bytes([1, 0x7F, ID, 0x11, 0])),  # unknown type
        frame_of(bytes([1, 0x02, ID, 0x12, 0, 0xAA])),  # a Stop with a body byte
        frame_of(bytes([1, 0x81, ID + 1, 0x13, 0, 0, 0, 0, 0, 0, 0, 9, 0, 0])),  # state 9
        encode(HeadingCommand(2.0, 0.2), ID, 0x14)[:7],  # cut short: ended by the next frame
        b"\x13\x37",  # no frame around it at all
    ]
    for seq, chunk in enumerate(noise, start=1):
        robot.write(chunk)
        heading = -3.0 + 0.5 * seq
        assert link.send_heading(ID, heading, 0.1)
        assert wait_until(lambda seq=seq, heading=heading: (t := reported(link)) is not None
                          and t.last_seq == seq and t.applied_heading_rad == pytest.approx(heading, abs=1e-4))
    link.close()
    expected = FrameDecoder()
    for chunk in noise:
        expected.feed(chunk + b"\x00")  # the zero the next frame starts with
    assert expected.stats.frames_ok == 0
    stats = robot.stop()
    assert {k: stats[k] for k in BAD_FRAME_COUNTERS} == {k: getattr(expected.stats, k)
                                                         for k in BAD_FRAME_COUNTERS}


def test_silence_stops_the_wheels_within_the_watchdog_time(robot, link):
    with Commander(link, [ID], 0.0, 0.3):
        assert wait_until(lambda: (t := reported(link)) is not None and t.state == RobotState.MOVING)
        time.sleep(0.3)
    assert wait_until(lambda: reported(link).state == RobotState.WATCHDOG, timeout_s=2.0)
    assert reported(link).speed_mps == 0.0
    time.sleep(0.3)  # a while of silence in the log
    last_command = robot.events("rx")[-1]["t_s"]
    poses = [p for p in robot.events("pose") if p["t_s"] > last_command]
    trip = last_command + WATCHDOG_TIMEOUT_S
    before = [p for p in poses if p["t_s"] < trip - STEP_S]
    after = [p for p in poses if p["t_s"] >= trip + 2 * STEP_S]
    assert before and all(p["state"] == RobotState.MOVING for p in before)
    assert before[-1]["x_m"] > before[0]["x_m"]
    assert len(after) >= 4
    assert all(p["state"] == RobotState.WATCHDOG and p["speed_mps"] == 0.0 for p in after)
    assert {(p["x_m"], p["y_m"], p["theta_rad"]) for p in after} == {
        (after[0]["x_m"], after[0]["y_m"], after[0]["theta_rad"])}


def test_stops_latch_and_late_frames_are_ignored_except_stops(robot, link):
    assert link.heartbeat(ID)
    assert wait_until(lambda: reported(link) is not None and reported(link).last_seq == 1)
    log = robot.log()
    heard = next(i for i, (kind, _) in enumerate(log) if kind == "rx")
    assert log[heard + 1][0] == "pose"  # the Telemetry sent in answer, at once
    assert log[heard + 1][1]["t_s"] == log[heard][1]["t_s"]
    with Commander(link, [ID], 0.5, 0.2):
        assert wait_until(lambda: reported(link).state == RobotState.MOVING)
        last = reported(link).last_seq
        robot.write(encode(HeadingCommand(-1.0, 0.2), ID, last - 2))  # late: ignored
        robot.write(encode(HeadingCommand(-1.0, 0.2), ID + 1, last + 50))  # another robot's
        robot.write(encode(Stop(), ID, last - 1))  # late, but a stop: obeyed
        assert wait_until(lambda: 2 in [e["type"] for e in robot.events("rx")])
        assert link.estop()  # to every robot
        assert wait_until(lambda: reported(link).state == RobotState.ESTOPPED)
        time.sleep(0.3)  # newer commands meanwhile, all ignored
        assert reported(link).state == RobotState.ESTOPPED
        assert link.clear_estop(ID)
        assert wait_until(lambda: reported(link).state == RobotState.MOVING)
    assert link.stop(ID)
    assert wait_until(lambda: reported(link).state == RobotState.STOPPED)
    time.sleep(2 * WATCHDOG_TIMEOUT_S)
    assert reported(link).state == RobotState.STOPPED  # held, not a watchdog stop
    commands = [e["last_seq"] for e in robot.events("rx") if e["type"] == 1]
    assert all(a < b for a, b in itertools.pairwise(commands))  # no late command was taken
    assert reported(link).applied_heading_rad == pytest.approx(0.5, abs=1e-4)
