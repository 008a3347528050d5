"""The reference robot, stepped with explicit time: heading PID, latching, watchdog, sequence
rules and telemetry, all driven through encoded frames as firmware would receive them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from dacoop.robots.fake_robot import DriveParams, FakeRobot, Pose
from dacoop.robots.protocol import (
    BROADCAST_ID,
    ClearEStop,
    EStop,
    FrameDecoder,
    HeadingCommand,
    Heartbeat,
    RobotState,
    Stop,
    Telemetry,
    encode,
)

ID = 4
COMMAND_PERIOD_S = 1 / 15


@dataclass(frozen=True)
class Sample:
    time_s: float
    pose: Pose
    speed_mps: float
    turn_rate_radps: float
    target_heading_rad: float


class Host:
    """Numbers frames like the host does, feeds them to the robot, and keeps what it hears."""

    def __init__(self, robot: FakeRobot, seq: int = 0) -> None:
        self.robot, self.seq = robot, seq
        self.heard = b""

    def send(self, msg, robot_id: int = ID, seq: int | None = None) -> bytes:
        if seq is None:
            self.seq = (self.seq + 1) % 65536
            seq = self.seq
        reply = self.robot.receive(encode(msg, robot_id, seq))
        self.heard += reply
        return reply

    def drive(self, heading_rad: float, speed_mps: float, duration_s: float, dt_s: float = 0.01):
        """Command at 15 Hz for duration_s, stepping dt_s at a time; returns a Sample per step."""
        trace, next_command = [], self.robot.time_s
        end = self.robot.time_s + duration_s - 1e-9
        while self.robot.time_s < end:
            if self.robot.time_s >= next_command - 1e-9:
                self.send(HeadingCommand(heading_rad, speed_mps))
                next_command += COMMAND_PERIOD_S
            self.heard += self.robot.step(dt_s)
            r = self.robot
            trace.append(
                Sample(r.time_s, r.pose, r.speed_mps, r.turn_rate_radps, r.target_heading_rad)
            )
        return trace


def telemetry_of(data: bytes) -> list[Telemetry]:
    return [f.msg for f in FrameDecoder().feed(data)]


def test_pid_turns_90_degrees_at_0_3_mps_in_about_half_a_second():
    robot = FakeRobot(ID)
    trace = Host(robot).drive(math.pi / 2, 0.3, duration_s=2.0)
    errors = [abs(math.pi / 2 - s.pose.theta_rad) for s in trace]
    settled_at = trace[max(i for i, e in enumerate(errors) if e > math.radians(5)) + 1].time_s
    # 90 degrees at the 4 rad/s cap alone takes 0.39 s; the PID's approach adds under 0.3 s.
    assert 0.39 <= settled_at <= 0.65
    overshoot = max(s.pose.theta_rad for s in trace) - math.pi / 2
    assert overshoot < math.radians(2)
    p = DriveParams()
    for s in trace:
        assert abs(s.turn_rate_radps) <= p.max_turn_rate_radps + 1e-12
        wheel_offset = 0.5 * abs(s.turn_rate_radps) * p.wheel_base_m
        assert s.speed_mps + wheel_offset <= p.max_wheel_speed_mps + 1e-12
    assert trace[-1].speed_mps == pytest.approx(0.3)  # full speed once the turn is done


def test_drives_straight_at_the_commanded_speed():
    robot = FakeRobot(ID, Pose(1.0, 2.0, 0.0))
    Host(robot).drive(0.0, 0.3, duration_s=1.0)
    assert (robot.pose.x_m, robot.pose.y_m) == pytest.approx((1.3, 2.0), abs=1e-9)
    assert robot.state == RobotState.MOVING


def test_speed_is_capped_at_the_wheel_limit():
    robot = FakeRobot(ID)
    Host(robot).drive(0.0, 1.0, duration_s=0.5)
    assert robot.speed_mps == pytest.approx(0.4)
    assert robot.pose.x_m == pytest.approx(0.2)


def test_watchdog_stops_the_robot_300_ms_after_the_last_command():
    robot = FakeRobot(ID)
    host = Host(robot)
    host.send(HeadingCommand(0.0, 0.3))
    robot.step(0.295)
    assert robot.state == RobotState.MOVING
    robot.step(0.01)
    assert robot.state == RobotState.WATCHDOG
    assert robot.speed_mps == 0.0
    x = robot.pose.x_m
    assert x == pytest.approx(0.09, abs=0.002)
    robot.step(1.0)
    assert robot.pose.x_m == x
    host.send(HeadingCommand(0.0, 0.3))
    robot.step(0.1)
    assert robot.state == RobotState.MOVING and robot.pose.x_m > x


def test_heartbeats_do_not_feed_the_watchdog_but_are_answered():
    robot = FakeRobot(ID)
    host = Host(robot)
    host.send(HeadingCommand(0.0, 0.3))
    for _ in range(7):
        robot.step(0.05)
        (reply,) = telemetry_of(host.send(Heartbeat()))
        assert reply.last_seq == host.seq
    assert robot.state == RobotState.WATCHDOG


def test_estop_latches_until_cleared():
    robot = FakeRobot(ID)
    host = Host(robot)
    host.drive(1.0, 0.3, duration_s=0.3)
    host.send(EStop(), robot_id=BROADCAST_ID)
    assert robot.state == RobotState.ESTOPPED and robot.speed_mps == 0.0
    pose = robot.pose
    host.drive(0.0, 0.3, duration_s=1.0)  # newer commands, all ignored
    host.send(Stop())
    robot.step(0.5)
    assert robot.state == RobotState.ESTOPPED and robot.pose == pose
    host.send(ClearEStop())
    robot.step(0.1)
    assert robot.state == RobotState.IDLE and robot.pose == pose
    host.drive(0.0, 0.3, duration_s=0.2)
    assert robot.state == RobotState.MOVING


def test_stop_latches_past_the_watchdog_until_a_newer_command():
    robot = FakeRobot(ID)
    host = Host(robot)
    host.drive(0.0, 0.3, duration_s=0.2)
    stop_seq = host.seq + 1
    host.send(Stop())
    robot.step(0.05)
    host.send(HeadingCommand(0.0, 0.3), seq=stop_seq - 1)  # older than the stop: ignored
    robot.step(1.0)
    assert robot.state == RobotState.STOPPED  # not WATCHDOG: the stop holds
    host.send(ClearEStop())  # no e-stop to clear: no effect
    assert robot.state == RobotState.STOPPED
    host.send(HeadingCommand(0.0, 0.3))
    robot.step(0.05)
    assert robot.state == RobotState.MOVING


def test_latest_command_wins_across_the_sequence_wrap():
    robot = FakeRobot(ID)
    host = Host(robot, seq=65533)
    host.send(HeadingCommand(1.0, 0.1))  # 65534
    host.send(HeadingCommand(2.0, 0.1))  # 65535
    host.send(HeadingCommand(3.0, 0.1))  # 0: newer across the wrap
    assert robot.target_heading_rad == pytest.approx(3.0, abs=1e-4)
    for late in (65535, 0, 40000):  # older, duplicate, too far ahead to be newer
        host.send(HeadingCommand(-1.0, 0.1), seq=late)
        assert robot.target_heading_rad == pytest.approx(3.0, abs=1e-4)
    assert robot.last_seq == 0
    host.send(EStop(), seq=65000)  # a late e-stop is still obeyed
    assert robot.state == RobotState.ESTOPPED and robot.last_seq == 0


def test_a_restarted_host_is_heard_after_the_watchdog_period():
    robot = FakeRobot(ID)
    host = Host(robot, seq=5000)
    host.drive(0.0, 0.3, duration_s=0.2)
    restarted = Host(robot, seq=0)
    restarted.send(HeadingCommand(1.0, 0.3))
    assert robot.target_heading_rad == 0.0  # within 300 ms of the old host: looks old
    robot.step(0.3)
    restarted.send(HeadingCommand(1.0, 0.3))
    assert robot.target_heading_rad == pytest.approx(1.0, abs=1e-4)
    assert robot.last_seq == 2


def test_frames_for_other_robots_and_telemetry_are_ignored():
    robot = FakeRobot(ID)
    host = Host(robot)
    host.send(HeadingCommand(1.0, 0.3), robot_id=ID + 1)
    host.send(Telemetry(1.0, 0.3, 7.4, RobotState.MOVING, 0), robot_id=ID)
    host.send(EStop(), robot_id=ID + 1)
    assert robot.state == RobotState.IDLE and robot.last_seq == 0
    host.send(HeadingCommand(1.0, 0.3), robot_id=BROADCAST_ID)
    assert robot.state == RobotState.MOVING


def test_line_noise_is_counted_and_the_next_command_obeyed():
    robot = FakeRobot(ID)
    frame = encode(HeadingCommand(1.0, 0.3), ID, 1)
    # Three bad frames: 13 37 | de ad (ended by the frame's own leading zero) | the cut frame.
    robot.receive(b"\x13\x37\x00\xde\xad" + frame[:6] + bytes(200) + frame)
    assert robot.state == RobotState.MOVING
    assert robot.stats.bad_frames == 3 and robot.stats.frames_ok == 1


def test_telemetry_at_20_hz_reports_what_is_applied():
    robot = FakeRobot(ID, battery_v=7.2)
    host = Host(robot)
    host.drive(0.5, 0.2, duration_s=0.98)
    frames = FrameDecoder().feed(host.heard)
    assert len(frames) == 20  # at t = 0, 0.05, ..., 0.95 (each on the substep reaching it)
    assert {f.robot_id for f in frames} == {ID}
    assert [f.seq for f in frames] == list(range(1, 21))
    last = frames[-1].msg
    assert last.applied_heading_rad == pytest.approx(0.5, abs=1e-4)
    assert last.state == RobotState.MOVING
    assert last.speed_mps == pytest.approx(0.2, abs=0.001)
    assert last.battery_v == pytest.approx(7.2)
    assert last.last_seq == host.seq


def test_a_forged_jump_ahead_in_sequence_steers_for_at_most_the_watchdog_period():
    robot = FakeRobot(ID)
    host = Host(robot)
    host.drive(0.0, 0.3, duration_s=0.2)
    forged_at = robot.time_s
    host.send(HeadingCommand(2.0, 0.3), seq=host.seq + 20000)  # a frame the CRC let through
    trace = host.drive(0.0, 0.3, duration_s=0.6)
    obeyed_again = next(s.time_s for s in trace if s.target_heading_rad == 0.0)
    assert 0.3 <= obeyed_again - forged_at <= 0.3 + COMMAND_PERIOD_S + 0.01
    assert robot.state == RobotState.MOVING


def test_step_rejects_negative_time_and_ids_are_checked():
    with pytest.raises(ValueError, match="dt_s"):
        FakeRobot(ID).step(-0.1)
    with pytest.raises(ValueError, match="robot_id"):
        FakeRobot(BROADCAST_ID)
