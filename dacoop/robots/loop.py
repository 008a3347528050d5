"""The real-time loop of `dacoop robots`: frames, tracking, the controller, commands, at 15 Hz.

`open_session(lab)` builds everything a lab file describes: a `CameraFeed` per camera, the
serial `LinkGroup`, a `RobotBackend`, a `PursuitEnv` on that backend (its step is the
lab's tick, 1 / loop_hz) and the controller (RECOMMENDED by default, the shipped policy
through the shield; APF where none ships). `Session.run()` plays one episode in real time:
each tick the controller decides from the tracked positions, the backend sends the headings
and waits for the next tick, the viewer (optional) gets a snapshot. `build_session` puts the
same backend, environment and Session on other feeds, links and clocks
(`dacoop.robots.virtual`: many episodes on a virtual clock).

Safety beyond the per-command rules of `dacoop.robots.backend`: whatever ends the run
(the episode's end, `request_stop()`, Ctrl-C, an exception anywhere in the loop, a viewer
that fails or whose browsers have all been gone for VIEWER_LOST_S, taking the e-stop button
with them) goes through one `finally` that sends Stop to every robot, twice, then closes
the link (which sends Stop again); the robots' 300 ms watchdog stops them if the host
itself dies. `interrupts_stop(session)` makes the first Ctrl-C (or SIGTERM) a clean stop at
the next tick; a second raises KeyboardInterrupt, which still passes through the finally.

Operator commands, safe to call from any thread (a viewer's callbacks):

- `session.estop()`: EStop to every robot at once, latched; the loop holds all still.
- `session.teleop(agent, heading)`: drive a pursuer (index) or "evader" along a heading
  vector; it stands still if no new teleop arrives within TELEOP_HOLD_S (key repeat keeps
  it moving). A zero vector stands still.
- `session.release(agent=None)`: hand an agent back to the controller; with no agent,
  every agent, and clear the e-stop and the safe-area holds too.
- `session.request_stop()`: end the run at the next tick.
"""

from __future__ import annotations

import contextlib
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator, Mapping, Sequence, TextIO

import numpy as np

from dacoop.control.controllers import ControllerSpec
from dacoop.control.endgame import EndgameParams
from dacoop.control.shield import ShieldParams
from dacoop.robots.backend import (
    CameraFeed,
    EstimateSource,
    RobotBackend,
    RobotCommands,
    SafetyLimits,
    link_counters,
    link_ports,
)
from dacoop.robots.camera import Frame, FrameSource, open_device, open_source, open_stream
from dacoop.robots.clock import REAL_CLOCK, Clock
from dacoop.robots.lab import SYNTHETIC, Lab
from dacoop.sim.env import EVADER, PursuitEnv
from dacoop.sim.params import WorldParams

TELEOP_HOLD_S = 0.5
VIEWER_LOST_S = 1.0
"""With a viewer whose browsers were all gone this long, the run stops (no e-stop button left)."""
FALLBACK_APF = ControllerSpec("apf", eta=0.15, lam=0.5)
RECOMMENDED = ControllerSpec("policy", policy="default", shield=True)
"""The default controller: what the sim-to-real report recommends (docs/robots.md)."""
PLANNER_TICK_SHARE = 0.2
"""Share of a tick the endgame planner may spend (the rest: tracking, policy, shield, link)."""
INTERRUPTED = "interrupted"


@dataclass
class RunResult:
    """How a run ended and how the loop kept time."""

    outcome: str
    """"success", "collision", "timeout" (the episode's), "interrupted", "stopped", "viewer lost" or "error"."""
    steps: int = 0
    duration_s: float = 0.0
    ticks: int = 0
    late_ticks: int = 0
    error: str | None = None

    @property
    def rate_hz(self) -> float:
        return self.ticks / self.duration_s if self.duration_s > 0 else 0.0


def layers_for(lab: Lab) -> tuple[ShieldParams, EndgameParams]:
    """The shield and endgame planner for real robots: the lab's shield margin, the planner's
    ways that much wider than the shield's as in simulation (so the shield lets them be), and
    the planner's work a step bounded by time to PLANNER_TICK_SHARE of a tick."""
    margin = lab.safety.shield_margin_m
    wider = EndgameParams().margin_m - ShieldParams().margin_m
    return ShieldParams(margin_m=margin), EndgameParams(margin_m=margin + wider,
                                                        step_budget_s=PLANNER_TICK_SHARE / lab.loop_hz)


