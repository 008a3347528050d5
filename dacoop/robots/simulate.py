"""Hardware in the loop without hardware: `dacoop robots --simulate`.

The loop of `dacoop.robots.loop` runs unchanged against:

- fake robots (`dacoop.robots.fake_robot`: differential drive, onboard heading PID,
  watchdog) on the far end of real pseudo-terminals, one `FakeRobotServer` per port of the
  lab file, speaking the serial protocol;
- synthetic cameras (`SyntheticLiveSource`) that render, at the lab's rate and in real time,
  the tags where the fake robots truly are, through each camera's lens model, with blur
  and sensor noise. The floor and reference tags are rendered once per camera and the
  noise drawn from a fixed bank, so a frame costs a few milliseconds.

Faults (`Fault.parse("drop-port:3:1.5:p0")`, kind[:start_s[:duration_s[:target]]]):

- noise: random bytes on the lines, both ways, every tick (target: a robot's port; default
  all). Handled when the bad frames are counted and the run goes on.
- drop-port: the port vanishes, then comes back (default: the first pursuer's). Handled when
  its robots stop (their watchdog) and the link reconnects once the port is back.
- camera-stop: the camera delivers nothing, then recovers (default: every camera). Handled
  when robots no camera sees stop within tag_lost_s and a tick, and the camera is read again.
- lost-tag: the robot's tag is covered (default: the first pursuer). Handled when it stops
  within tag_lost_s and a tick.

The report gives the outcome; the pose error against the fake robots' true poses (RMS, metres
and degrees) of the tracker (each fused track at its time), of each camera's estimates, and
of the tracks extrapolated to decision time as the loop uses them (no further than a robot's
Stop: `RobotBackend.tracked_pose`; robots seen within the last two frames; this
one also holds the robots' turns during the latency, and the fake robots' own stepping: they
move every 5 ms, later when the machine is busy); the loop rate; frames, commands and bad
frames; latency; and per fault what happened.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence, TextIO

import numpy as np

from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import episode_seed
from dacoop.files import read_user_text
from dacoop.robots.camera import CameraError, Frame, FrameSource
from dacoop.robots.fake_robot import FakeRobot, FakeRobotServer, Pose
from dacoop.robots.lab import SYNTHETIC, CameraSpec, Lab, lab_file, load_lab, parse_lab
from dacoop.robots.loop import Session, open_session, run_session
from dacoop.robots.protocol import RobotState
from dacoop.robots.synthetic import RobotPose, Scene, SyntheticCamera, render_frame
from dacoop.robots.tracking import CameraPose, PoseEstimate
from dacoop.sim.geometry import wrap_angle

FAULT_KINDS = ("noise", "drop-port", "camera-stop", "lost-tag")
DEFAULT_FAULT_START_S = 3.0
DEFAULT_FAULT_DURATION_S = 1.5
NOISE_BYTES_PER_TICK = 24
CAMERA_TIMEOUT_S = 0.5
"""A stopped synthetic camera raises CameraError after this, as a live one does after its timeout."""
_NOISE_BANK = 8
_FRESH_FRAMES = 2
_STILL = (RobotState.IDLE, RobotState.STOPPED, RobotState.ESTOPPED, RobotState.WATCHDOG)
CAPTURE_EVADER_M = (0.68, 1.39)
CAPTURE_PURSUERS_M = ((1.1, 1.4), (0.52, 1.78), (0.42, 0.84))
"""A staged start in the lower left of the training arena: three pursuers 0.4-0.7 m around
the simulated evader. The fixed-parameter APF practically never brings all three within
capture distance (0 of 20 seeds in the simulator); the modified APF and the shipped policy
capture from here within seconds."""


def staged_lab(source: str = "simulated-lab", evader_m: Sequence[float] = CAPTURE_EVADER_M,
               pursuers_m: Sequence[Sequence[float]] = CAPTURE_PURSUERS_M,
               shield_margin_m: float | None = None) -> Lab:
    """A lab (shipped name or file) with its simulated evader at evader_m and its pursuers, in
    the file's order, at pursuers_m facing it; shield_margin_m replaces the lab's."""
    path = lab_file(source)
    lab = load_lab(path)  # validated before it is changed
    names = [r.name for r in lab.pursuers()]
    if len(names) != len(pursuers_m):
        raise ValueError(f"lab {path}: {len(names)} pursuers, but {len(pursuers_m)} start positions")
    data = json.loads(read_user_text(path))
    ex, ey = evader_m
    starts = {name: [x, y, round(math.degrees(math.atan2(ey - y, ex - x)))] for name, (x, y) in zip(names, pursuers_m)}
    evader = lab.evader_robot()
    if evader is None:
        data["simulated_evader"] = {**data.get("simulated_evader", {}), "start_m": [ex, ey]}
    else:
        starts[evader.name] = [ex, ey, 90]  # facing +y, as in the simulator
    data["simulation"] = {"robot_starts": starts}
    if shield_margin_m is not None:
        data["safety"] = {**data.get("safety", {}), "shield_margin_m": shield_margin_m}
    return parse_lab(json.dumps(data), f"{path} (staged)", path.parent)


@dataclass(frozen=True)
class Fault:
    """One injected fault: kind (FAULT_KINDS), when, for how long, and on what (a robot or camera name)."""

    kind: str
    start_s: float = DEFAULT_FAULT_START_S
    duration_s: float = DEFAULT_FAULT_DURATION_S
    target: str | None = None

    @classmethod
    def parse(cls, text: str) -> Fault:
        """From "kind[:start_s[:duration_s[:target]]]", e.g. "lost-tag:4:1:p1"."""
        parts = text.split(":")
        if parts[0] not in FAULT_KINDS or len(parts) > 4:
            raise ValueError(f"fault {text!r}: need kind[:start_s[:duration_s[:target]]] with kind one of "
                             f"{', '.join(FAULT_KINDS)}")
        try:
            start = float(parts[1]) if len(parts) > 1 and parts[1] else DEFAULT_FAULT_START_S
            duration = float(parts[2]) if len(parts) > 2 and parts[2] else DEFAULT_FAULT_DURATION_S
        except ValueError:
            raise ValueError(f"fault {text!r}: start and duration are seconds") from None
        if not (start >= 0.0 and duration > 0.0):
            raise ValueError(f"fault {text!r}: need start_s >= 0 and duration_s > 0")
        return cls(parts[0], start, duration, parts[3] if len(parts) > 3 and parts[3] else None)

    def __str__(self) -> str:
        return f"{self.kind}:{self.start_s:g}:{self.duration_s:g}" + (f":{self.target}" if self.target else "")


class FaultState:
    """What the synthetic cameras must do now (set by the fault schedule, read by camera threads)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stopped: set[str] = set()
        self._hidden: set[int] = set()

    def set_camera(self, name: str, stopped: bool) -> None:
        with self._lock:
            (self._stopped.add if stopped else self._stopped.discard)(name)

    def set_hidden(self, robot_id: int, hidden: bool) -> None:
        with self._lock:
            (self._hidden.add if hidden else self._hidden.discard)(robot_id)

    def camera_stopped(self, name: str) -> bool:
        with self._lock:
            return name in self._stopped

    def hidden(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._hidden)


