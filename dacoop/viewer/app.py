"""The interactive viewer (`dacoop view`): one simulation thread, a command queue, the browser GUI.

One thread owns the environment, the controller and all their state. Every GUI callback,
scene click and hotkey only puts a command (a tuple ``(name, *args)``) on `Viewer.commands`;
the simulation thread drains the queue between steps, steps the environment at the chosen
speed, and hands each step's Frame to the `Renderer`, which draws at most 30 frames a second
on its own thread. Viser runs callbacks concurrently on a thread pool and pymunk is not
thread-safe, so nothing else touches the environment.

Between episodes the thread also applies what waits for "the next episode": a changed arena
file (`ArenaWatcher`), and it counts each finished episode (teleop episodes apart) and saves
it when recording. Episodes play back to back: after one ends the view holds for
`ViewerConfig.end_pause_s`, then the next starts with the next seed.

    viewer = Viewer(ViewerConfig(port=8080)).start()
    print(viewer.url)   # open it in a browser
    viewer.commands.put(("pause",))
    viewer.close()
"""

from __future__ import annotations

import dataclasses
import math
import queue
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from dacoop.control.controllers import ControllerSpec
from dacoop.sim.arena import Arena, ArenaError, load_arena, shipped_arenas
from dacoop.sim.env import EVADER, PursuitEnv
from dacoop.viewer.live import Renderer, make_server, server_url, stop_server
from dacoop.viewer.panel import WatchedEpisodes
from dacoop.viewer.recording import Recording, save_episode
from dacoop.viewer.scene import Frame
from dacoop.viewer.settings import CONTROLLER_NAMES, SPEEDS, ViewerConfig
from dacoop.viewer.teleop import HOTKEYS, Teleop, click_point
from dacoop.viewer.watch import ArenaWatcher, arena_file

NOBODY = "nobody"
ARENA_FILE = "(the file below)"
_MAX_FRAME_S = 1.0 / 30.0
"""At "max" speed, step this long between looks at the command queue."""


def build_controller(kind: str, config: ViewerConfig, eta: float, lam: float):
    """(controller, env action space) for a CONTROLLER_NAMES key; learned kinds may raise anything."""
    if kind in ("apf", "modified-apf"):
        return ControllerSpec(kind=kind, eta=eta, lam=lam).build(), "dacoop"
    if kind not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
    spec = ControllerSpec(kind="policy", policy=config.policy if kind == "policy" else config.d3qn_policy,
                          shield=config.shield, endgame=config.endgame)
    controller, action_space = spec.build(), spec.action_space()
    wanted = "dacoop" if kind == "policy" else "heading"
    if action_space != wanted:
        raise ValueError(f"checkpoint {spec.policy!r} acts in the {action_space!r} action space, "
                         f"{CONTROLLER_NAMES[kind]} needs {wanted!r}")
    return controller, action_space


def _learned_controllers(config: ViewerConfig) -> tuple[dict, dict[str, str]]:
    """The learned controllers that load, and why each other one does not."""
    built, unavailable = {}, {}
    for kind in ("policy", "d3qn"):
        try:
            built[kind] = build_controller(kind, config, config.eta, config.lam)
        except Exception as error:  # a missing module, file or a mismatched checkpoint alike
            unavailable[kind] = f"{type(error).__name__}: {error}"
    return built, unavailable


def _allowed_dirs(config: ViewerConfig) -> tuple[Path, ...]:
    """The folders the browser's arena box may load .json files from: the shipped arenas',
    the folder of the arena the viewer was started with, and config.allow_dirs."""
    folders = [*config.allow_dirs]
    if config.arena not in shipped_arenas():
        folders.append(Path(config.arena).parent)
    shipped = arena_file(shipped_arenas()[0]) if shipped_arenas() else None
    if shipped is not None:
        folders.append(shipped.parent)
    return tuple(Path(folder).resolve() for folder in folders)


