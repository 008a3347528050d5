"""`dacoop robots --simulate --episodes N`: the robot loop on a virtual clock, as fast as the machine goes.

Episode k of seed s starts where `dacoop eval --seed s`'s episode k starts (the spawn rule's
draws for `episode_seed(s, k)`, and the environment reset with that seed), so the two compare
case by case. Each episode runs the loop's own code, `Session.run` with its `RobotBackend`,
`Tracker`, safety rules, controller and layers, on a `VirtualClock`: the wait for the next tick
runs what happens meanwhile at its time, without waiting. What runs and what is modelled:

- robots: the `FakeRobot`s of the real-time `--simulate` (the protocol's state machine, heading
  PID, wheel limits and watchdog), stepped to the time of each event.
- serial links: in-process (`VirtualLink`). Pseudo-terminals and the link's reader threads
  move bytes in real time, in threads no virtual clock can order, so each command is framed by
  the protocol (`encode`, one sequence counter a port, as `RobotLink` numbers them) and fed to
  the robots' own decoders `command_delay_s` after it is sent: the decision's time and the pty's,
  measured. Telemetry, which the loop does not decide from, is not carried back.
- cameras (`ModelledCamera`): a frame per camera every 1 / loop_hz of the lab from a random
  phase, as free-running cameras deliver them; a frame's estimates are ready `frame_latency_s`
  (plus the camera's own latency_s) after its capture, and each is the robot's true pose at the
  capture time with the detection's measured error. Rendering and detecting the frames (about
  9 ms each on an idle core, two a tick) is what holds the real-time run to 1x; the error they
  make, 0.2 mm and 0.15 degrees RMS, is checked against rendered frames in
  tests/test_robots_virtual.py. A camera sees a tag whose printed square with its quiet zone
  lies in its image.
- fusion, the safety rules, the simulated evader and the environment: the loop's own. The
  endgame planner runs without its time budget, which counts real time.

`Effects` leaves out each of the robots' effects on its own (robots that turn at once, positions
known at the tick, the simulator's 10 Hz tick), so the gap between the simulator and the robots
is explained (scripts/sim_to_real.py, docs/robots.md).

    >>> result = play_episodes(load_lab("simulated-lab"), ControllerSpec("apf"), episodes=1)  # doctest: +SKIP
    >>> result.summary()["success"]                                                              # doctest: +SKIP
    {'count': 0, 'rate': 0.0, 'ci95': [0.0, 0.79]}
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TextIO

import numpy as np
from tqdm import tqdm

from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import EpisodeResult, EvalResult, EvaluationInterrupted, episode_seed
from dacoop.robots.clock import VirtualClock
from dacoop.robots.fake_robot import FakeRobot
from dacoop.robots.lab import CameraSpec, Lab
from dacoop.robots.loop import INTERRUPTED, Session, build_session, choose_controller, layers_for
from dacoop.robots.protocol import BROADCAST_ID, SEQ_MODULUS, ClearEStop, EStop, HeadingCommand, Message, Stop, encode
from dacoop.robots.simulate import check_synthetic, simulated_starts
from dacoop.robots.synthetic import with_quiet_zone
from dacoop.robots.tracking import CameraPose, PoseEstimate, RobotTag, tag_corners
from dacoop.sim.geometry import wrap_angle

STATS_FILE = Path(__file__).with_name("sim_to_real.json")
"""The sim-to-real report's numbers (scripts/sim_to_real.py writes them; the demo reads them)."""


@dataclass(frozen=True)
class Effects:
    """What of the real robots an episode has. Effects() is the robot loop as it is; each
    field set the other way leaves that effect out, as the simulator has it."""

    turn_dynamics: bool = True
    """The fake robots' heading PID and wheel limits; False: a robot faces each new heading at
    once and drives at the commanded speed."""
    tracking: bool = True
    """Camera frames (timing, latency, detection error), fusion and the command delay; False:
    the loop decides from the true positions at the tick, and its commands act at once."""
    loop_hz: float | None = None
    """The tick's rate; None: the lab's (15 Hz). The cameras keep the lab's rate."""

    def __post_init__(self):
        if self.loop_hz is not None and not 1.0 <= self.loop_hz <= 60.0:
            raise ValueError(f"loop_hz must be in [1, 60] Hz or None (the lab's), got {self.loop_hz}")