@dataclass(frozen=True, eq=False)
class SyntheticView:
    """A synthetic lab camera as `--simulate` renders it: its true view of the robots' tags, the
    floor and reference tags as it sees them (rendered once), blur, and a bank of sensor noise."""

    camera: SyntheticCamera
    scene: Scene
    """The robots' tags (the references are in the background)."""
    background: np.ndarray
    noise: np.ndarray
    """(bank, H, W) int16 grey levels; frame k gets noise[k % bank]."""
    blur_sigma_px: float

    @classmethod
    def of(cls, lab: Lab, spec: CameraSpec, rng: np.random.Generator) -> SyntheticView:
        """The view of one of the lab's synthetic cameras; its noise bank is drawn from rng."""
        view = spec.synthetic
        camera = SyntheticCamera(spec.camera_model(), CameraPose.looking_at(view.eye_m, view.target_m, view.image_up),
                                 spec.name)
        references = tuple(t.reference_tag() for t in lab.reference_tags)
        background = render_frame(camera, Scene(references, ()), {})
        shape = (camera.model.height, camera.model.width)
        noise = np.rint(rng.normal(0.0, view.noise_sigma, (_NOISE_BANK, *shape))).astype(np.int16)
        return cls(camera, Scene((), tuple(r.robot_tag() for r in lab.agents())), background, noise, view.blur_sigma_px)

    def render(self, poses: Mapping[int, RobotPose], index: int, hidden: frozenset[int] = frozenset()) -> np.ndarray:
        """Frame number index with the robots at poses (by id), those in hidden covered."""
        image = render_frame(self.camera, self.scene, poses, hidden=hidden, background=self.background,
                             blur_sigma_px=self.blur_sigma_px, supersample=2)
        noisy = image.astype(np.int16) + self.noise[index % len(self.noise)]
        return np.clip(noisy, 0, 255).astype(np.uint8)


