"""The real-robot backend and the loop's safety rules (dacoop.robots.backend, dacoop.robots.loop),
on a simulated clock: a kinematic world stands in for the robots, a recording link for the serial
ports and an exact feed for the cameras, so every rule is checked to the tick."""

from __future__ import annotations

import math
import os
import signal

import numpy as np
import pytest

from dacoop.control.controllers import ControllerSpec, FixedApf
from dacoop.control.endgame import EndgameParams
from dacoop.control.shield import ShieldParams
from dacoop.robots.backend import (
    ESTOP,
    OUTSIDE,
    TAG_LOST,
    CameraFeed,
    RobotBackend,
    SafetyLimits,
    hold_reason,
    inside_safe_area,
    turn_aware_speed,
)
from dacoop.robots.camera import CameraError, Frame, FrameSource
from dacoop.robots.clock import VirtualClock
from dacoop.robots.lab import load_lab
from dacoop.robots.loop import TELEOP_HOLD_S, VIEWER_LOST_S, Session, choose_controller, interrupts_stop, layers_for
from dacoop.robots.synthetic import Scene, SyntheticCamera, render_frame
from dacoop.robots.tracking import CameraPose, PoseEstimate, RobotTag
from dacoop.sim.arena import load_arena
from dacoop.sim.env import PursuitEnv
from dacoop.sim.params import WorldParams

DT = 1 / 15
LATENCY_S = 0.03
ROBOTS = [RobotTag(1, 10), RobotTag(2, 11), RobotTag(3, 12)]


class Clock(VirtualClock):
    """The virtual clock; each wait moves the stand-in world on."""

    def __init__(self):
        super().__init__(100.0)
        self.world = None

    def sleep(self, dt: float) -> None:
        if self.world is not None:
            self.world.advance(dt)
        super().sleep(dt)


class World:
    """Robots that drive as commanded (no dynamics), a link that records what it is sent,
    and a camera feed that reports every visible robot's pose LATENCY_S after the fact."""

    name = "exact"

    def __init__(self, clock: Clock, positions: dict[int, tuple[float, float]]):
        self.clock, clock.world = clock, self
        self.pose = {rid: np.array(p, dtype=float) for rid, p in positions.items()}
        self.velocity = {rid: np.zeros(2) for rid in positions}
        self.hidden: set[int] = set()
        self.sent: list[tuple[float, str, int | None, float, float]] = []
        self.feed_error: Exception | None = None
        self.closed = False

    # the world
    def advance(self, dt: float) -> None:
        for rid in self.pose:
            self.pose[rid] = self.pose[rid] + self.velocity[rid] * dt

    # the link
    def send_heading(self, robot_id, heading_rad, speed_mps):
        self.sent.append((self.clock.now(), "heading", robot_id, heading_rad, speed_mps))
        self.velocity[robot_id] = speed_mps * np.array([math.cos(heading_rad), math.sin(heading_rad)])
        return True

    def stop(self, robot_id):
        self.sent.append((self.clock.now(), "stop", robot_id, 0.0, 0.0))
        self.velocity[robot_id] = np.zeros(2)
        return True

    def estop(self, robot_id=None):
        self.sent.append((self.clock.now(), "estop", robot_id, 0.0, 0.0))
        for rid in self.pose if robot_id is None else [robot_id]:
            self.velocity[rid] = np.zeros(2)
        return True

    def clear_estop(self, robot_id):
        self.sent.append((self.clock.now(), "clear", robot_id, 0.0, 0.0))
        return True

    def close(self):
        self.closed = True

    # the feed
    def take(self):
        t = self.clock.now() - LATENCY_S
        return [PoseEstimate(rid, *(p - self.velocity[rid] * LATENCY_S), 0.0, t, 1.0, "exact")
                for rid, p in self.pose.items() if rid not in self.hidden]

    def check(self):
        if self.feed_error is not None:
            raise RuntimeError(f"camera exact: {self.feed_error}")

    def commands(self, robot_id, since=-math.inf):
        return [(t, kind) for t, kind, rid, _, _ in self.sent if rid == robot_id and t >= since]