@dataclass(frozen=True)
class VirtualTiming:
    """The latencies and the detection error the virtual clock models, measured on the
    real-time `dacoop robots --simulate` of the simulated lab on an idle machine."""

    frame_latency_s: float = 0.012
    """A frame's capture to its estimates: rendering, 4.4 ms, and detection in the running
    loop, 6-8 ms (benchmarks/robots_latency.py)."""
    command_delay_s: float = 0.004
    """The tick's fusion to its commands at the robots: the decision, 3.7 ms median with the
    shield, and the pty, 0.1 ms."""
    position_error_m: float = 0.00014
    """Detection error of an estimate, per axis, RMS (0.19 mm as a distance)."""
    heading_error_rad: float = math.radians(0.13)
    """Detection error of an estimate's heading, RMS."""

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"{field.name} must be in [0, 1), got {value!r}")


class VirtualRobot(FakeRobot):
    """A FakeRobot on the virtual clock: its telemetry is not carried back, so not encoded."""

    def _telemetry_frame(self) -> bytes:
        return b""


class KinematicRobot(VirtualRobot):
    """A robot without turn dynamics, as the simulator's robots move: it faces each commanded
    heading at once and drives at the commanded speed. Its protocol, stops and watchdog are
    FakeRobot's."""

    def _control(self, h: float) -> None:
        self.pose = replace(self.pose, theta_rad=float(wrap_angle(self.target_heading_rad)))
        self.turn_rate_radps = 0.0
        self.speed_mps = self.target_speed_mps


class VirtualRobots:
    """One episode's fake robots by id, stepped together to the time something needs them at."""

    def __init__(self, robots: Mapping[int, FakeRobot]):
        self.robots = dict(robots)
        self.time_s = 0.0

    def advance(self, time_s: float) -> None:
        if time_s > self.time_s:
            for robot in self.robots.values():
                robot.step(time_s - self.time_s)
            self.time_s = time_s


class VirtualLink:
    """The serial links in-process, for the backend (RobotCommands): each command framed by the
    protocol, numbered per port, reaches the robots on its port delay_s later."""

    def __init__(self, clock: VirtualClock, robots: VirtualRobots, ports: Mapping[int, str], delay_s: float):
        self._clock, self._robots, self._delay_s = clock, robots, delay_s
        self._ports = dict(ports)
        self._seq = dict.fromkeys(self._ports.values(), 0)

    def send_heading(self, robot_id: int, heading_rad: float, speed_mps: float) -> bool:
        return self._send(HeadingCommand(heading_rad, speed_mps), robot_id, self._ports[robot_id])

    def stop(self, robot_id: int) -> bool:
        return self._send(Stop(), robot_id, self._ports[robot_id])

    def estop(self, robot_id: int | None = None) -> bool:
        if robot_id is not None:
            return self._send(EStop(), robot_id, self._ports[robot_id])
        sent = [self._send(EStop(), BROADCAST_ID, port) for port in self._seq]  # every port, whatever one answers
        return all(sent)

    def clear_estop(self, robot_id: int) -> bool:
        return self._send(ClearEStop(), robot_id, self._ports[robot_id])

    def close(self) -> None:
        """Let the frames sent so far arrive (the last Stops), as RobotLink.close flushes them."""
        self._clock.sleep(self._delay_s)

    def _send(self, msg: Message, robot_id: int, port: str) -> bool:
        self._seq[port] = (self._seq[port] + 1) % SEQ_MODULUS
        data = encode(msg, robot_id, self._seq[port])
        listeners = [self._robots.robots[r] for r, p in self._ports.items() if p == port]

        def arrive() -> None:
            self._robots.advance(self._clock.now())
            for robot in listeners:
                robot.receive(data)

        self._clock.schedule(self._clock.now() + self._delay_s, arrive)
        return True