def choose_controller(spec: ControllerSpec | None, layers: tuple[ShieldParams, EndgameParams],
                      out: TextIO | None = None):
    """(controller, the environment settings it needs: action_space and observation): spec's
    (with layers: its shield and endgame settings), or RECOMMENDED's, or APF with a note when
    no policy ships."""
    out = out or sys.stdout
    if spec is not None:
        return spec.build(*layers), spec.env_settings()
    try:
        return RECOMMENDED.build(*layers), RECOMMENDED.env_settings()
    except (ImportError, OSError, ValueError, RuntimeError) as error:
        print(f"note: no shipped DACOOP policy could be loaded ({type(error).__name__}: {error}); "
              f"using APF (eta {FALLBACK_APF.eta:g}, lambda {FALLBACK_APF.lam:g})", file=out)
        return FALLBACK_APF.build(), FALLBACK_APF.env_settings()


class Session:
    """One episode on the robots of a backend; see the module docstring for the commands."""

    def __init__(self, env: PursuitEnv, controller, backend: RobotBackend, *, lab: Lab | None = None,
                 view=None, evader_start: Sequence[float] | None = None, seed: int | None = None,
                 max_duration_s: float | None = None, startup_timeout_s: float = 10.0,
                 on_tick: Callable[[Session], None] | None = None):
        self.env, self.controller, self.backend, self.lab, self.view = env, controller, backend, lab, view
        self.evader_start, self.seed = evader_start, seed
        self.max_duration_s, self.startup_timeout_s, self.on_tick = max_duration_s, startup_timeout_s, on_tick
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._teleop: dict[int | str, tuple[np.ndarray, float]] = {}
        self._stop_reason: str | None = None
        self._stop_lock = threading.RLock()  # re-entrant: the SIGINT handler may interrupt a holder
        self.started_s: float | None = None
        self.result: RunResult | None = None
        self._viewer_seen_s: float | None = None

    # -- operator commands (any thread) -----------------------------------------------------

    def estop(self) -> None:
        self.backend.estop()

    def teleop(self, agent: int | str, heading: Sequence[float]) -> None:
        self._check_agent(agent)
        self._commands.put(("teleop", agent, np.asarray(heading, dtype=float).reshape(2)))

    def release(self, agent: int | str | None = None) -> None:
        if agent is not None:
            self._check_agent(agent)
        self._commands.put(("release", agent, None))

    def request_stop(self, reason: str = "stopped") -> None:
        with self._stop_lock:
            if self._stop_reason is None:
                self._stop_reason = reason

    def _stopping(self) -> bool:
        with self._stop_lock:
            return self._stop_reason is not None

    def _check_agent(self, agent: int | str) -> None:
        if agent != EVADER and not (isinstance(agent, (int, np.integer)) and 0 <= agent < self.env.n):
            raise ValueError(f"agent must be a pursuer index 0..{self.env.n - 1} or {EVADER!r}, got {agent!r}")

    # -- the loop ---------------------------------------------------------------------------

    @property
    def elapsed_s(self) -> float:
        return 0.0 if self.started_s is None else self.backend.clock.now() - self.started_s

    def run(self) -> RunResult:
        """Play one episode on the backend's clock; every robot is stopped however it ends."""
        env, backend = self.env, self.backend
        result = RunResult("error")
        try:
            options = backend.start_options(self.evader_start, self.startup_timeout_s, self._stopping)
            if options is not None:
                obs, _ = env.reset(seed=self.seed, options=options)
                self.started_s = backend.clock.now()
            while True:
                with self._stop_lock:
                    reason = self._stop_reason
                if reason is None and self.max_duration_s is not None and self.elapsed_s >= self.max_duration_s:
                    reason = "stopped"
                if reason is not None:
                    result.outcome = reason
                    break
                overrides = self._overrides()
                backend.manual = frozenset(overrides)
                obs, _, terminated, truncated, info = self.controller.step(env, obs, overrides or None)
                self._publish()
                if self.on_tick is not None:
                    self.on_tick(self)
                if terminated or truncated:
                    result.outcome = info["outcome"]
                    break
        except KeyboardInterrupt:
            result.outcome = INTERRUPTED
        except BaseException as error:
            result.error = f"{type(error).__name__}: {error}"
            raise
        finally:
            backend.stop_all()
            result.steps = getattr(env, "step_count", 0)
            result.duration_s = self.elapsed_s
            result.ticks, result.late_ticks = backend.ticks, backend.late_ticks
            self.result = result
        return result

    def _overrides(self) -> dict:
        now = self.backend.clock.now()
        while True:
            try:
                kind, agent, heading = self._commands.get_nowait()
            except queue.Empty:
                break
            if kind == "teleop":
                self._teleop[agent] = (heading, now)
            elif agent is None:
                self._teleop.clear()
                self.backend.release()
            else:
                self._teleop.pop(agent, None)
        return {agent: (heading if now - since <= TELEOP_HOLD_S else np.zeros(2))
                for agent, (heading, since) in self._teleop.items()}

    def _publish(self) -> None:
        if self.view is None:
            return
        try:
            clients = getattr(self.view, "client_count", None)
            now = self.backend.clock.now()
            if clients:
                self._viewer_seen_s = now
            elif self._viewer_seen_s is not None and now - self._viewer_seen_s > VIEWER_LOST_S:
                raise ConnectionError(f"no browser connected for {VIEWER_LOST_S:g} s")
            if self.view.wants_frame():
                # Markdown: two spaces before a line break keep the lines apart.
                self.view.publish(self.env.snapshot(), self.status_text().replace("\n", "  \n"))
        except Exception as error:  # the operator can no longer see or e-stop: end the run
            print(f"viewer lost ({type(error).__name__}: {error}); stopping the robots", file=sys.stderr)
            self.request_stop("viewer lost")

    def status_text(self) -> str:
        """Per robot: tracking age, link and robot state, hold reason; then the loop's rate."""
        backend = self.backend
        names = {r.robot_id: r.name for r in self.lab.agents()} if self.lab else {}
        lines = []
        for status in backend.statuses():
            rid = status.robot_id
            age = "never seen" if math.isinf(status.unseen_s) else f"{1000 * status.unseen_s:.0f} ms"
            link = robot = "?"
            if hasattr(backend.link, "link"):
                link = backend.link.link(rid).state.value
                report = backend.link.telemetry(rid)
                robot = report.telemetry.state.name.lower() if report else "silent"
            lines.append(f"{names.get(rid, rid)} (id {rid}): tag {age}, link {link}, robot {robot}, "
                         f"{status.hold or 'ok'}")
        elapsed = self.elapsed_s
        rate = backend.ticks / elapsed if elapsed > 0 else 0.0
        lines.append(f"loop {rate:.1f} Hz, {backend.late_ticks} late ticks" + (", E-STOP" if backend.estopped else ""))
        return "\n".join(lines)

    def counters(self) -> dict:
        """Frames per camera, commands and bad frames on the link, and timing, for reports."""
        backend = self.backend
        feeds = [f.status() for f in backend.feeds if hasattr(f, "status")]
        detect = [ms for f in feeds for ms in f.detect_ms]
        latency = np.array(backend.latencies_s) * 1000.0
        out = {
            "frames": {f.name: f.frames for f in feeds},
            "camera_restarts": {f.name: f.restarts for f in feeds},
            "detection_ms_per_frame": _summary(detect),
            "latency_ms": _summary(latency.tolist()),
            "late_ticks": backend.late_ticks,
            "max_command_gap_ms": round(1000 * backend.max_gap_s, 1),
        }
        if hasattr(backend.link, "link"):
            out.update(link_counters(backend.link, [r.robot_id for r in backend.robots]))
        return out