START = {1: (1.0, 0.5), 2: (1.4, 0.5), 3: (1.8, 0.5)}


def make_backend(positions=START, robots=ROBOTS, simulated_evader=True, limits=SafetyLimits()):
    clock = Clock()
    world = World(clock, positions)
    backend = RobotBackend(load_arena("training"), robots, world, [world], simulated_evader=simulated_evader,
                           limits=limits, clock=clock)
    return backend, world, clock


def make_session(controller=None, positions=START, evader=(1.8, 4.5), **session_options):
    backend, world, clock = make_backend(positions)
    env = PursuitEnv("training", 3, mode="eval", world=WorldParams(dt_s=DT, max_steps=1500), backend=backend)
    session = Session(env, controller or FixedApf(0.15, 0.5), backend, evader_start=evader, seed=0, **session_options)
    return session, world, clock


# --- pure rules ----------------------------------------------------------------------------------


def test_hold_reason_order_and_safe_area():
    limits = SafetyLimits(tag_lost_s=0.5)
    assert hold_reason(False, 0.1, False, False, limits) is None
    assert hold_reason(False, 0.5, False, False, limits) is None
    assert hold_reason(False, 0.51, False, False, limits) == TAG_LOST
    assert hold_reason(False, math.inf, False, False, limits) == TAG_LOST
    assert hold_reason(False, 0.1, True, False, limits) == OUTSIDE
    assert hold_reason(False, 0.1, True, True, limits) is None  # teleop may bring it back
    assert hold_reason(False, 0.9, True, True, limits) == TAG_LOST  # but never blind
    assert hold_reason(True, 0.1, False, True, limits) == ESTOP
    points = np.array([[0.05, 2.0], [0.049, 2.0], [3.55, 4.95], [3.56, 2.0], [1.0, 4.951]])
    assert inside_safe_area(points, (3.6, 5.0), 0.05).tolist() == [True, False, True, False, False]


# --- the backend as the environment's physics ----------------------------------------------------


def test_turn_aware_speed_is_the_share_along_the_new_heading():
    assert turn_aware_speed(0.3, 0.0, 0.0) == 0.3
    assert turn_aware_speed(0.3, math.pi / 3, 0.0) == pytest.approx(0.15)  # cos 60 degrees = 1/2
    assert turn_aware_speed(0.3, -3.0, 3.0) == pytest.approx(0.3 * math.cos(2 * math.pi - 6.0))  # across +-pi
    assert turn_aware_speed(0.3, math.pi, 0.0) == 0.0  # facing away: it turns in place


def test_a_turn_aware_backend_slows_a_robot_by_its_tracked_heading():
    backend, world, _ = make_backend()
    backend.turn_aware = True
    backend.reset(np.array(list(START.values())), np.array([1.8, 4.5]))
    world.sent.clear()
    # The stand-in world's tags all face +x: 0.3 m/s at 45 degrees becomes 0.3 cos 45 degrees,
    # straight on stays 0.3, and a robot told to go west still gets its heading, to turn in place.
    diagonal = 0.3 / math.sqrt(2)
    backend.step(np.array([[diagonal, diagonal], [0.3, 0.0], [-0.3, 0.0], [0.0, 0.4]]), DT)
    sent = [(kind, rid, round(h, 6), round(v, 6)) for _, kind, rid, h, v in world.sent]
    assert sent == [("heading", 1, round(math.pi / 4, 6), round(0.3 / math.sqrt(2), 6)), ("heading", 2, 0.0, 0.3),
                    ("heading", 3, round(math.pi, 6), 0.0)]