class ModelledCamera:
    """A synthetic lab camera on the virtual clock, for the backend an EstimateSource as a
    CameraFeed is: a frame every period_s from phase_s on; each frame's estimates, ready its
    latency later, are the true poses of the robots whose tags it sees, with the detection's
    error drawn from rng, weighted as the detector weighs them (tag side in pixels, squared)."""

    def __init__(self, spec: CameraSpec, tags: Sequence[RobotTag], robots: VirtualRobots, clock: VirtualClock,
                 period_s: float, phase_s: float, timing: VirtualTiming, rng: np.random.Generator):
        view = spec.synthetic
        self.name, self._model = spec.name, spec.camera_model()
        self._pose = CameraPose.looking_at(view.eye_m, view.target_m, view.image_up)
        self._tags, self._robots, self._clock, self._rng = np.array(tags, dtype=object), robots, clock, rng
        self._tag_robots = [robots.robots[tag.robot_id] for tag in tags]
        self._period_s, self._latency_s = period_s, timing.frame_latency_s + spec.latency_s
        self._error = np.array([timing.position_error_m, timing.position_error_m, timing.heading_error_rad])
        self._offsets = np.array([t.heading_offset_rad for t in tags])
        # Each tag's printed square and its quiet zone, (T, 8, 3), centred at the origin, its top
        # along +x: a frame's corners are these turned by the tag's heading and moved to its centre.
        square = tag_corners(np.zeros((len(tags), 2)), np.zeros(len(tags)), [t.tag_size_m for t in tags],
                             [t.height_m for t in tags])
        self._outline = np.concatenate([square, with_quiet_zone(square)], axis=1)
        self._last_px = (self._model.width - 1, self._model.height - 1)
        self._pending: list[tuple[float, PoseEstimate]] = []
        clock.schedule(phase_s, self._capture)

    def take(self) -> list[PoseEstimate]:
        now = self._clock.now()
        ready = [e for at, e in self._pending if at <= now]
        self._pending = [(at, e) for at, e in self._pending if at > now]
        return ready

    def check(self) -> None:
        pass  # nothing of it runs in a thread that could fail

    def close(self) -> None:
        pass

    def _capture(self) -> None:
        now = self._clock.now()
        self._robots.advance(now)
        truth = np.array([(r.pose.x_m, r.pose.y_m, r.pose.theta_rad) for r in self._tag_robots])
        heading = truth[:, 2:] - self._offsets[:, None]
        cos, sin, (x, y, z) = np.cos(heading), np.sin(heading), np.moveaxis(self._outline, -1, 0)
        world = np.stack([truth[:, :1] + cos * x - sin * y, truth[:, 1:2] + sin * x + cos * y, z], axis=-1)
        px = self._model.project(world, self._pose).reshape(len(self._tags), 2, 4, 2)
        seen = ((px[:, 1] >= 0) & (px[:, 1] <= self._last_px)).all(axis=(1, 2))
        edges = px[:, 0] - px[:, 0, [3, 0, 1, 2]]
        weights = np.square(np.hypot(edges[..., 0], edges[..., 1]).mean(axis=1))
        measured = truth + self._rng.normal(0.0, self._error, truth.shape)
        measured[:, 2] = wrap_angle(measured[:, 2])
        for tag, (x, y, heading), weight in zip(self._tags[seen], measured[seen].tolist(), weights[seen].tolist()):
            estimate = PoseEstimate(tag.robot_id, x, y, heading, now, weight, self.name)
            self._pending.append((now + self._latency_s, estimate))
        self._clock.schedule(now + self._period_s, self._capture)


class TrueFeed:
    """The robots' true poses at the tick, as estimates: the loop without tracking."""

    name = "truth"

    def __init__(self, robots: VirtualRobots, clock: VirtualClock):
        self._robots, self._clock = robots, clock

    def take(self) -> list[PoseEstimate]:
        now = self._clock.now()
        self._robots.advance(now)
        return [PoseEstimate(rid, r.pose.x_m, r.pose.y_m, r.pose.theta_rad, now, camera=self.name)
                for rid, r in self._robots.robots.items()]

    def check(self) -> None:
        pass

    def close(self) -> None:
        pass


