"""The interactive viewer (`dacoop view`): one simulation thread, a command queue, the browser panel.

`Viewer` puts the parts together. One thread owns the environment, the controller and all
their state. Every control of the panel (`Controls`, dacoop.viewer.panel), scene click and
hotkey only puts a command (a tuple ``(name, *args)``) on `Viewer.commands`; the simulation
thread drains the queue between steps, carrying each out (dacoop.viewer.commands), steps the
environment at the chosen speed, and hands each step's Frame to the `Renderer`
(dacoop.viewer.live), which draws at most 30 frames a second on its own thread. Viser runs
callbacks concurrently on a thread pool and pymunk is not thread-safe, so nothing else touches
the environment.

Between episodes the thread also applies what waits for "the next episode": a changed arena
file (`ArenaWatcher`), and it counts each finished episode (teleop episodes apart) and saves
it when recording (`EpisodeWriter`, on a thread of its own). Episodes play back to back: after
one ends the view holds for `ViewerConfig.end_pause_s`, then the next starts with the next seed.

    viewer = Viewer(ViewerConfig(port=8080)).start()
    print(viewer.url)   # open it in a browser
    viewer.commands.put(("pause",))
    viewer.close()
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
import traceback

import numpy as np

from dacoop.sim.arena import Arena, ArenaError, load_arena
from dacoop.sim.env import EVADER, PursuitEnv, Snapshot
from dacoop.viewer.commands import COMMANDS, allowed_dirs, save_dirs
from dacoop.viewer.live import Renderer, make_server, server_url, stop_server
from dacoop.viewer.panel import (
    NOBODY,
    Controls,
    Notices,
    WatchedEpisodes,
    agent_label,
    agent_options,
    controller_q_values,
    viewer_markdown,
)
from dacoop.viewer.recording import EpisodeWriter, Recording
from dacoop.viewer.scene import Frame
from dacoop.viewer.settings import CONTROLLER_NAMES, SPEEDS, ViewerConfig, build_controller, learned_controllers
from dacoop.viewer.teleop import Teleop
from dacoop.viewer.watch import ArenaWatcher

_MAX_FRAME_S = 1.0 / 30.0
"""At "max" speed, step this long between looks at the command queue."""


class Viewer:
    """The interactive viewer: `start()` it, open `url`, `close()` it.

    Its state (environment, controller, seed, speed, teleop, the arena file) belongs to the
    simulation thread: the commands (dacoop.viewer.commands) change it there, nothing else does.
    """

    def __init__(self, config: ViewerConfig = ViewerConfig()):
        self.config = config
        self.commands: queue.Queue = queue.Queue()
        self.learned, self.unavailable = learned_controllers(config)
        kind = config.controller or ("policy" if "policy" in self.learned else "apf")
        self.kind, self.eta, self.lam = kind, config.eta, config.lam
        self.controller, settings = self.controller_for(kind)
        arena = load_arena(config.arena)
        self.allowed_dirs, self.save_dirs = allowed_dirs(config), save_dirs(config)
        self.env = PursuitEnv(arena, config.n_pursuers, mode="eval", **settings)
        self.watcher = ArenaWatcher(config.arena)
        if config.speed not in SPEEDS:
            raise ValueError(f"speed must be one of {', '.join(SPEEDS)}, got {config.speed!r}")
        self.speed = config.speed
        self.seed = config.seed
        self.playing = True
        self.teleop: Teleop | None = None
        self.stats = WatchedEpisodes()
        self.episodes_started = 0
        self.pending_arena: Arena | None = None
        self.arena_error: str | None = None
        self.selected: int | None = None
        """The obstacle the arena editor works on (its index), if any."""
        self.edited = False
        """The running arena was edited in the browser since it was loaded or saved."""
        self.last_click: np.ndarray | None = None
        """The last clicked point of the floor: where the editor adds a box."""
        self.ended_s: float | None = None
        """When the episode ended (its last frame stays on screen); None while it runs."""
        self.due_s = 0.0
        """When the next step is due at the chosen speed."""
        self._frames: list[Frame] = []
        self._last_recording: Recording | None = None
        self._episode_teleop = False
        self.server = make_server(config.host, config.port, "dacoop viewer")
        self.notices = Notices(self.server)
        self.controls = Controls(self.server, self.commands, config, kind, self.unavailable, self.env.arena, self.env.n)
        self.renderer = Renderer(self.server, shown={"sensing": False},
                                 edit=lambda *command: self.commands.put(command))
        self.writer = EpisodeWriter(self.notices.show, self.controls.saved)
        self._sim = threading.Thread(target=self._run, name="dacoop-viewer-sim", daemon=True)

    @property
    def url(self) -> str:
        return server_url(self.server)

    def start(self) -> Viewer:
        """Start the first episode (here, before the simulation thread takes over) and the threads."""
        self.start_episode()
        self.writer.start()
        self._sim.start()
        return self

    def close(self) -> None:
        """Stop the simulation, finish writing recordings (up to 30 s), stop serving."""
        if self._sim.ident is not None:
            self.commands.put(("stop",))
            self._sim.join(timeout=5.0)
        self.writer.close()
        self.renderer.close()
        stop_server(self.server)

    def controller_for(self, kind: str):
        """(controller, its environment settings) for a CONTROLLER_NAMES key: a learned one as loaded, an APF
        with the current eta and lambda; ValueError for one that is unavailable."""
        if kind in self.learned:
            return self.learned[kind]
        if kind in self.unavailable:
            raise ValueError(f"{CONTROLLER_NAMES[kind]} is unavailable: {self.unavailable[kind]}")
        return build_controller(kind, self.config, self.eta, self.lam)

    # -- simulation thread ------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            try:
                command = self.commands.get(timeout=self._wait_s())
            except queue.Empty:
                command = None
            while command is not None:
                if command[0] == "stop":
                    return
                name, *args = command
                self._guard(COMMANDS[name], self, *args)
                try:
                    command = self.commands.get_nowait()
                except queue.Empty:
                    command = None
            self._guard(self._poll_arena)
            if not self._guard(self._advance):
                self.playing = False  # a step that fails would fail again at once: wait for the user

    def _guard(self, action, *args) -> bool:
        """Run one piece of simulation work; a failure is reported, the viewer goes on. False if it failed."""
        try:
            action(*args)
            return True
        except (ArenaError, ValueError) as error:
            self.notices.show("Cannot do that", str(error), color="red", replaces="command")
        except Exception as error:
            traceback.print_exc(file=sys.stderr)
            self.notices.show("Viewer error", f"{type(error).__name__}: {error}", color="red")
        return False

    def _wait_s(self) -> float:
        if self.ended_s is not None:
            return max(0.0, min(0.1, self.ended_s + self.end_pause_s() - time.monotonic())) if self.playing else 0.1
        if not self.playing:
            return 0.1
        if SPEEDS[self.speed] == math.inf:
            return 0.0
        return max(0.0, min(0.1, self.due_s - time.monotonic()))

    def end_pause_s(self) -> float:
        return 0.0 if SPEEDS[self.speed] == math.inf else self.config.end_pause_s

    def _advance(self) -> None:
        now = time.monotonic()
        if not self.playing:
            return
        if self.ended_s is not None:
            if now >= self.ended_s + self.end_pause_s():
                self.next_episode()
            return
        speed = SPEEDS[self.speed]
        if speed == math.inf:
            while time.monotonic() < now + _MAX_FRAME_S and self.ended_s is None:
                self.step()
            return
        interval = self.env.world.dt_s / speed
        if now - self.due_s > 0.5:  # fell behind (a slow step, a pause): do not race to catch up
            self.due_s = now
        while self.due_s <= now and self.ended_s is None:
            self.step()
            self.due_s += interval

    def step(self) -> None:
        overrides = None
        if self.teleop is not None:
            s = self._frames[-1].snapshot
            agent = self.teleop.agent
            position = s.evader_position if agent == EVADER else s.pursuer_positions[agent]
            overrides = {agent: self.teleop.override(position)}
            self._episode_teleop = True
        self.obs, _, terminated, truncated, info = self.controller.step(self.env, self.obs, overrides)
        self._publish()
        if terminated or truncated:
            self._end_episode(info["outcome"])

    # -- what the browsers show -------------------------------------------------------------

    def _frame(self, snapshot: Snapshot, q_values: np.ndarray | None) -> Frame:
        """The snapshot with the teleop marks as they are now."""
        teleop = self.teleop
        return Frame(snapshot, q_values, None if teleop is None else teleop.agent,
                     None if teleop is None or teleop.target is None else teleop.target.copy())

    def _publish(self) -> None:
        q = controller_q_values(self.controller, self.env.action_space)
        self._frames.append(self._frame(self.env.snapshot(), q))
        self.renderer.submit(self._frames[-1], self._panel_text())

    def republish(self) -> None:
        """Redraw the current state with the new teleop marks (the step's snapshot is unchanged)."""
        if self._frames:
            last = self._frames[-1]
            self._frames[-1] = self._frame(last.snapshot, last.q_values)
            self.renderer.submit(self._frames[-1], self._panel_text())

    def publish_panel(self) -> None:
        """Show changed panel text now, without a step (paused, or between episodes)."""
        if self._frames:
            self.renderer.submit(self._frames[-1], self._panel_text())

    def _panel_text(self) -> str:
        return viewer_markdown(self.controller, self.env.arena.name, self.seed, self.playing, self.speed, self.stats,
                               self.teleop, self.pending_arena is not None, self.arena_error)

    # -- episodes ---------------------------------------------------------------------------

    def start_episode(self) -> None:
        if self.pending_arena is not None:
            arena, self.pending_arena = self.pending_arena, None
            self.rebuild(arena, self.env.n if self.env.n <= arena.max_pursuers() else None)
            self.forget_edits()
            self.notices.show("Arena reloaded", f"{self.watcher.path}: {arena.name}, {len(arena.obstacles)} obstacles",
                              replaces="arena")
        self.obs, _ = self.env.reset(seed=self.seed)
        self.episodes_started += 1
        self._frames = []
        self._episode_teleop = False
        self.ended_s = None
        self.due_s = time.monotonic()
        if self.teleop is not None:
            self.take_over(self.teleop.agent)
        self._publish()

    def next_episode(self) -> None:
        self.seed += 1
        self.controls.seed.value = self.seed
        self.start_episode()

    def _end_episode(self, outcome: str) -> None:
        self.ended_s = time.monotonic()
        self.stats.add(outcome, self.env.step_count, self._episode_teleop)
        self._last_recording = self._recording(outcome)
        if self.config.record_dir:
            stem = f"episode-{self.episodes_started:04d}-seed{self.seed}"
            self.writer.save(self.config.record_dir, stem, self._last_recording)
        self.publish_panel()

    def _recording(self, outcome: str | None) -> Recording:
        info = {"controller": self.controller.name, "arena": self.env.arena.name, "n_pursuers": self.env.n,
                "seed": self.seed, "outcome": outcome, "teleop": self._episode_teleop}
        return Recording(list(self._frames), info)

    def episode_recording(self) -> Recording:
        """The running episode; the one that ended if the next has not stepped yet."""
        if len(self._frames) > 1 or self._last_recording is None:
            return self._recording(self.env.outcome)
        return self._last_recording

    def rebuild(self, arena: Arena, n: int | None, settings: dict | None = None) -> None:
        """A new environment: n None means the arena's default team; settings (action_space and
        observation, as controller_for gives them) None the current ones."""
        n = arena.default_pursuers if n is None else n
        arena.check_pursuers(n)
        settings = settings or {"action_space": self.env.action_space, "observation": self.env.observation}
        self.env = PursuitEnv(arena, n, mode="eval", **settings)
        self.controls.pursuers.max = arena.max_pursuers()
        self.controls.pursuers.value = n
        if self.teleop is not None and self.teleop.agent != EVADER and self.teleop.agent >= n:
            self.teleop = None
        self.controls.take.options = agent_options(self.env.n)
        self.controls.take.value = NOBODY if self.teleop is None else agent_label(self.teleop.agent)

    def forget_edits(self) -> None:
        """An arena from a file runs: the editor starts afresh on it."""
        self.selected, self.edited = None, False
        self.controls.show_obstacle(self.env.arena, None, False)

    def take_over(self, agent: int | str) -> None:
        """Teleop of the agent, starting along its heading."""
        s = self._frames[-1].snapshot if self._frames else self.env.snapshot()
        heading = s.evader_heading if agent == EVADER else s.pursuer_headings[agent]
        self.teleop = Teleop(agent, np.array(heading, dtype=float))

    def _poll_arena(self) -> None:
        update = self.watcher.poll()
        if update is None:
            return
        if update.arena is None:
            self.arena_error = update.error
            self.notices.show("Arena file error: still running the last good arena", update.error, color="red",
                              replaces="arena")
        else:
            fixed, self.arena_error = self.arena_error is not None, None
            self.pending_arena = None if update.arena == self.env.arena else update.arena
            if self.pending_arena is not None:
                self.notices.show("Arena file fixed" if fixed else "Arena file changed",
                                  f"{self.watcher.path}: reloads at the next episode", replaces="arena")
            elif fixed:
                self.notices.show("Arena file fixed", f"{self.watcher.path}: the same arena as the one running",
                                  replaces="arena")
        self.publish_panel()