def test_velocities_become_heading_commands_capped_and_stops():
    backend, world, clock = make_backend()
    backend.reset(np.array(list(START.values())), np.array([1.8, 4.5]))
    world.sent.clear()
    backend.step(np.array([[0.3, 0.0], [0.0, 0.0], [0.0, 0.5], [0.0, 0.4]]), DT)
    sent = [(kind, rid, round(h, 6), round(v, 6)) for _, kind, rid, h, v in world.sent]
    assert sent == [("heading", 1, 0.0, 0.3), ("stop", 2, 0.0, 0.0), ("heading", 3, round(math.pi / 2, 6), 0.4)]
    # One tick later: the robots moved as commanded, the positions are the tracks at that time,
    # and the simulated evader moved 0.4 m/s * dt.
    assert clock.now() == pytest.approx(100.0 + DT)
    np.testing.assert_allclose(world.pose[1], [1.0 + 0.3 * DT, 0.5])
    tracked = backend.tracker.poses_at(clock.now())
    np.testing.assert_allclose(backend.positions[:3], [tracked[rid][:2] for rid in (1, 2, 3)], atol=1e-12)
    assert 1.0 < backend.positions[0, 0] < 1.0 + 0.3 * DT
    np.testing.assert_allclose(backend.positions[3], [1.8, 4.5 + 0.4 * DT], atol=1e-9)


def test_env_runs_on_the_backend_with_the_same_decisions_as_the_simulator():
    backend, world, _clock = make_backend()
    env = PursuitEnv("training", 3, world=WorldParams(dt_s=DT), backend=backend)
    sim = PursuitEnv("training", 3, world=WorldParams(dt_s=DT))
    options = {"pursuers": np.array(list(START.values())), "evader": np.array([1.8, 4.5])}
    obs, _ = env.reset(seed=3, options=options)
    sim_obs, _ = sim.reset(seed=3, options=options)
    np.testing.assert_allclose(obs, sim_obs, atol=1e-6)
    world.sent.clear()
    FixedApf(0.15, 0.5).step(env, obs)
    FixedApf(0.15, 0.5).step(sim, sim_obs)
    headings = env.snapshot().pursuer_headings
    np.testing.assert_allclose(headings, sim.snapshot().pursuer_headings, atol=1e-9)
    for (_, kind, rid, heading, speed), h in zip(world.sent, headings):
        assert kind == "heading" and speed == pytest.approx(0.3)
        assert heading == pytest.approx(math.atan2(h[1], h[0]))
    # The stand-in robots drive exactly as commanded, so they are where the simulator put its robots.
    np.testing.assert_allclose([world.pose[rid] for rid in (1, 2, 3)], sim.snapshot().pursuer_positions, atol=1e-9)


def test_contacts_from_tracked_distances():
    # Pursuer 1 touches the bottom wall (centre 0.1 m from it); 2 and 3 are 0.2 m apart, centre to centre.
    backend, _, _ = make_backend({1: (1.0, 0.1), 2: (1.5, 2.0), 3: (1.7, 2.0)})
    backend.reset(np.array([[1.0, 0.1], [1.5, 2.0], [1.7, 2.0]]), np.array([1.8, 4.5]))
    contacts = backend.step(np.zeros((4, 2)), DT)
    assert contacts.obstacle.tolist() == [True, False, False]
    assert contacts.teammate.tolist() == [False, True, True]
    backend, _, _ = make_backend({1: (1.0, 0.101), 2: (1.5, 2.0), 3: (1.701, 2.0)})
    backend.reset(np.array([[1.0, 0.101], [1.5, 2.0], [1.701, 2.0]]), np.array([1.8, 4.5]))
    contacts = backend.step(np.zeros((4, 2)), DT)
    assert not contacts.obstacle.any() and not contacts.teammate.any()