def _summary(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values)
    return {"median": round(float(np.median(v)), 2), "mean": round(float(v.mean()), 2),
            "p95": round(float(np.percentile(v, 95)), 2), "max": round(float(v.max()), 2), "count": int(v.size)}


@contextlib.contextmanager
def interrupts_stop(session: Session) -> Iterator[None]:
    """First SIGINT or SIGTERM: stop at the next tick; a second SIGINT raises KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum, frame):
        if signum == signal.SIGINT and session._stopping():
            raise KeyboardInterrupt
        session.request_stop(INTERRUPTED)

    old = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class ReplaySource(FrameSource):
    """A recording or video file played in real time: capture times moved to the clock at open."""

    def __init__(self, source: FrameSource, clock: Callable[[], float] = time.monotonic):
        super().__init__(source.name)
        self._source, self._clock = source, clock
        self._offset: float | None = None

    def _read(self) -> Frame | None:
        frame = self._source.read()
        if frame is None:
            return None
        if self._offset is None:
            self._offset = self._clock() - frame.capture_time_s
        due = frame.capture_time_s + self._offset
        time.sleep(max(0.0, due - self._clock()))
        return Frame(frame.image, due, frame.index)

    def _close(self) -> None:
        self._source.close()


def camera_opener(camera, loop_hz: float) -> Callable[[], FrameSource]:
    """How to open a lab camera that is not synthetic (device index, stream URL, file)."""
    source, model = camera.source, camera.camera_model()
    if source == SYNTHETIC:
        raise ValueError(f'camera {camera.name!r} is "{SYNTHETIC}": only `dacoop robots --simulate` renders it')
    if isinstance(source, int):
        return lambda: open_device(source, model.width, model.height, loop_hz, latency_s=camera.latency_s)
    if "://" in source:
        return lambda: open_stream(source, latency_s=camera.latency_s)
    return lambda: ReplaySource(open_source(source))


def open_session(lab: Lab, *, controller_spec: ControllerSpec | None = None, controller=None, settings=None,
                 sources: Mapping[str, Callable[[], FrameSource]] | None = None,
                 ports: Mapping[str, str] | None = None, view=None, seed: int | None = None,
                 max_duration_s: float | None = None, observer=None,
                 on_tick: Callable[[Session], None] | None = None, out: TextIO | None = None) -> Session:
    """A Session for the lab: feeds started, link opened, env and controller built.

    sources: camera name -> opener, replacing the lab's (the simulation's synthetic cameras);
    ports: lab port -> the port to open instead (the simulation's pseudo-terminals).
    Close it with `session.backend.close()` (run_lab does).
    """
    from dacoop.robots.link import LinkGroup

    if controller is None:
        controller, settings = choose_controller(controller_spec, layers_for(lab), out)
    robots = [r.robot_tag() for r in lab.agents()]
    references = [t.reference_tag() for t in lab.reference_tags]
    feeds = []
    link = None
    try:
        for camera in lab.cameras:
            opener = (sources or {}).get(camera.name) or camera_opener(camera, lab.loop_hz)
            feeds.append(CameraFeed(camera.name, opener, camera.camera_model(), robots, references).start())
        ports = ports or {}
        link = LinkGroup(link_ports((ports.get(r.port, r.port), r.robot_id) for r in lab.agents()))
        session = build_session(lab, feeds, link, controller, settings, view=view, seed=seed,
                                max_duration_s=max_duration_s, observer=observer, on_tick=on_tick)
    except BaseException:
        for feed in feeds:
            feed.close()
        if link is not None:
            link.close()
        raise
    if view is not None and hasattr(view, "add_operator_controls"):
        view.add_operator_controls(session.env.n, session.estop, session.teleop, session.release)
    return session


def build_session(lab: Lab, feeds: Sequence[EstimateSource], link: RobotCommands, controller,
                  settings: Mapping[str, str], *,
                  clock: Clock = REAL_CLOCK, view=None, seed: int | None = None,
                  max_duration_s: float | None = None, observer=None,
                  on_tick: Callable[[Session], None] | None = None, turn_aware: bool = False) -> Session:
    """The backend, environment and Session of a lab over these camera feeds and this link, on
    this clock (open_session's real ones, or `dacoop.robots.virtual`'s); settings are the
    environment's that the controller needs (ControllerSpec.env_settings)."""
    s = lab.safety
    limits = SafetyLimits(s.tag_lost_s, s.safe_margin_m, s.max_speed_mps, s.contact_margin_m)
    robots = [r.robot_tag() for r in lab.agents()]
    backend = RobotBackend(lab.arena_model, robots, link, feeds, simulated_evader=lab.evader_robot() is None,
                           limits=limits, clock=clock, observer=observer, turn_aware=turn_aware)
    world = WorldParams(dt_s=1.0 / lab.loop_hz, max_steps=round(lab.time_limit_s * lab.loop_hz))
    env = PursuitEnv(lab.arena_model, len(lab.pursuers()), mode="eval", world=world, backend=backend, **settings)
    evader_start = lab.simulated_evader.start_m if lab.simulated_evader else None
    return Session(env, controller, backend, lab=lab, view=view, evader_start=evader_start, seed=seed,
                   max_duration_s=max_duration_s, startup_timeout_s=s.startup_timeout_s, on_tick=on_tick)


def run_session(session: Session) -> RunResult:
    """Run with Ctrl-C as a clean stop, then close the backend (feeds, link) whatever happens."""
    try:
        with interrupts_stop(session):
            return session.run()
    finally:
        session.backend.close()