class Viewer:
    """The interactive viewer: `start()` it, open `url`, `close()` it."""

    def __init__(self, config: ViewerConfig = ViewerConfig()):
        self.config = config
        self.commands: queue.Queue = queue.Queue()
        self._learned, self.unavailable = _learned_controllers(config)
        kind = config.controller or ("policy" if "policy" in self._learned else "apf")
        if kind in self.unavailable:
            raise ValueError(f"{CONTROLLER_NAMES[kind]} is unavailable: {self.unavailable[kind]}")
        self.kind, self.eta, self.lam = kind, config.eta, config.lam
        self.controller, action_space = self._controller(kind)
        self.arena_source: str = config.arena
        arena = load_arena(config.arena)
        self.allowed_dirs = _allowed_dirs(config)
        self.env = PursuitEnv(arena, config.n_pursuers, mode="eval", action_space=action_space)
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
        self.saved: list[Path] = []
        self._frames: list[Frame] = []
        self._last_recording: Recording | None = None
        self._episode_teleop = False
        self._ended_s: float | None = None
        self._due_s = 0.0
        self._writes: queue.Queue = queue.Queue()
        self._notices: dict[str, list] = {}
        self.server = make_server(config.host, config.port, "dacoop viewer")
        self._build_gui()
        self.renderer = Renderer(self.server, shown={"sensing": False})
        self._sim = threading.Thread(target=self._run, name="dacoop-viewer-sim", daemon=True)
        self._writer = threading.Thread(target=self._write_recordings, name="dacoop-viewer-writer", daemon=True)

    @property
    def url(self) -> str:
        return server_url(self.server)

    def start(self) -> Viewer:
        """Start the first episode (here, before the simulation thread takes over) and the threads."""
        self._start_episode()
        self._writer.start()
        self._sim.start()
        return self

    def close(self) -> None:
        """Stop the simulation, finish writing recordings (up to 30 s), stop serving."""
        if self._sim.ident is not None:
            self.commands.put(("stop",))
            self._sim.join(timeout=5.0)
        if self._writer.ident is not None:
            self._writes.put(None)
            self._writer.join(timeout=30.0)
        self.renderer.close()
        stop_server(self.server)

    def _controller(self, kind: str):
        if kind in self._learned:
            return self._learned[kind]
        if kind in self.unavailable:
            raise ValueError(f"{CONTROLLER_NAMES[kind]} is unavailable: {self.unavailable[kind]}")
        return build_controller(kind, self.config, self.eta, self.lam)

    # -- GUI: every callback only queues a command ------------------------------------------

    def _put(self, *command) -> None:
        self.commands.put(command)

    def _on_input(self, handle, name: str, convert=lambda v: v) -> None:
        """Queue (name, value) when a user changes the input; values the simulation sets are not echoed."""
        handle.on_update(lambda event: event.client is not None and self._put(name, convert(event.target.value)))

    def _build_gui(self) -> None:
        gui, config = self.server.gui, self.config
        with gui.add_folder("Run", order=1):
            run = gui.add_button_group("", ("Play", "Pause", "Step", "Reset"))
            run.on_click(lambda event: self._put(event.target.value.lower()))
            self.gui_speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value=self.speed)
            self._on_input(self.gui_speed, "speed")
            self.gui_seed = gui.add_number("Seed", int(self.seed), step=1, min=0)
            self._on_input(self.gui_seed, "seed", int)
        with gui.add_folder("Setup", order=3):
            options = [CONTROLLER_NAMES[k] for k in CONTROLLER_NAMES if k not in self.unavailable]
            self.gui_controller = gui.add_dropdown("Controller", options, initial_value=CONTROLLER_NAMES[self.kind])
            by_label = {label: kind for kind, label in CONTROLLER_NAMES.items()}
            self._on_input(self.gui_controller, "controller", by_label.__getitem__)
            apf = self.kind in ("apf", "modified-apf")
            self.gui_eta = gui.add_number("η (eta)", self.eta, step=0.01, min=0.0, visible=apf)
            self._on_input(self.gui_eta, "eta", float)
            self.gui_lam = gui.add_number("λ (lambda, m)", self.lam, step=0.01, min=0.0, visible=apf)
            self._on_input(self.gui_lam, "lambda", float)
            self.gui_shield = gui.add_checkbox("Safety shield", config.shield, visible=not apf,
                                               hint="the policy takes its best action that is safe one step ahead "
                                                    "(not part of DACOOP)")
            self._on_input(self.gui_shield, "shield", bool)
            self.gui_endgame = gui.add_checkbox("Endgame planner", config.endgame, visible=not apf,
                                                hint="once the evader stands still, the pursuers still hunting "
                                                     "follow a planned way onto the capture ring, through the "
                                                     "shield (not part of DACOOP)")
            self._on_input(self.gui_endgame, "endgame", bool)
            if self.unavailable:
                gui.add_markdown("\n\n".join(f"*{CONTROLLER_NAMES[k]} unavailable:* {reason}"
                                             for k, reason in self.unavailable.items()))
            arena = self.env.arena
            self.gui_pursuers = gui.add_slider("Pursuers", 1, arena.max_pursuers(), 1, self.env.n)
            self._on_input(self.gui_pursuers, "pursuers", int)
            names = shipped_arenas()
            shipped = self.arena_source in names
            self.gui_arena = gui.add_dropdown("Arena", (*names, ARENA_FILE),
                                              initial_value=self.arena_source if shipped else ARENA_FILE)
            self.gui_arena.on_update(lambda event: event.client is not None and self._put(
                "arena", self.gui_arena_path.value.strip() if event.target.value == ARENA_FILE else event.target.value))
            self.gui_arena_path = gui.add_text("Arena file", "" if shipped else self.arena_source)
            load = gui.add_button("Load arena file")
            load.on_click(lambda _: self._put("arena", self.gui_arena_path.value.strip()))
        with gui.add_folder("Teleop", order=4):
            self.gui_take = gui.add_dropdown("Take over", self._agent_options())
            self._on_input(self.gui_take, "take")
            gui.add_button("Release").on_click(lambda _: self._put("take", NOBODY))
            gui.add_markdown(f"Click in the arena: the agent drives to that point. "
                             f"**{HOTKEYS['left']}** / **{HOTKEYS['right']}** turn left / right, "
                             f"**{HOTKEYS['stop_go']}** stops or goes.")
        for sense, key, label in ((+1, "left", "turn left"), (-1, "right", "turn right")):
            gui.add_command(f"Teleop: {label}", hotkey=HOTKEYS[key]).on_trigger(
                lambda _, sense=sense: self._put("turn", sense))
        gui.add_command("Teleop: stop / go", hotkey=HOTKEYS["stop_go"]).on_trigger(lambda _: self._put("stop_go"))

        @self.server.scene.on_click()
        def _(event) -> None:
            point = click_point(event.ray_origin, event.ray_direction)
            if point is not None:
                self._put("click", point)

        with gui.add_folder("Record", order=5):
            gui.add_button("Save episode").on_click(lambda event: self._put("save", event.client_id))
            self.gui_saved = gui.add_markdown(
                f"Every episode is saved to `{config.record_dir}`." if config.record_dir
                else "Saves the current episode (or the last one, just after it ended).")

    def _agent_options(self) -> tuple[str, ...]:
        return (NOBODY, *(f"pursuer {i}" for i in range(self.env.n)), EVADER)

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
                self._handle(command)
                try:
                    command = self.commands.get_nowait()
                except queue.Empty:
                    command = None
            self._guard(self._poll_arena)
            if not self._guard(self._advance):
                self.playing = False  # a step that fails would fail again at once: wait for the user

    def _handle(self, command: tuple) -> None:
        name, *args = command
        self._guard(getattr(self, f"_cmd_{name}"), *args)

    def _guard(self, action, *args) -> bool:
        """Run one piece of simulation work; a failure is reported, the viewer goes on. False if it failed."""
        try:
            action(*args)
            return True
        except (ArenaError, ValueError) as error:
            self._notify("Cannot do that", str(error), color="red")
        except Exception as error:
            traceback.print_exc(file=sys.stderr)
            self._notify("Viewer error", f"{type(error).__name__}: {error}", color="red")
        return False

    def _notify(self, title: str, body: str, client_id: int | None = None, color: str | None = None,
                replaces: str | None = None) -> None:
        """A notice in the browsers (or one client's) and on the terminal; one with `replaces`
        set takes the place of the last notice of that key (a fixed file's clears the error)."""
        print(f"dacoop view: {title}: {body}", file=sys.stderr, flush=True)
        if replaces is not None:
            for handle in self._notices.pop(replaces, []):
                handle.remove()
        clients = self.server.get_clients()
        handles = [client.add_notification(title, body, color=color, auto_close_seconds=None if color == "red" else 6.0)
                   for cid, client in clients.items() if client_id is None or cid == client_id]
        if replaces is not None:
            self._notices[replaces] = handles

    def _wait_s(self) -> float:
        if self._ended_s is not None:
            return max(0.0, min(0.1, self._ended_s + self._end_pause_s() - time.monotonic())) if self.playing else 0.1
        if not self.playing:
            return 0.1
        if SPEEDS[self.speed] == math.inf:
            return 0.0
        return max(0.0, min(0.1, self._due_s - time.monotonic()))

    def _end_pause_s(self) -> float:
        return 0.0 if SPEEDS[self.speed] == math.inf else self.config.end_pause_s

    def _advance(self) -> None:
        now = time.monotonic()
        if not self.playing:
            return
        if self._ended_s is not None:
            if now >= self._ended_s + self._end_pause_s():
                self._next_episode()
            return
        speed = SPEEDS[self.speed]
        if speed == math.inf:
            while time.monotonic() < now + _MAX_FRAME_S and self._ended_s is None:
                self._step()
            return
        interval = self.env.world.dt_s / speed
        if now - self._due_s > 0.5:  # fell behind (a slow step, a pause): do not race to catch up
            self._due_s = now
        while self._due_s <= now and self._ended_s is None:
            self._step()
            self._due_s += interval

    def _step(self) -> None:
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

    def _q_values(self) -> np.ndarray | None:
        """The learned policy's last Q-values over the (eta, lambda) pairs; None for other controllers."""
        if self.env.action_space != "dacoop":
            return None  # a heading policy's 24 values are no (eta, lambda) grid
        q = getattr(self.controller, "last_q_values", None)
        if q is None:
            q = getattr(self.controller, "q_values", None)  # dacoop.control.policy.PolicyController's name for them
        return None if q is None else np.array(q, dtype=float)

    def _publish(self) -> None:
        q = self._q_values()
        teleop = self.teleop
        frame = Frame(self.env.snapshot(), q, None if teleop is None else teleop.agent,
                      None if teleop is None or teleop.target is None else teleop.target.copy())
        self._frames.append(frame)
        self.renderer.submit(frame, self._panel_text())

    def _panel_text(self) -> str:
        state = "playing" if self.playing else "paused"
        lines = [f"**{self.controller.name}** on **{self.env.arena.name}**, seed {self.seed}, "
                 f"{state} at {self.speed}  ", self.stats.summary_markdown()]
        shielded = getattr(self.controller, "shielded", None)
        planned = getattr(self.controller, "planned", ())
        if planned:
            lines.append("  \n**endgame**: " + ", ".join(f"P{i}" for i in planned) + " on the planned way in")
        kept = [] if shielded is None else [i for i in np.flatnonzero(shielded) if i not in planned]
        if kept:
            lines.append("  \n**shield**: kept " + ", ".join(f"P{i}" for i in kept) + " off the greedy action")
        if self.teleop is not None:
            lines.append(f"  \n**teleop**: {self._agent_label(self.teleop.agent)} "
                         f"({'moving' if self.teleop.moving else 'stopped'})")
        if self.pending_arena is not None:
            lines.append("  \n*arena file changed: reloads at the next episode*")
        if self.arena_error:
            lines.append("  \n**arena file error** (still running the last good arena):\n\n```\n"
                         + self.arena_error + "\n```")
        return "\n".join(lines)

    @staticmethod
    def _agent_label(agent) -> str:
        return EVADER if agent == EVADER else f"pursuer {agent}"

    def _start_episode(self) -> None:
        if self.pending_arena is not None:
            arena, self.pending_arena = self.pending_arena, None
            self._rebuild(arena, self.env.n if self.env.n <= arena.max_pursuers() else None)
            self._notify("Arena reloaded", f"{self.watcher.path}: {arena.name}, {len(arena.obstacles)} obstacles",
                         replaces="arena")
        self.obs, _ = self.env.reset(seed=self.seed)
        self.episodes_started += 1
        self._frames = []
        self._episode_teleop = False
        self._ended_s = None
        self._due_s = time.monotonic()
        if self.teleop is not None:
            self._take(self.teleop.agent)
        self._publish()

    def _next_episode(self) -> None:
        self.seed += 1
        self.gui_seed.value = self.seed
        self._start_episode()

    def _end_episode(self, outcome: str) -> None:
        self._ended_s = time.monotonic()
        self.stats.add(outcome, self.env.step_count, self._episode_teleop)
        self._last_recording = self._recording(outcome)
        if self.config.record_dir:
            stem = f"episode-{self.episodes_started:04d}-seed{self.seed}"
            self._writes.put((self.config.record_dir, stem, self._last_recording, None))
        self._publish_panel()

    def _recording(self, outcome: str | None) -> Recording:
        info = {"controller": self.controller.name, "arena": self.env.arena.name, "n_pursuers": self.env.n,
                "seed": self.seed, "outcome": outcome, "teleop": self._episode_teleop}
        return Recording(list(self._frames), info)

    def _publish_panel(self) -> None:
        """Show changed panel text now, without a step (paused, or between episodes)."""
        if self._frames:
            self.renderer.submit(self._frames[-1], self._panel_text())

    def _rebuild(self, arena: Arena, n: int | None, action_space: str | None = None) -> None:
        """A new environment: n None means the arena's default team, action_space None the current one."""
        n = arena.default_pursuers if n is None else n
        arena.check_pursuers(n)
        self.env = PursuitEnv(arena, n, mode="eval", action_space=action_space or self.env.action_space)
        self.gui_pursuers.max = arena.max_pursuers()
        self.gui_pursuers.value = n
        if self.teleop is not None and self.teleop.agent != EVADER and self.teleop.agent >= n:
            self.teleop = None
        self.gui_take.options = self._agent_options()
        self.gui_take.value = NOBODY if self.teleop is None else self._agent_label(self.teleop.agent)

    def _poll_arena(self) -> None:
        update = self.watcher.poll()
        if update is None:
            return
        if update.arena is None:
            self.arena_error = update.error
            self._notify("Arena file error: still running the last good arena", update.error, color="red",
                         replaces="arena")
        else:
            fixed, self.arena_error = self.arena_error is not None, None
            self.pending_arena = None if update.arena == self.env.arena else update.arena
            if self.pending_arena is not None:
                self._notify("Arena file fixed" if fixed else "Arena file changed",
                             f"{self.watcher.path}: reloads at the next episode", replaces="arena")
            elif fixed:
                self._notify("Arena file fixed", f"{self.watcher.path}: the same arena as the one running",
                             replaces="arena")
        self._publish_panel()

    def _write_recordings(self) -> None:
        while (job := self._writes.get()) is not None:
            directory, stem, recording, client_id = job
            try:
                paths = save_episode(directory, stem, recording)
            except Exception as error:  # a full disk or a bad directory must not stop the viewer
                self._notify("Could not save the episode", f"{type(error).__name__}: {error}", client_id, "red")
                continue
            self.saved.extend(paths)
            if client_id is not None:
                self._notify("Episode saved", "\n".join(str(p) for p in paths), client_id)
            self.gui_saved.content = "Last saved: " + ", ".join(f"`{p}`" for p in paths)

    # -- commands ----------------------------------------------------------------------------

    def _cmd_play(self) -> None:
        self.playing = True
        self._due_s = time.monotonic()
        if self._ended_s is not None:
            self._ended_s = time.monotonic() - self._end_pause_s()
        self._publish_panel()

    def _cmd_pause(self) -> None:
        self.playing = False
        self._publish_panel()

    def _cmd_step(self) -> None:
        self.playing = False
        if self._ended_s is not None:
            self._next_episode()
        else:
            self._step()

    def _cmd_reset(self) -> None:
        self._start_episode()

    def _cmd_speed(self, label: str) -> None:
        if label not in SPEEDS:
            raise ValueError(f"speed must be one of {', '.join(SPEEDS)}, got {label!r}")
        self.speed = label
        self._due_s = time.monotonic()
        self._publish_panel()

    def _cmd_seed(self, seed: int) -> None:
        self.seed = int(seed)
        self._start_episode()

    def _cmd_controller(self, kind: str) -> None:
        controller, action_space = self._controller(kind)
        self.kind, self.controller = kind, controller
        self.gui_eta.visible = self.gui_lam.visible = kind in ("apf", "modified-apf")
        self.gui_shield.visible = self.gui_endgame.visible = kind not in ("apf", "modified-apf")
        if action_space != self.env.action_space:
            self._rebuild(self.env.arena, self.env.n, action_space)
        self._start_episode()

    def _cmd_shield(self, on: bool) -> None:
        """Turn the shield on or off for the learned controllers, from this step on."""
        self._rebuild_learned(shield=on)

    def _cmd_endgame(self, on: bool) -> None:
        """Turn the endgame planner on or off for the learned controllers, from this step on."""
        self._rebuild_learned(endgame=on)

    def _rebuild_learned(self, **changes) -> None:
        self.config = dataclasses.replace(self.config, **changes)
        self._learned = {kind: build_controller(kind, self.config, self.eta, self.lam) for kind in self._learned}
        if self.kind in self._learned:
            self.controller, _ = self._learned[self.kind]
        self._publish_panel()

    def _cmd_eta(self, eta: float) -> None:
        self.eta = eta
        if self.kind in ("apf", "modified-apf"):
            self.controller, _ = self._controller(self.kind)
        self._publish_panel()

    def _cmd_lambda(self, lam: float) -> None:
        self.lam = lam
        if self.kind in ("apf", "modified-apf"):
            self.controller, _ = self._controller(self.kind)
        self._publish_panel()

    def _cmd_pursuers(self, n: int) -> None:
        if n != self.env.n:
            try:
                self._rebuild(self.env.arena, n)
            except ValueError:
                self.gui_pursuers.value = self.env.n
                raise
            self._start_episode()

    def _cmd_arena(self, source: str) -> None:
        if not source:
            raise ValueError("type the path of an arena JSON file first")
        if source not in shipped_arenas() and not self._allowed(source):
            # The same words whatever the file is (missing, a device, a secret): a browser,
            # possibly on another machine, learns nothing about the server's files.
            raise ValueError(f"{source!r} is not an arena this viewer may open: name a shipped arena, or a .json "
                             f"file in a folder the viewer was started with (--arena's folder, --allow-dir)")
        arena = load_arena(source)
        self.arena_source, self.watcher = source, ArenaWatcher(source)
        self.pending_arena, self.arena_error = None, None
        self._rebuild(arena, self.env.n if self.env.n <= arena.max_pursuers() else None)
        if source in shipped_arenas():
            self.gui_arena.value = source
        else:
            self.gui_arena.value, self.gui_arena_path.value = ARENA_FILE, source
        self._start_episode()

    def _allowed(self, source: str) -> bool:
        """Whether source names a .json file in an allowed folder (links followed, so a link
        there cannot lead elsewhere)."""
        try:
            path = Path(source).resolve()
        except (OSError, ValueError, RuntimeError):  # a NUL, a loop of links
            return False
        return path.suffix == ".json" and any(path.is_relative_to(folder) for folder in self.allowed_dirs)

    def _take(self, agent) -> None:
        s = self._frames[-1].snapshot if self._frames else self.env.snapshot()
        heading = s.evader_heading if agent == EVADER else s.pursuer_headings[agent]
        self.teleop = Teleop(agent, np.array(heading, dtype=float))

    def _cmd_take(self, label: str) -> None:
        if label == NOBODY:
            self.teleop = None
            self.gui_take.value = NOBODY
        else:
            agent = EVADER if label == EVADER else int(label.split()[-1])
            if agent != EVADER and not 0 <= agent < self.env.n:
                raise ValueError(f"there is no {label} in a team of {self.env.n}")
            self._take(agent)
            self.gui_take.value = label
        self._republish()

    def _republish(self) -> None:
        """Redraw the current state with the new teleop marks (the step's snapshot is unchanged)."""
        if self._frames:
            last = self._frames[-1]
            teleop = self.teleop
            self._frames[-1] = Frame(last.snapshot, last.q_values, None if teleop is None else teleop.agent,
                                     None if teleop is None or teleop.target is None else teleop.target.copy())
            self.renderer.submit(self._frames[-1], self._panel_text())

    def _cmd_click(self, point: np.ndarray) -> None:
        if self.teleop is not None:
            self.teleop.steer_to(point)
            self._republish()

    def _cmd_turn(self, sense: int) -> None:
        if self.teleop is not None:
            self.teleop.turn(sense)
            self._republish()

    def _cmd_stop_go(self) -> None:
        if self.teleop is not None:
            self.teleop.toggle()
            self._republish()

    def _cmd_save(self, client_id: int | None = None) -> None:
        if len(self._frames) > 1 or self._last_recording is None:
            recording = self._recording(self.env.outcome)
        else:
            recording = self._last_recording
        directory = self.config.record_dir or "recordings"
        info = recording.info
        stem = f"{info['arena']}-seed{info['seed']}-{time.strftime('%Y%m%d-%H%M%S')}"
        self._writes.put((directory, stem, recording, client_id))