@dataclass
class LoopResult(EvalResult):
    """Episodes of the robot loop on the virtual clock: EvalResult's rates with 95 % intervals,
    with a step of 1 / loop_hz, what was modelled, and how fast it went."""

    lab: str = ""
    effects: Effects = Effects()
    turn_aware: bool = False
    """Whether the loop commanded turn-aware speeds (dacoop.robots.backend.turn_aware_speed)."""
    timing: VirtualTiming = VirtualTiming()
    dt_s: float = 1.0 / 15.0
    simulated_s: float = 0.0
    """Robot time played, start-up waits included."""
    wall_s: float = 0.0

    @property
    def speed_factor(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> dict:
        out = super().summary()
        steps = out["mean_capture_steps"]
        out["mean_capture_time_s"] = None if steps is None else steps * self.dt_s
        return out | {"lab": self.lab, "dt_s": self.dt_s, "effects": dataclasses.asdict(self.effects),
                      "turn_aware": self.turn_aware,
                      "timing": dataclasses.asdict(self.timing), "simulated_s": round(self.simulated_s, 3),
                      "wall_s": round(self.wall_s, 3), "speed_factor": round(self.speed_factor, 2)}

    def format(self) -> str:
        s = self.summary()
        lines = [f"{s['controller']} on {s['lab']} ({s['arena']}, {s['n_pursuers']} pursuers), robot loop on the "
                 f"virtual clock, {s['episodes']} episodes (seed {s['seed']})"
                 + (f" of {self.requested} (interrupted)" if self.interrupted else "")]
        lines += [f"  {outcome:<9} {rate_text(s[outcome])}" for outcome in ("success", "collision", "timeout")]
        time_s = s["mean_capture_time_s"]
        lines.append("  mean capture time " + ("-" if time_s is None else f"{time_s:.1f} s"))
        lines.append(f"  {self.simulated_s:.0f} s of robot time in {self.wall_s:.1f} s: "
                     f"{self.speed_factor:.1f}x real time")
        return "\n".join(lines)


def rate_text(rate: Mapping) -> str:
    """'87.0 % (95 % CI 81.6 - 91.0 %, 174)' from a summary's {"rate", "ci95", "count"}."""
    lo, hi = rate["ci95"]
    return f"{100 * rate['rate']:5.1f} %  (95 % CI {100 * lo:.1f} - {100 * hi:.1f} %, {rate['count']})"


def virtual_layers(lab: Lab):
    """The lab's shield and endgame planner (loop.layers_for), the planner without its time
    budget: it counts real time, which would make a run on the virtual clock depend on the machine."""
    shield, endgame = layers_for(lab)
    return shield, replace(endgame, step_budget_s=None)


@dataclass(frozen=True)
class VirtualEpisode:
    """One episode's Session on the virtual clock, and its fake robots."""

    session: Session
    robots: VirtualRobots
    clock: VirtualClock
    episode: int

    def play(self) -> tuple[EpisodeResult, float]:
        """Run it: its result and the robot time it took. Every robot is stopped however it
        ends (the loop's finally, then the link's close); Ctrl-C, which the loop turns into the
        outcome "interrupted", raises KeyboardInterrupt again, for the episodes to stop."""
        session = self.session
        try:
            result = session.run()
        finally:
            session.backend.close()
        if result.outcome == INTERRUPTED:
            raise KeyboardInterrupt
        captured = int(np.count_nonzero(session.env.captured))
        return EpisodeResult(self.episode, result.outcome, result.steps, captured), self.clock.now()


def virtual_episode(lab: Lab, controller, settings: Mapping[str, str], seed: int, episode: int, effects: Effects = Effects(),
                    timing: VirtualTiming = VirtualTiming(), turn_aware: bool = False) -> VirtualEpisode:
    """Episode `episode` of seed, ready to run: fake robots where the simulator's episode starts,
    the cameras (or the truth, without tracking), the in-process link, the loop's session."""
    check_synthetic(lab)
    start_seed = episode_seed(seed, episode)
    starts = simulated_starts(lab, start_seed)
    rng = np.random.default_rng([start_seed, 1])  # camera phases and detection errors, apart from the spawn's draws
    robot_type = VirtualRobot if effects.turn_dynamics else KinematicRobot
    agents = lab.agents()
    robots = VirtualRobots({r.robot_id: robot_type(r.robot_id, starts[r.name]) for r in agents})
    clock = VirtualClock()
    if effects.tracking:
        tags = [r.robot_tag() for r in agents]
        period_s = 1.0 / lab.loop_hz
        feeds = [ModelledCamera(c, tags, robots, clock, period_s, rng.uniform(0.0, period_s), timing, rng)
                 for c in lab.cameras]
        delay_s = timing.command_delay_s
    else:
        feeds, delay_s = [TrueFeed(robots, clock)], 0.0
    link = VirtualLink(clock, robots, {r.robot_id: r.port for r in agents}, delay_s)
    if effects.loop_hz is not None:
        lab = lab.model_copy(update={"loop_hz": effects.loop_hz})
    session = build_session(lab, feeds, link, controller, settings, clock=clock, seed=start_seed,
                            turn_aware=turn_aware)
    return VirtualEpisode(session, robots, clock, episode)


def play_episodes(lab: Lab, spec: ControllerSpec | None, episodes: int, seed: int = 0, effects: Effects = Effects(),
                  timing: VirtualTiming = VirtualTiming(), turn_aware: bool = False, progress: bool = False,
                  out: TextIO | None = None) -> LoopResult:
    """Play episodes 0..episodes-1 of seed on the virtual clock, with a progress bar.

    spec: the controller (None: the loop's default, RECOMMENDED). turn_aware: the backend's
    turn-aware speeds (dacoop.robots.backend.turn_aware_speed). Ctrl-C raises
    EvaluationInterrupted with the episodes played so far."""
    controller, settings = choose_controller(spec, virtual_layers(lab), out or sys.stdout)
    hz = effects.loop_hz or lab.loop_hz
    result = LoopResult(controller.name, lab.arena_model.name, len(lab.pursuers()), seed, requested=episodes,
                        lab=lab.name, effects=effects, turn_aware=turn_aware, timing=timing, dt_s=1.0 / hz)
    started = time.perf_counter()
    try:
        with tqdm(total=episodes, disable=not progress, unit="episode", dynamic_ncols=True) as bar:
            for k in range(episodes):
                played, robot_s = virtual_episode(lab, controller, settings, seed, k, effects, timing,
                                                   turn_aware).play()
                result.episodes.append(played)
                result.simulated_s += robot_s
                result.wall_s = time.perf_counter() - started
                bar.set_postfix(success=f"{100 * result.rate('success'):.1f}%",
                                speed=f"{result.speed_factor:.0f}x", refresh=False)
                bar.update()
    except KeyboardInterrupt:
        raise EvaluationInterrupted(result) from None
    return result


def standing(run: Mapping, path: Path = STATS_FILE) -> str | None:
    """Where a real-time `--simulate` run (its report: controller, lab, seed, outcome, duration_s)
    stands in the sim-to-real report: the robot loop's rates with its controller in its lab, and
    when the run's seed is the report's, how the run's start, its episode 0, ended there. None
    when the report has no such row."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    row = next((r for r in data["rows"] if r["row"] == "robot loop" and r["controller"] == run["controller"]
                and r["lab"] == run["lab"]), None)
    if row is None:
        return None
    lines = [(f"in the sim-to-real report ({row['episodes']} episodes of seed {row['seed']} of this controller on "
              "the virtual clock, docs/robots.md):")]
    lines += [f"  {outcome:<9} {rate_text(row[outcome])}" for outcome in ("success", "collision", "timeout")]
    captures = sorted(steps * row["dt_s"] for outcome, steps in zip(row["per_episode"], row["per_episode_steps"])
                      if outcome == "success")
    if run["outcome"] == "success" and captures:
        slower = sum(t > run["duration_s"] for t in captures) / len(captures)
        lines.append(f"  this capture took {run['duration_s']:.1f} s; the report's took {captures[0]:.0f}-"
                     f"{captures[-1]:.0f} s, median {float(np.median(captures)):.0f} s, and {100 * slower:.0f} % "
                     "of them longer")
    if run["seed"] == row["seed"]:
        lines.append(f"  this start is the report's episode 0, which ended in {row['per_episode'][0]} after "
                     f"{row['per_episode_steps'][0] * row['dt_s']:.1f} s there")
    return "\n".join(lines)