class SyntheticLiveSource(FrameSource):
    """A synthetic camera as a live one: frames at fps_hz in real time of the robots' true poses.

    truth() gives {robot id: (x, y, heading)} now; record(camera, capture time, poses) keeps
    the truth behind each frame. While the fault state stops this camera, read() waits and
    raises CameraError after CAMERA_TIMEOUT_S, and opening one fails.
    """

    def __init__(self, view: SyntheticView, truth: Callable[[], Mapping[int, RobotPose]], faults: FaultState,
                 fps_hz: float, record: Callable[[str, float, Mapping[int, RobotPose]], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__(f"synthetic:{view.camera.name}")
        if faults.camera_stopped(view.camera.name):
            raise CameraError(f"{view.camera.name}: cannot open, the camera is not delivering")
        self.view, self.truth, self.faults, self.record, self.clock = view, truth, faults, record, clock
        self.period_s = 1.0 / fps_hz
        self._next_s: float | None = None
        self._index = 0

    def _read(self) -> Frame:
        now = self.clock()
        if self._next_s is None:
            self._next_s = now
        if self._next_s > now:
            time.sleep(self._next_s - now)
        self._next_s = max(self._next_s + self.period_s, self.clock() - self.period_s)  # no burst after a stall
        waited_since = self.clock()
        name = self.view.camera.name
        while self.faults.camera_stopped(name):
            if self.clock() - waited_since >= CAMERA_TIMEOUT_S:
                raise CameraError(f"{name} stopped delivering frames")
            time.sleep(0.02)
        capture_s = self.clock()
        poses = dict(self.truth())
        image = self.view.render(poses, self._index, self.faults.hidden())
        if self.record is not None:
            self.record(name, capture_s, poses)
        frame = Frame(image, capture_s, self._index)
        self._index += 1
        return frame


@dataclass(frozen=True)
class _Sample:
    """What the fake hardware was doing at one tick (for judging the faults)."""

    t: float
    states: dict[int, RobotState]
    links: dict[str, str]
    reconnects: int
    frames: dict[str, int]
    bad_frames: int
    """At the host and at the robots, so far."""


def _rms(values: list[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if values else None


def check_synthetic(lab: Lab) -> None:
    """ValueError unless every camera of the lab is synthetic (what --simulate can render)."""
    not_synthetic = [c.name for c in lab.cameras if c.source != SYNTHETIC]
    if not_synthetic:
        raise ValueError(f"--simulate renders synthetic cameras only; cameras {not_synthetic} of lab "
                         f"{lab.name!r} are real (give a lab whose cameras have source \"{SYNTHETIC}\")")


def simulated_starts(lab: Lab, seed: int) -> dict[str, Pose]:
    """Where the fake robots start, by name: lab.simulation.robot_starts, the others where the
    arena's spawn rule puts them for this seed (the draws PursuitEnv.reset(seed=seed) makes, so
    the simulator's episode of that seed starts there too), facing +y as in the simulator."""
    pursuers, evader = lab.arena_model.spawn_positions(len(lab.pursuers()), np.random.default_rng(seed))
    spawned = {r.name: p for r, p in zip(lab.pursuers(), pursuers)}
    if lab.evader_robot() is not None:
        spawned[lab.evader_robot().name] = evader
    starts = {}
    for name, (x, y) in spawned.items():
        given = lab.simulation.robot_starts.get(name)
        starts[name] = (Pose(given[0], given[1], math.radians(given[2])) if given
                        else Pose(float(x), float(y), math.pi / 2))
    return starts


class Simulation:
    """A lab with synthetic cameras, run against fake robots on pseudo-terminals.

    The run is episode `episode` (default 0) of seed: it starts as that episode of `dacoop eval
    --seed SEED` and of `dacoop robots --simulate --episodes N --seed SEED` does
    (`simulated_starts`), and the environment is reset with the same seed.
    """

    def __init__(self, lab: Lab, faults: Sequence[Fault] = (), seed: int = 0, episode: int = 0):
        check_synthetic(lab)
        self.lab, self.seed = lab, seed
        self.episode_seed = episode_seed(seed, episode)
        self.agents = lab.agents()
        self._by_name = {r.name: r for r in self.agents}
        self.faults = [self._checked(f) for f in faults]
        self.fault_state = FaultState()
        self._rng = np.random.default_rng(seed)
        starts = simulated_starts(lab, self.episode_seed)
        self.fake_robots = {r.robot_id: FakeRobot(r.robot_id, starts[r.name]) for r in self.agents}
        self.servers: dict[str, FakeRobotServer] = {}
        try:
            for port in dict.fromkeys(r.port for r in self.agents):
                robots = [self.fake_robots[r.robot_id] for r in self.agents if r.port == port]
                self.servers[port] = FakeRobotServer(robots).start()
        except BaseException:
            self.close()
            raise
        self._truth_lock = threading.Lock()
        self._frame_truth: OrderedDict[tuple[str, float], Mapping[int, RobotPose]] = OrderedDict()
        self._tracker_errors: list[tuple[float, float]] = []
        self._estimate_errors: list[tuple[float, float]] = []
        self._predicted_errors: list[tuple[float, float]] = []
        self._samples: list[_Sample] = []
        self._started: set[int] = set()
        self._ended: set[int] = set()
        self._fault_times: dict[int, tuple[float, float]] = {}
        self.session: Session | None = None
        self._out: TextIO = sys.stdout
        self._views = {c.name: SyntheticView.of(lab, c, self._rng) for c in lab.cameras}

    # -- set-up ----------------------------------------------------------------------------

    def _checked(self, fault: Fault) -> Fault:
        names = {
            "noise": set(self._by_name) | {r.port for r in self.agents},
            "drop-port": set(self._by_name) | {r.port for r in self.agents},
            "camera-stop": {c.name for c in self.lab.cameras},
            "lost-tag": set(self._by_name),
        }[fault.kind]
        if fault.target is not None and fault.target not in names:
            raise ValueError(f"fault {fault}: no target {fault.target!r}; choose one of {', '.join(sorted(names))}")
        return fault

    def opener(self, name: str) -> Callable[[], FrameSource]:
        return lambda: SyntheticLiveSource(self._views[name], self.truth, self.fault_state, self.lab.loop_hz,
                                           self._record)

    def truth(self) -> dict[int, RobotPose]:
        """Every fake robot's true (x, y, heading) now."""
        out = {}
        for server in self.servers.values():
            out.update({rid: (p.x_m, p.y_m, p.theta_rad) for rid, p in server.poses().items()})
        return out

    def states(self) -> dict[int, RobotState]:
        out = {}
        for server in self.servers.values():
            out.update(server.states())
        return out

    def close(self) -> None:
        for server in self.servers.values():
            server.close()
        self.servers = {}

    # -- running ---------------------------------------------------------------------------

    def run(self, controller_spec: ControllerSpec | None = None, view=None, max_duration_s: float | None = None,
            out: TextIO | None = None) -> dict:
        """Run one episode over the ptys; returns the report (see `format_report`)."""
        out = self._out = out or sys.stdout
        ports = {port: server.path for port, server in self.servers.items()}
        sources = {c.name: self.opener(c.name) for c in self.lab.cameras}
        error = None
        try:
            self.session = open_session(self.lab, controller_spec=controller_spec, sources=sources, ports=ports,
                                        view=view, seed=self.episode_seed, max_duration_s=max_duration_s,
                                        observer=self._observe, on_tick=self._tick, out=out)
            print(f"simulating {self.lab.name}: {len(self.agents)} fake robots on {len(self.servers)} ptys, "
                  f"{len(self.lab.cameras)} synthetic cameras, controller {self.session.controller.name}"
                  + (f", faults {', '.join(map(str, self.faults))}" if self.faults else ""), file=out, flush=True)
            try:
                result = run_session(self.session)
            except Exception as exc:  # reported; the robots were stopped by the loop
                error = f"{type(exc).__name__}: {exc}"
                result = self.session.result
            ended_s = self.session.elapsed_s
            time.sleep(0.1)  # let the last Stop frames reach the robots before reading their states
            if self.session.started_s is not None:
                # The end of the run stops every robot: a fault whose robots it stopped in
                # time counts as handled, even when the episode ended before the loop's rule did.
                self._sample(self.session, ended_s)
            return self._report(result, error)
        finally:
            self.close()

    def _record(self, camera: str, capture_s: float, poses: Mapping[int, RobotPose]) -> None:
        with self._truth_lock:
            self._frame_truth[(camera, capture_s)] = poses
            while len(self._frame_truth) > 256:
                self._frame_truth.popitem(last=False)

    def _observe(self, now: float, estimates: list[PoseEstimate]) -> None:
        """Errors against the truth: of each estimate, of each track just updated, and of
        each fresh track extrapolated to now."""
        by_robot: dict[int, list[tuple[PoseEstimate, RobotPose]]] = {}
        with self._truth_lock:
            for e in estimates:
                truth = self._frame_truth.get((e.camera, e.capture_time_s), {}).get(e.robot_id)
                if truth is not None:
                    self._estimate_errors.append(_pose_error((e.x_m, e.y_m, e.heading_rad), truth))
                    by_robot.setdefault(e.robot_id, []).append((e, truth))
        if self.session is None or self.session.started_s is None:
            return
        backend = self.session.backend
        tracks = backend.tracker.tracks
        for robot_id, seen in by_robot.items():
            # A track fuses its estimates at their weighted mean capture time; the truth then is,
            # over a frame period, the same weighted mean of the truths at their capture times.
            weights = np.array([e.weight for e, _ in seen])
            seen_s = float(weights @ np.array([e.capture_time_s for e, _ in seen]) / weights.sum())
            track = tracks[robot_id]
            if abs(track.last_seen_s - seen_s) < 1e-9:
                truths = np.array([t for _, t in seen])
                w = weights / weights.sum()
                truth = (*(w @ truths[:, :2]), math.atan2(w @ np.sin(truths[:, 2]), w @ np.cos(truths[:, 2])))
                self._tracker_errors.append(_pose_error((track.x_m, track.y_m, track.heading_rad), truth))
        truth_now = self.truth()
        for robot_id, track in tracks.items():
            if now - track.last_seen_s <= _FRESH_FRAMES / self.lab.loop_hz:
                self._predicted_errors.append(_pose_error(backend.tracked_pose(track, now), truth_now[robot_id]))

    def _tick(self, session: Session) -> None:
        t = session.elapsed_s
        if session.backend.ticks == 1:
            print("running (Ctrl-C stops the robots)", file=self._out, flush=True)
        for k, fault in enumerate(self.faults):
            if k not in self._started and t >= fault.start_s:
                self._started.add(k)
                self._fault_times[k] = (t, math.inf)
                self._apply(fault, True)
            if k in self._started and k not in self._ended and t >= fault.start_s + fault.duration_s:
                self._ended.add(k)
                self._fault_times[k] = (self._fault_times[k][0], t)
                self._apply(fault, False)
            if fault.kind == "noise" and k in self._started and k not in self._ended:
                for server in self._servers_of(fault.target):
                    server.inject_noise(self._rng.bytes(NOISE_BYTES_PER_TICK), toward="host")
                    server.inject_noise(self._rng.bytes(NOISE_BYTES_PER_TICK), toward="robots")
        self._sample(session, t)

    def _sample(self, session: Session, t: float) -> None:
        link = session.backend.link
        reconnects = sum(link.link(r.robot_id).counters().reconnects for r in self.agents)
        bad = (sum(link.link(r.robot_id).counters().bad_frames for r in self.agents)
               + sum(s.bad_frames for server in self.servers.values() for s in server.decoder_stats().values()))
        self._samples.append(_Sample(t, self.states(), {p: s.value for p, s in link.states().items()}, reconnects,
                                     {f.name: f.status().frames for f in session.backend.feeds}, bad))

    def _servers_of(self, target: str | None) -> list[FakeRobotServer]:
        if target is None:
            return list(self.servers.values())
        port = self._by_name[target].port if target in self._by_name else target
        return [self.servers[port]]

    def _apply(self, fault: Fault, active: bool) -> None:
        if fault.kind == "drop-port":
            for server in self._servers_of(fault.target or self.agents[0].name):
                (server.drop_port if active else server.restore_port)()
        elif fault.kind == "camera-stop":
            for name in [fault.target] if fault.target else [c.name for c in self.lab.cameras]:
                self.fault_state.set_camera(name, active)
        elif fault.kind == "lost-tag":
            self.fault_state.set_hidden(self._by_name[fault.target or self.agents[0].name].robot_id, active)

    # -- the report ------------------------------------------------------------------------

    def _affected(self, fault: Fault) -> list[int]:
        """Robot ids a fault must stop."""
        if fault.kind == "lost-tag":
            return [self._by_name[fault.target or self.agents[0].name].robot_id]
        if fault.kind == "drop-port":
            port = self._servers_of(fault.target or self.agents[0].name)[0].path
            return [r.robot_id for r in self.agents if self.servers[r.port].path == port]
        if fault.kind == "camera-stop" and fault.target is None:
            return [r.robot_id for r in self.agents]
        return []

    def _fault_report(self, k: int, fault: Fault) -> dict:
        entry = {"fault": str(fault), "kind": fault.kind, "target": fault.target}
        if k not in self._fault_times:
            return entry | {"injected": False, "handled": None}
        begin, end = self._fault_times[k]
        entry |= {"injected": True, "began_s": round(begin, 3), "ended_s": round(end, 3) if end < math.inf else None}
        affected = self._affected(fault)
        after_begin = [x for x in self._samples if x.t >= begin]
        after_end = [x for x in after_begin if x.t >= end]
        handled = True
        if affected:
            stopped = next((x.t for x in after_begin if all(x.states[r] in _STILL for r in affected)), None)
            limit = self._stop_limit(fault)
            entry |= {"robots_stopped_after_s": None if stopped is None else round(stopped - begin, 3),
                      "stop_limit_s": round(limit, 3)}
            handled = stopped is not None and stopped - begin <= limit
            if end < math.inf:
                moved = next((x.t for x in after_end if any(x.states[r] == RobotState.MOVING for r in affected)), None)
                entry["robots_moving_again_after_s"] = None if moved is None else round(moved - end, 3)
        if fault.kind == "drop-port" and end < math.inf:
            base = after_begin[0].reconnects if after_begin else 0
            back = next((x.t for x in after_end if x.reconnects > base
                         and all(state == "connected" for state in x.links.values())), None)
            entry["link_back_after_s"] = None if back is None else round(back - end, 3)
            handled = handled and back is not None
        if fault.kind == "noise" and after_begin:
            entry["bad_frames"] = self._samples[-1].bad_frames - after_begin[0].bad_frames
            handled = entry["bad_frames"] > 0
        if fault.kind == "camera-stop" and end < math.inf and after_end:
            cameras = [fault.target] if fault.target else [c.name for c in self.lab.cameras]
            back = next((x.t for x in after_end if all(x.frames[c] > after_end[0].frames[c] for c in cameras)), None)
            entry["camera_back_after_s"] = None if back is None else round(back - end, 3)
            handled = handled and back is not None
        entry["handled"] = handled
        return entry

    def _stop_limit(self, fault: Fault) -> float:
        tick = 1.0 / self.lab.loop_hz
        if fault.kind == "drop-port":
            return 0.3 + 2 * tick  # the robot's watchdog, seen at tick resolution
        # tag lost for tag_lost_s, then the next tick's Stop, seen at the tick after
        return self.lab.safety.tag_lost_s + 3 * tick

    def _report(self, result, error: str | None) -> dict:
        session = self.session
        counters = session.counters() if session else {}
        robot_stats = [s for server in self.servers.values() for s in server.decoder_stats().values()]
        states = self.states()
        names = {r.robot_id: r.name for r in self.agents}
        run_end = result.duration_s if result else 0.0
        return {
            "lab": self.lab.name,
            "controller": session.controller.name if session else None,
            "seed": self.seed,
            "outcome": result.outcome if result else "error",
            "error": error or (result.error if result else None),
            "steps": result.steps if result else 0,
            "duration_s": round(run_end, 3),
            "loop_rate_hz": round(result.rate_hz, 3) if result else 0.0,
            "ticks": result.ticks if result else 0,
            "late_ticks": result.late_ticks if result else 0,
            "max_command_gap_ms": counters.get("max_command_gap_ms"),
            "pose_error": {
                "tracker": _error_summary(self._tracker_errors),
                "estimates": _error_summary(self._estimate_errors),
                "at_decision_time": _error_summary(self._predicted_errors),
            },
            "frames": counters.get("frames", {}),
            "camera_restarts": counters.get("camera_restarts", {}),
            "commands": counters.get("frames_sent", 0),
            "telemetry_received": counters.get("frames_received", 0),
            "bad_frames": {"host": counters.get("bad_frames", 0), "robots": sum(s.bad_frames for s in robot_stats)},
            "reconnects": counters.get("reconnects", 0),
            "send_failures": counters.get("send_failures", 0),
            "detection_ms_per_frame": counters.get("detection_ms_per_frame"),
            "latency_ms": counters.get("latency_ms"),
            "faults": [self._fault_report(k, f) for k, f in enumerate(self.faults)],
            "robots_at_end": {names[rid]: state.name.lower() for rid, state in states.items()},
            "all_stopped_at_end": all(state in _STILL for state in states.values()),
        }


def _pose_error(pose: Sequence[float], truth: Sequence[float]) -> tuple[float, float]:
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1]), abs(float(wrap_angle(pose[2] - truth[2])))


def _error_summary(errors: list[tuple[float, float]]) -> dict:
    position = [p for p, _ in errors]
    heading = [h for _, h in errors]
    rms_h = _rms(heading)
    return {"position_rms_m": _rms(position), "heading_rms_deg": None if rms_h is None else math.degrees(rms_h),
            "position_max_m": max(position) if position else None, "samples": len(errors)}


def format_report(report: dict) -> str:
    """The report as the lines `dacoop robots --simulate` prints."""
    def mm(v):
        return "n/a" if v is None else f"{1000 * v:.2f} mm"

    def deg(v):
        return "n/a" if v is None else f"{v:.3f} deg"

    tracker, estimates, predicted = (report["pose_error"][k] for k in ("tracker", "estimates", "at_decision_time"))
    detect, latency = report["detection_ms_per_frame"] or {}, report["latency_ms"] or {}
    lines = [
        f"outcome: {report['outcome']} after {report['steps']} steps, {report['duration_s']:.1f} s"
        + (f" ({report['error']})" if report["error"] else ""),
        f"loop rate: {report['loop_rate_hz']:.2f} Hz ({report['ticks']} ticks, {report['late_ticks']} late, "
        f"longest gap between commands {report['max_command_gap_ms']} ms)",
        f"pose error, tracker: {mm(tracker['position_rms_m'])} RMS, {deg(tracker['heading_rms_deg'])} RMS "
        f"({tracker['samples']} samples); per camera estimate: {mm(estimates['position_rms_m'])}, "
        f"{deg(estimates['heading_rms_deg'])}; extrapolated to decision time: {mm(predicted['position_rms_m'])}, "
        f"{deg(predicted['heading_rms_deg'])}",
        "frames: " + ", ".join(f"{k} {v}" for k, v in report["frames"].items()),
        f"commands: {report['commands']}, telemetry received: {report['telemetry_received']}, bad frames: "
        f"{report['bad_frames']['host']} at the host, {report['bad_frames']['robots']} at the robots, "
        f"reconnects: {report['reconnects']}",
        f"detection: {detect.get('median', 'n/a')} ms/frame median, {detect.get('p95', 'n/a')} p95; "
        f"capture to command: {latency.get('median', 'n/a')} ms median, {latency.get('p95', 'n/a')} p95",
    ]
    for fault in report["faults"]:
        details = ", ".join(f"{k} {v}" for k, v in fault.items() if k not in ("fault", "kind", "target", "handled"))
        lines.append(f"fault {fault['fault']}: {'handled' if fault['handled'] else 'NOT handled'} ({details})")
    lines.append("robots at the end: " + ", ".join(f"{k} {v}" for k, v in report["robots_at_end"].items())
                 + ("" if report["all_stopped_at_end"] else "  (NOT ALL STOPPED)"))
    return "\n".join(lines)
