"""The host link over real pseudo-terminals (FakeRobotServer) and pyserial's loop://:
commands out, telemetry in, line noise, a vanishing port, and a robot that goes silent."""

from __future__ import annotations

import math
import os
import threading
import time

import pytest

from dacoop.robots.fake_robot import FakeRobot, FakeRobotServer
from dacoop.robots.link import LinkGroup, LinkState, RobotLink
from dacoop.robots.protocol import RobotState

COMMAND_PERIOD_S = 1 / 15


def wait_until(predicate, timeout_s: float = 1.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


class Commander:
    """Sends one heading to some robots at 15 Hz from its own thread, as a control loop would."""

    def __init__(self, link, robot_ids, heading_rad: float, speed_mps: float) -> None:
        self.results: list[bool] = []
        self._stop = threading.Event()
        self._args = (link, robot_ids, heading_rad, speed_mps)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        link, robot_ids, heading, speed = self._args
        while not self._stop.is_set():
            self.results += [link.send_heading(r, heading, speed) for r in robot_ids]
            self._stop.wait(COMMAND_PERIOD_S)

    def __enter__(self) -> Commander:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture
def server():
    with FakeRobotServer([FakeRobot(3)]) as s:
        yield s


@pytest.fixture
def link(server):
    with RobotLink(server.path, robot_ids=[3]) as link:
        yield link


def test_loop_url_carries_the_hosts_own_frames():
    with RobotLink("loop://") as link:
        assert link.state == LinkState.CONNECTED
        assert link.send_heading(1, 0.5, 0.2) and link.estop() and link.heartbeat(2)
        assert wait_until(lambda: link.counters().frames_received == 3)
        assert link.reports() == {}  # no telemetry among them
        assert link.counters().frames_sent == 3
        assert link.robot_ids == {1, 2}
    assert link.state == LinkState.CLOSED
    assert not link.send_heading(1, 0.5, 0.2)  # closed: False, not an exception


def test_bad_arguments_raise_and_a_missing_port_only_disconnects(tmp_path):
    with pytest.raises(ValueError, match="protocol"):
        RobotLink("nosuchscheme://x")
    with RobotLink(str(tmp_path / "ttyUSB9"), retry_interval_s=0.05) as link:
        assert link.state == LinkState.DISCONNECTED
        assert not link.wait_connected(0.1)
        assert link.send_heading(1, 0.0, 0.1) is False
        assert link.counters().send_failures == 1
        with pytest.raises(ValueError, match="speed_mps"):
            link.send_heading(1, 0.0, -1.0)
        with pytest.raises(ValueError, match="robot_id"):
            link.stop(300)


def test_headings_go_out_and_telemetry_comes_back(server, link):
    with Commander(link, [3], math.pi / 2, 0.3):
        assert wait_until(lambda: abs(server.poses()[3].theta_rad - math.pi / 2) < 0.05)
        time.sleep(0.2)
    report = link.telemetry(3)
    assert report.telemetry.state == RobotState.MOVING
    assert report.telemetry.applied_heading_rad == pytest.approx(math.pi / 2, abs=1e-4)
    assert report.telemetry.speed_mps == pytest.approx(0.3)
    assert report.telemetry.last_seq >= 5  # the robot acknowledges the host's numbering
    assert time.monotonic() - report.received_s < 0.2
    pose = server.poses()[3]
    assert pose.y_m > 0.05 and abs(pose.x_m) < 0.1  # went up +y after the turn
    counters = link.counters()
    assert counters.frames_sent >= 5 and counters.frames_received >= 5
    assert counters.bad_frames == 0 and counters.reconnects == 0


def test_heartbeat_gets_an_answer_at_once(server, link):
    assert wait_until(lambda: link.telemetry(3) is not None)
    assert link.heartbeat(3)
    assert wait_until(lambda: link.telemetry(3).telemetry.last_seq == 1, timeout_s=0.3)


def test_line_noise_is_counted_and_later_frames_still_arrive(server, link):
    assert wait_until(lambda: link.telemetry(3) is not None)
    server.inject_noise(b"\x55\xaa\x13\x00\x42\x00\xff\xfe")  # three runs of noise
    assert wait_until(lambda: link.counters().bad_frames == 3)
    after = link.counters().frames_received
    assert wait_until(lambda: link.counters().frames_received >= after + 3)
    server.inject_noise(b"\x07\x00\x99", toward="robots")
    with Commander(link, [3], 0.0, 0.2):
        assert wait_until(lambda: server.states()[3] == RobotState.MOVING)
    assert server.decoder_stats()[3].bad_frames == 2


def test_a_dropped_port_is_reconnected_when_it_comes_back(server, link):
    with Commander(link, [3], 0.0, 0.2) as commander:
        assert wait_until(lambda: server.states()[3] == RobotState.MOVING)
        server.drop_port()
        assert wait_until(lambda: link.state == LinkState.DISCONNECTED)
        # Meanwhile the robot's own watchdog stops it, and sends fail without raising.
        assert wait_until(lambda: server.states()[3] == RobotState.WATCHDOG)
        assert wait_until(lambda: commander.results[-1] is False)
        server.restore_port()
        assert link.wait_connected(1.0)  # retried every 0.5 s
        assert wait_until(lambda: server.states()[3] == RobotState.MOVING)
    assert link.counters().reconnects == 1
    assert link.counters().send_failures >= 1
    # Telemetry flows again: a first message after the reconnect (on a busy machine it may
    # not have come yet), then a newer one.
    assert wait_until(lambda: link.telemetry(3) is not None)
    received = link.telemetry(3).received_s
    assert wait_until(lambda: link.telemetry(3).received_s > received)


def test_close_stops_the_robot(server):
    link = RobotLink(server.path)
    with Commander(link, [3], 0.0, 0.2):
        assert wait_until(lambda: server.states()[3] == RobotState.MOVING)
    link.close()
    # STOPPED, not WATCHDOG: close() sent a Stop rather than just going quiet.
    assert wait_until(lambda: server.states()[3] == RobotState.STOPPED, timeout_s=0.25)


def test_a_silent_robot_goes_stale_and_its_watchdog_stops_it(server, link):
    with Commander(link, [3], 0.0, 0.2) as commander:
        assert wait_until(lambda: server.states()[3] == RobotState.MOVING)
        server.set_responding(False)
        time.sleep(0.1)
        last = link.telemetry(3).received_s
        assert wait_until(lambda: server.states()[3] == RobotState.WATCHDOG)
        assert link.telemetry(3).received_s == last  # nothing heard
        assert link.state == LinkState.CONNECTED and commander.results[-1] is True
        server.set_responding(True)
        assert wait_until(lambda: link.telemetry(3).telemetry.state == RobotState.MOVING)


def test_one_radio_bridge_carries_several_robots():
    with FakeRobotServer([FakeRobot(1), FakeRobot(2)]) as server, RobotLink(server.path) as link:
        link.send_heading(1, 1.0, 0.1)
        link.send_heading(2, -1.0, 0.1)
        assert wait_until(lambda: {1, 2} <= set(link.reports()))
        assert wait_until(lambda: link.telemetry(2).telemetry.applied_heading_rad < -0.99)
        assert link.telemetry(1).telemetry.applied_heading_rad == pytest.approx(1.0, abs=1e-4)
        assert link.estop()
        assert wait_until(lambda: set(server.states().values()) == {RobotState.ESTOPPED})
        link.clear_estop(1)
        assert wait_until(lambda: server.states() == {1: RobotState.IDLE, 2: RobotState.ESTOPPED})


def test_a_link_group_routes_each_robot_to_its_own_port():
    with FakeRobotServer([FakeRobot(1)]) as a, FakeRobotServer([FakeRobot(2)]) as b:
        with pytest.raises(ValueError, match="robot id 1 is listed on two ports"):
            LinkGroup({a.path: [1], b.path: [1]})
        with LinkGroup({a.path: [1], b.path: [2]}) as group:
            assert group.states() == {a.path: LinkState.CONNECTED, b.path: LinkState.CONNECTED}
            with Commander(group, [2], 0.5, 0.1) as commander:
                assert wait_until(lambda: b.states()[2] == RobotState.MOVING)
            assert commander.results[0] is True
            assert a.states()[1] == RobotState.IDLE
            with pytest.raises(ValueError, match="robot id 7 is on no port"):
                group.stop(7)
            assert group.estop()
            assert wait_until(lambda: (a.states()[1], b.states()[2]) == (RobotState.ESTOPPED,) * 2)
            assert wait_until(lambda: set(group.reports()) == {1, 2})


def test_the_server_link_path_follows_the_current_pty(server):
    first = server.slave_path
    assert first.startswith("/dev/pts/") and os.path.realpath(server.path) == first
    server.drop_port()
    assert not os.path.lexists(server.path) and server.slave_path is None
    server.restore_port()
    assert os.path.realpath(server.path) == server.slave_path