def test_a_robot_told_to_stop_is_taken_to_be_where_it_stopped_not_carried_on_by_its_track():
    backend, world, clock = make_backend()
    backend.reset(np.array(list(START.values())), np.array([1.8, 4.5]))
    up = np.array([[0.0, 0.3], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    for _ in range(10):
        backend.step(up, DT)
    assert backend.tracker.tracks[1].vy_mps == pytest.approx(0.3, abs=1e-3)

    # Stopped, and no frame of it in the next tick: the newest shows it moving, LATENCY_S
    # before the Stop. Its track would carry it 0.3 m/s * DT past where it stopped.
    world.hidden = {1}
    backend.step(np.zeros((4, 2)), DT)
    track = backend.tracker.tracks[1]
    assert track.pose_at(clock.now())[1] - world.pose[1][1] == pytest.approx(0.3 * DT, abs=1e-3)
    np.testing.assert_allclose(backend.positions[0], world.pose[1], atol=1e-3)
    # Seen again, standing: where the frame shows it, although the track's velocity lags.
    world.hidden = set()
    backend.step(np.zeros((4, 2)), DT)
    track = backend.tracker.tracks[1]
    assert track.pose_at(clock.now())[1] - world.pose[1][1] > 0.005
    np.testing.assert_allclose(backend.positions[0], world.pose[1], atol=1e-9)

    # Moving again: the track is extrapolated to decision time as before.
    for _ in range(3):
        backend.step(up, DT)
    np.testing.assert_allclose(backend.positions[0], backend.tracker.poses_at(clock.now())[1][:2], atol=1e-12)
    # The e-stop, from an operator's thread between ticks, counts from when it was pressed.
    pressed_at = world.pose[1].copy()
    backend.estop()
    world.hidden = {1}
    backend.step(up, DT)
    np.testing.assert_allclose(world.pose[1], pressed_at)
    np.testing.assert_allclose(backend.positions[0], pressed_at, atol=1e-3)


def test_real_robots_cannot_be_placed():
    backend, _, _ = make_backend()
    with pytest.raises(ValueError, match=r"robot 1 is at \[1.0, 0.5\].*cannot be placed"):
        backend.reset(np.array([[0.5, 0.5], [1.4, 0.5], [1.8, 0.5]]), np.array([1.8, 4.5]))
    backend.reset(np.array(list(START.values())), np.array([1.8, 4.5]))
    with pytest.raises(RuntimeError, match="real robot"):
        backend.place(0, np.array([1.0, 1.0]))
    backend.place(3, np.array([2.0, 4.0]))  # the simulated evader can
    np.testing.assert_allclose(backend.positions[3], [2.0, 4.0])


def test_real_evader_gets_the_evader_policy_velocity():
    robots = ROBOTS + [RobotTag(9, 20)]
    backend, world, _ = make_backend({**START, 9: (1.8, 4.5)}, robots, simulated_evader=False)
    env = PursuitEnv("training", 3, world=WorldParams(dt_s=DT), backend=backend)
    obs, _ = env.reset(seed=0, options=backend.start_options(timeout_s=1.0))
    world.sent.clear()
    FixedApf(0.15, 0.5).step(env, obs)
    kind, rid, heading, speed = world.sent[-1][1:]
    evader_heading = env.snapshot().evader_heading
    assert (kind, rid) == ("heading", 9) and speed == pytest.approx(0.4)
    assert heading == pytest.approx(math.atan2(evader_heading[1], evader_heading[0]))


def test_start_waits_for_every_robot_and_names_the_missing():
    backend, world, _clock = make_backend()
    world.hidden = {2}
    with pytest.raises(RuntimeError, match=r"not ready within 1 s: robots \[2\] not seen \(cameras: none\)"):
        backend.start_positions(timeout_s=1.0)
    assert backend.start_positions(timeout_s=1.0, cancel=lambda: True) is None


# --- safety rules ----------------------------------------------------------------------------------


def test_lost_tag_stops_the_robot_within_the_limit_plus_one_tick_and_resumes():
    session, world, clock = make_session()
    hidden_at = []

    def on_tick(s):
        if s.backend.ticks == 15:
            world.hidden = {2}
            hidden_at.append(clock.now())
        if s.backend.ticks == 45:
            world.hidden = set()
        if s.backend.ticks == 60:
            s.request_stop()

    session.on_tick = on_tick
    session.run()
    t0 = hidden_at[0]
    after = world.commands(2, since=t0)
    first_stop = next(t for t, kind in after if kind == "stop")
    # The last frame showing it was captured LATENCY_S before t0; it is stopped within 0.5 s of that + a tick.
    assert 0.5 - LATENCY_S <= first_stop - t0 <= 0.5 + DT
    assert all(kind == "heading" for t, kind in after if t < first_stop)
    held = [kind for t, kind in after if first_stop <= t < t0 + 30 * DT]
    assert held and set(held) == {"stop"}  # re-sent every tick while unseen
    assert "heading" in {kind for t, kind in after if t > t0 + 31 * DT}  # seen again: moving again
    assert all(kind == "heading" for t, kind in world.commands(1, since=t0) if t < t0 + 40 * DT)  # others unaffected


def test_leaving_the_safe_area_stops_and_holds_until_released_teleop_may_drive_back():
    backend, world, clock = make_backend({1: (0.2, 2.0), 2: (1.4, 0.5), 3: (1.8, 0.5)})
    backend.reset(np.array([[0.2, 2.0], [1.4, 0.5], [1.8, 0.5]]), np.array([1.8, 4.5]))
    west = np.array([[-0.3, 0.0], [0.0, 0.3], [0.0, 0.3], [0.0, 0.0]])
    for _ in range(10):  # 0.2 m at 0.3 m/s: out of the 0.05 m margin after about 0.5 s
        backend.step(west, DT)
    x_out = world.pose[1][0]
    assert x_out < 0.05
    stops = [t for t, kind in world.commands(1) if kind == "stop"]
    assert stops, "a robot outside the safe area must be stopped"
    first_stop = stops[0]
    assert world.pose[1][0] > 0.05 - 0.3 * 2 * DT  # it went at most two ticks past the line
    east = west * -1
    backend.step(east, DT)  # the controller wants it back in: still held
    assert world.commands(1, since=clock.now() - 1e-9 - DT)[-1][1] == "stop"
    assert {s.robot_id: s.hold for s in backend.statuses()}[1] == OUTSIDE
    backend.manual = frozenset({0})  # teleop drives it back
    backend.step(east, DT)
    assert world.commands(1)[-1][1] == "heading"
    backend.manual = frozenset()
    for _ in range(3):
        backend.step(east, DT)
    assert world.pose[1][0] > 0.05 and world.commands(1)[-1][1] == "stop"  # back inside, still latched
    backend.release()
    backend.step(east, DT)
    assert world.commands(1)[-1][1] == "heading" and first_stop < clock.now()


def test_exception_in_the_loop_stops_every_robot():
    class Failing(FixedApf):
        def step(self, env, obs, overrides=None):
            if env.step_count == 5:
                raise ZeroDivisionError("controller bug")
            return super().step(env, obs, overrides)

    session, world, _clock = make_session(Failing(0.15, 0.5))
    with pytest.raises(ZeroDivisionError):
        session.run()
    assert session.result.outcome == "error" and "controller bug" in session.result.error
    last_heading = max(t for t, kind, *_ in world.sent if kind == "heading")
    for rid in START:
        assert [kind for t, kind in world.commands(rid, since=last_heading + 1e-9)] == ["stop", "stop"]
        assert not world.velocity[rid].any()


def test_camera_thread_failure_reaches_the_loop_and_stops_every_robot():
    session, world, _clock = make_session(on_tick=lambda s: s.backend.ticks == 4 and setattr(
        world, "feed_error", ValueError("detector crashed")))
    with pytest.raises(RuntimeError, match="detector crashed"):
        session.run()
    assert all(world.commands(rid)[-1][1] == "stop" for rid in START)


def test_estop_is_immediate_latched_and_released():
    session, world, clock = make_session()
    events = {}

    def on_tick(s):
        if s.backend.ticks == 5:
            s.estop()
            events["estop"] = clock.now()
            assert world.sent[-1][1:3] == ("estop", None)  # sent at once, not at the next tick
        if s.backend.ticks == 15:
            s.release()
        if s.backend.ticks == 20:
            s.request_stop()

    session.on_tick = on_tick
    result = session.run()
    assert result.outcome == "stopped"
    t0 = events["estop"]
    during = [kind for t, kind, *_ in world.sent if t0 < t <= t0 + 9 * DT]
    assert during and set(during) == {"estop"}
    assert sorted(rid for t, kind, rid, *_ in world.sent if kind == "clear") == [1, 2, 3]
    assert "heading" in [kind for t, kind, *_ in world.sent if t > t0 + 11 * DT]
    assert "E-STOP" not in session.status_text()


def test_teleop_drives_then_stands_still_then_releases():
    session, world, _clock = make_session()

    def on_tick(s):
        k = s.backend.ticks
        if k == 2:
            s.teleop(1, (1.0, 0.0))
        if k == 3:
            assert world.sent[-2][1:4] == ("heading", 2, 0.0)  # pursuer 1 is robot 2, heading +x
        if k == 3 + round(TELEOP_HOLD_S / DT) + 2:
            assert world.commands(2)[-1][1] == "stop"  # no repeat: it stands still
            s.release(1)
        if k == 3 + round(TELEOP_HOLD_S / DT) + 4:
            s.request_stop()

    session.on_tick = on_tick
    session.run()
    assert world.commands(2)[-1][1] == "stop"  # the final stop
    assert world.commands(2)[-3][1] == "heading"  # the controller had it again before that
    with pytest.raises(ValueError, match="pursuer index 0..2"):
        session.teleop(3, (1, 0))


def test_sigint_stops_the_run_and_every_robot():
    session, world, _clock = make_session()
    session.on_tick = lambda s: s.backend.ticks == 10 and os.kill(os.getpid(), signal.SIGINT)
    with interrupts_stop(session):
        result = session.run()
    assert result.outcome == "interrupted" and result.ticks == 10
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    for rid in START:
        assert [kind for _, kind in world.commands(rid)][-2:] == ["stop", "stop"]


def test_lost_viewer_stops_the_run():
    class View:
        def __init__(self):
            self.frames = 0

        def wants_frame(self):
            return True

        def publish(self, snapshot, extra_text):
            self.frames += 1
            assert "tag" in extra_text and "loop" in extra_text
            if self.frames == 3:
                raise ConnectionResetError("browser gone")

    session, world, _clock = make_session(view=View())
    result = session.run()
    assert result.outcome == "viewer lost" and result.ticks == 3
    assert all(world.commands(rid)[-1][1] == "stop" for rid in START)


def test_a_viewer_whose_browsers_left_stops_the_run():
    class View:
        client_count = 1

        def wants_frame(self):
            return False

    view = View()
    session, world, _clock = make_session(view=view)
    session.on_tick = lambda s: s.backend.ticks == 5 and setattr(view, "client_count", 0)
    result = session.run()
    assert result.outcome == "viewer lost"
    assert result.ticks == 5 + round(VIEWER_LOST_S / DT) + 1
    assert all(world.commands(rid)[-1][1] == "stop" for rid in START)


def test_loop_keeps_its_rate_through_a_slow_tick():
    session, _world, clock = make_session(max_duration_s=2.0)
    session.on_tick = lambda s: s.backend.ticks == 5 and clock.sleep(1.5 * DT)  # a stalled tick
    result = session.run()
    assert result.late_ticks >= 1
    assert result.rate_hz == pytest.approx(15.0, abs=0.5)


# --- controller choice, camera feed ----------------------------------------------------------------


LAYERS = (ShieldParams(), EndgameParams())


def test_real_robots_get_a_wider_shield_and_a_planner_bounded_by_time():
    lab = load_lab("simulated-lab")
    fast = lab.model_copy(update={"loop_hz": 30.0, "safety": lab.safety.model_copy(update={"shield_margin_m": 0.06})})
    for lab, margin, way, budget in [(lab, 0.04, 0.05, 0.2 / 15), (fast, 0.06, 0.07, 0.2 / 30)]:
        shield, endgame = layers_for(lab)
        assert shield.margin_m == pytest.approx(margin) and endgame.margin_m == pytest.approx(way)
        assert endgame.step_budget_s == pytest.approx(budget)
    controller, _ = choose_controller(ControllerSpec("policy", shield=True, endgame=True), layers_for(fast))
    assert controller.shield.margin_m == 0.06 and controller.planner.params.step_budget_s == pytest.approx(0.2 / 30)


def test_controller_falls_back_to_apf_with_a_note(monkeypatch, capsys):
    def missing(self, shield=None, endgame=None):
        if self.kind == "policy":
            raise FileNotFoundError("no shipped policy")
        return FixedApf(self.eta, self.lam)

    monkeypatch.setattr(ControllerSpec, "build", missing)
    controller, settings = choose_controller(None, LAYERS)
    assert isinstance(controller, FixedApf) and (controller.eta, controller.lam) == (0.15, 0.5)
    assert settings == {"action_space": "dacoop", "observation": "paper"} and "using APF (eta 0.15, lambda 0.5)" in capsys.readouterr().out
    controller, _ = choose_controller(ControllerSpec("apf", 0.3, 1.0), LAYERS)
    assert (controller.eta, controller.lam) == (0.3, 1.0)


class Frames(FrameSource):
    def __init__(self, frames, fail_at=None):
        super().__init__("frames")
        self.frames, self.fail_at, self.k = frames, fail_at, 0

    def _read(self):
        if self.k == self.fail_at:
            self.fail_at = None
            raise CameraError("stopped delivering frames")
        if self.k >= len(self.frames):
            return None
        self.k += 1
        return Frame(self.frames[self.k - 1], 10.0 + self.k, self.k)


def test_camera_feed_solves_its_pose_then_estimates_and_survives_a_stopped_camera():
    lab = load_lab("simulated-lab")
    spec = lab.cameras[0]
    camera = SyntheticCamera(spec.camera_model(), CameraPose.looking_at(spec.synthetic.eye_m, spec.synthetic.target_m,
                                                                        spec.synthetic.image_up))
    robots = [r.robot_tag() for r in lab.agents()]
    scene = Scene(tuple(t.reference_tag() for t in lab.reference_tags), tuple(robots))
    truth = {1: (1.0, 1.5, 0.3), 2: (2.0, 3.0, -2.0), 3: (2.9, 4.2, 1.6)}
    frames = [render_frame(camera, scene, truth, blur_sigma_px=0.6, noise_sigma=2.0, seed=k) for k in range(3)]
    sources = [Frames(frames, fail_at=1), Frames(frames)]
    feed = CameraFeed("cam0", lambda: sources.pop(0), camera.model, robots,
                      [t.reference_tag() for t in lab.reference_tags], retry_interval_s=0.01).start()
    feed._thread.join(timeout=10)
    status = feed.status()
    assert status.state == "finished" and status.frames == 4 and status.restarts == 1
    estimates = feed.take()
    assert len(estimates) == 12 and feed.take() == []
    for e in estimates:
        x, y, heading = truth[e.robot_id]
        assert math.hypot(e.x_m - x, e.y_m - y) < 0.002
        assert abs(math.remainder(e.heading_rad - heading, 2 * math.pi)) < math.radians(0.5)
    feed.check()
    wrong = CameraFeed("cam0", lambda: Frames([np.zeros((480, 640), np.uint8)]), camera.model, robots, []).start()
    wrong._thread.join(timeout=10)
    with pytest.raises(RuntimeError, match="frames are 640x480, the intrinsics are for 800x640"):
        wrong.check()
