"""The browser's panel: the episode's text, and the controls and notices of `dacoop view`.

The text is pure formatting from a Snapshot (and the viewer's state) to Markdown or HTML
strings, so it is cheap to test and the same for the live viewer, training runs and replays:
status and per-pursuer table, Q-value grids, watched-episode stats, the viewer's own lines.

`Controls` builds the viewer's Run, Setup, Edit arena, Teleop and Record folders; each of its
callbacks only queues a command (dacoop.viewer.commands). `Notices` shows notifications in the
browsers.
"""

from __future__ import annotations

import html
import queue
import sys
from dataclasses import dataclass, field

import numpy as np

from dacoop.control.evaluate import EpisodeResult, wilson_interval
from dacoop.sim.arena import Arena, Circle, shipped_arenas
from dacoop.sim.env import EVADER, Snapshot
from dacoop.sim.params import ETAS, LAMBDAS, N_ACTIONS
from dacoop.viewer.editor import NEW_BOX_M, SNAP_M, describe, extent, obstacle_label, obstacle_options
from dacoop.viewer.settings import APF_KINDS, CONTROLLER_NAMES, SPEEDS, ViewerConfig
from dacoop.viewer.teleop import HOTKEYS, Teleop, click_point

NOBODY = "nobody"
"""The "Take over" choice of no agent."""
ARENA_FILE = "(the file below)"
"""The "Arena" choice of the file named in the "Arena file" box."""


def status_markdown(s: Snapshot, heading: str = "") -> str:
    """Step, time, outcome and the evader's mode, then one table row per pursuer."""
    outcome = s.outcome or "running"
    lines = [heading] if heading else []
    lines.append(f"**step** {s.step} · **time** {s.time_s:.1f} s · **outcome** {outcome}  ")
    lines.append(f"**evader** {s.evader_mode} · capture distance {s.capture_distance_m:.2f} m")
    lines.append("")
    lines.append("| | η | λ | wall following | |")
    lines.append("|---|---|---|---|---|")
    for i in range(len(s.eta)):
        if s.captured[i]:
            wall, state = "—", "captured"
        else:
            wall = ("by teammates" if s.wall_follow_by_teammates[i] else "by heading") if s.wall_following[i] else "—"
            state = "collided" if s.collided[i] else ""
        if i in s.controlled:
            state = (state + " teleop").strip()
        lines.append(f"| P{i} | {s.eta[i]:.2f} | {s.lam[i]:.2f} | {wall} | {state} |")
    return "\n".join(lines)


def _cell_color(fraction: float) -> str:
    """White (lowest Q of the pursuer) to green (highest)."""
    r = int(255 - 175 * fraction)
    g = int(255 - 60 * fraction)
    b = int(255 - 175 * fraction)
    return f"rgb({r},{g},{b})"


def controller_q_values(controller, action_space: str) -> np.ndarray | None:
    """The learned policy's last Q-values over the (eta, lambda) pairs, each pair's best side's
    for side actions; None for other controllers."""
    if action_space not in ("dacoop", "dacoop-side"):
        return None  # a heading policy's 24 values are no (eta, lambda) grid
    q = getattr(controller, "last_q_values", None)
    if q is None:
        q = getattr(controller, "q_values", None)  # dacoop.control.policy.PolicyController's name for them
    if q is None:
        return None
    q = np.array(q, dtype=float)
    return q.reshape(len(q), -1, N_ACTIONS).max(axis=1)  # (sides SIDES[a // N_ACTIONS])


def q_grid_html(q_values: np.ndarray | None, captured: np.ndarray | None = None) -> str:
    """One 3 x 8 table per pursuer (rows eta, columns lambda), shaded by Q, the greedy choice boxed."""
    if q_values is None:
        return "<p style='font-size:0.8em;color:#777'>Q-values: shown for the learned policy only.</p>"
    q = np.asarray(q_values, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(ETAS) * len(LAMBDAS):
        raise ValueError(f"q_values must be (N, {len(ETAS) * len(LAMBDAS)}), got shape {q.shape}")
    style = "border-collapse:collapse;font-size:0.68em;margin:2px 0 6px 0"
    cell = "padding:1px 3px;text-align:right;"
    parts = []
    for i, row in enumerate(q):
        lo, hi = row.min(), row.max()
        span = hi - lo if hi > lo else 1.0
        best = int(row.argmax())
        done = captured is not None and bool(captured[i])
        title = f"P{i} Q-values" + (" (captured: not acting)" if done else "")
        table = [f"<div style='font-size:0.75em'><b>{html.escape(title)}</b></div><table style='{style}'>",
                 "<tr><th style='" + cell + "'>η\\λ</th>"
                 + "".join(f"<th style='{cell}'>{lam:g}</th>" for lam in LAMBDAS) + "</tr>"]
        for e, eta in enumerate(ETAS):
            table.append(f"<tr><th style='{cell}'>{eta:g}</th>")
            for k in range(len(LAMBDAS)):
                a = e * len(LAMBDAS) + k
                border = "outline:2px solid #111;" if a == best else ""
                table.append(f"<td style='{cell}{border}background:{_cell_color((row[a] - lo) / span)}'>"
                             f"{row[a]:.1f}</td>")
            table.append("</tr>")
        table.append("</table>")
        parts.append("".join(table))
    return "".join(parts)


@dataclass
class WatchedEpisodes:
    """Outcomes of the episodes watched to their end; teleop episodes are counted apart."""

    episodes: list[EpisodeResult] = field(default_factory=list)

    def add(self, outcome: str, steps: int, teleop: bool) -> None:
        self.episodes.append(EpisodeResult(len(self.episodes), outcome, steps, teleop=teleop))

    def summary_markdown(self) -> str:
        own = [e for e in self.episodes if not e.teleop]
        teleop = len(self.episodes) - len(own)
        if not own:
            text = "**watched** no finished episode yet"
        else:
            k = sum(e.outcome == "success" for e in own)
            lo, hi = wilson_interval(k, len(own))
            text = (f"**success** {k}/{len(own)} = {100 * k / len(own):.0f} % "
                    f"(95 % CI {100 * lo:.0f}-{100 * hi:.0f} %) over watched episodes")
        if teleop:
            won = sum(e.outcome == "success" for e in self.episodes if e.teleop)
            text += f"  \n**with teleop** {teleop} episode{'s' * (teleop != 1)} ({won} success), not counted above"
        return text


def agent_label(agent: int | str) -> str:
    """The "Take over" choice of a pursuer index or the evader."""
    return EVADER if agent == EVADER else f"pursuer {agent}"


def agent_options(n_pursuers: int) -> tuple[str, ...]:
    return (NOBODY, *(agent_label(i) for i in range(n_pursuers)), EVADER)


def viewer_markdown(controller, arena_name: str, seed: int, playing: bool, speed: str, stats: WatchedEpisodes,
                    teleop: Teleop | None, arena_changed: bool, arena_error: str | None) -> str:
    """The viewer's lines above the status: what runs, the watched episodes, and what the
    endgame planner, the shield, teleop and the arena file are doing."""
    state = "playing" if playing else "paused"
    lines = [f"**{controller.name}** on **{arena_name}**, seed {seed}, {state} at {speed}  ", stats.summary_markdown()]
    shielded = getattr(controller, "shielded", None)
    planned = getattr(controller, "planned", ())
    if planned:
        lines.append("  \n**endgame**: " + ", ".join(f"P{i}" for i in planned) + " on the planned way in")
    kept = [] if shielded is None else [i for i in np.flatnonzero(shielded) if i not in planned]
    if kept:
        lines.append("  \n**shield**: kept " + ", ".join(f"P{i}" for i in kept) + " off the greedy action")
    if teleop is not None:
        lines.append(f"  \n**teleop**: {agent_label(teleop.agent)} ({'moving' if teleop.moving else 'stopped'})")
    if arena_changed:
        lines.append("  \n*arena file changed: reloads at the next episode*")
    if arena_error:
        lines.append("  \n**arena file error** (still running the last good arena):\n\n```\n" + arena_error + "\n```")
    return "\n".join(lines)


class Notices:
    """Notifications in the browsers (or one client's), each also on the terminal."""

    def __init__(self, server):
        self.server = server
        self._shown: dict[str, list] = {}

    def show(self, title: str, body: str, client_id: int | None = None, color: str | None = None,
             replaces: str | None = None) -> None:
        """A notice; one with `replaces` set takes the place of the last notice of that key
        (a fixed file's clears the error)."""
        print(f"dacoop view: {title}: {body}", file=sys.stderr, flush=True)
        if replaces is not None:
            for handle in self._shown.pop(replaces, []):
                handle.remove()
        clients = self.server.get_clients()
        handles = [client.add_notification(title, body, color=color, auto_close_seconds=None if color == "red" else 6.0)
                   for cid, client in clients.items() if client_id is None or cid == client_id]
        if replaces is not None:
            self._shown[replaces] = handles


class Controls:
    """The viewer's Run, Setup, Edit arena, Teleop and Record folders, its teleop hotkeys and arena clicks.

    Every callback only queues a command on `commands`. The simulation thread sets the
    handles' values back (the seed as episodes advance, the team after a new arena); a value
    it sets is not queued again.
    """

    def __init__(self, server, commands: queue.Queue, config: ViewerConfig, kind: str, unavailable: dict[str, str],
                 arena: Arena, n_pursuers: int):
        self._commands = commands
        gui = server.gui
        with gui.add_folder("Run", order=1):
            run = gui.add_button_group("", ("Play", "Pause", "Step", "Reset"))
            run.on_click(lambda event: self._put(event.target.value.lower()))
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value=config.speed)
            self._on_input(self.speed, "speed")
            self.seed = gui.add_number("Seed", int(config.seed), step=1, min=0)
            self._on_input(self.seed, "seed", int)
        with gui.add_folder("Setup", order=3):
            options = [CONTROLLER_NAMES[k] for k in CONTROLLER_NAMES if k not in unavailable]
            self.controller = gui.add_dropdown("Controller", options, initial_value=CONTROLLER_NAMES[kind])
            by_label = {label: key for key, label in CONTROLLER_NAMES.items()}
            self._on_input(self.controller, "controller", by_label.__getitem__)
            apf = kind in APF_KINDS
            self.eta = gui.add_number("η (eta)", config.eta, step=0.01, min=0.0, visible=apf)
            self._on_input(self.eta, "eta", float)
            self.lam = gui.add_number("λ (lambda, m)", config.lam, step=0.01, min=0.0, visible=apf)
            self._on_input(self.lam, "lambda", float)
            self.shield = gui.add_checkbox("Safety shield", config.shield, visible=not apf,
                                           hint="the policy takes its best action that is safe one step ahead "
                                                "(not part of DACOOP)")
            self._on_input(self.shield, "shield", bool)
            self.endgame = gui.add_checkbox("Endgame planner", config.endgame, visible=not apf,
                                            hint="once the evader stands still, the pursuers still hunting "
                                                 "follow a planned way onto the capture ring, through the "
                                                 "shield (not part of DACOOP)")
            self._on_input(self.endgame, "endgame", bool)
            if unavailable:
                gui.add_markdown("\n\n".join(f"*{CONTROLLER_NAMES[k]} unavailable:* {reason}"
                                             for k, reason in unavailable.items()))
            self.pursuers = gui.add_slider("Pursuers", 1, arena.max_pursuers(), 1, n_pursuers)
            self._on_input(self.pursuers, "pursuers", int)
            names = shipped_arenas()
            shipped = config.arena in names
            self.arena = gui.add_dropdown("Arena", (*names, ARENA_FILE),
                                          initial_value=config.arena if shipped else ARENA_FILE)
            self.arena.on_update(lambda event: event.client is not None and self._put(
                "arena", self.arena_path.value.strip() if event.target.value == ARENA_FILE else event.target.value))
            self.arena_path = gui.add_text("Arena file", "" if shipped else config.arena)
            load = gui.add_button("Load arena file")
            load.on_click(lambda _: self._put("arena", self.arena_path.value.strip()))
        self._build_editor(gui, config, arena)
        with gui.add_folder("Teleop", order=4):
            self.take = gui.add_dropdown("Take over", agent_options(n_pursuers))
            self._on_input(self.take, "take")
            gui.add_button("Release").on_click(lambda _: self._put("take", NOBODY))
            gui.add_markdown(f"Click in the arena: the agent drives to that point. "
                             f"**{HOTKEYS['left']}** / **{HOTKEYS['right']}** turn left / right, "
                             f"**{HOTKEYS['stop_go']}** stops or goes.")
        for sense, key, label in ((+1, "left", "turn left"), (-1, "right", "turn right")):
            gui.add_command(f"Teleop: {label}", hotkey=HOTKEYS[key]).on_trigger(
                lambda _, sense=sense: self._put("turn", sense))
        gui.add_command("Teleop: stop / go", hotkey=HOTKEYS["stop_go"]).on_trigger(lambda _: self._put("stop_go"))

        @server.scene.on_click()
        def _(event) -> None:
            point = click_point(event.ray_origin, event.ray_direction)
            if point is not None:
                self._put("click", point)

        with gui.add_folder("Record", order=5):
            gui.add_button("Save episode").on_click(lambda event: self._put("save", event.client_id))
            self.saved = gui.add_markdown(
                f"Every episode is saved to `{config.record_dir}`." if config.record_dir
                else "Saves the current episode (or the last one, just after it ended).")

    def _build_editor(self, gui, config: ViewerConfig, arena: Arena) -> None:
        with gui.add_folder("Edit arena", order=3.5, expand_by_default=False):
            gui.add_markdown(f"Drag an obstacle to move it; click it (or pick it below) to place or size it "
                             f"by numbers. **Add box**: a {NEW_BOX_M:g} m box where the floor was last clicked. "
                             f"Each edit starts a new episode.")
            self.obstacle = gui.add_dropdown("Obstacle", obstacle_options(arena))
            self.obstacle.on_update(lambda event: event.client is not None and self._put(
                "select_obstacle", self._obstacle_index(event.target.value)))
            self.centre_x = gui.add_number("Centre x (m)", 0.0, step=SNAP_M, visible=False)
            self.centre_y = gui.add_number("Centre y (m)", 0.0, step=SNAP_M, visible=False)
            self.width = gui.add_number("Width (m)", NEW_BOX_M, min=SNAP_M, step=SNAP_M, visible=False)
            self.height = gui.add_number("Height (m)", NEW_BOX_M, min=SNAP_M, step=SNAP_M, visible=False)
            for name, pair in (("place_obstacle", (self.centre_x, self.centre_y)),
                               ("resize_obstacle", (self.width, self.height))):
                for handle in pair:
                    handle.on_update(lambda event, name=name, pair=pair: event.client is not None and self._put(
                        name, tuple(float(h.value) for h in pair)))
            edits = gui.add_button_group("", ("Add box", "Remove"))
            edits.on_click(lambda event: self._put("add_box" if event.target.value == "Add box" else "remove_obstacle"))
            self.edit_status = gui.add_markdown("")
            shipped = config.arena in shipped_arenas()
            self.save_path = gui.add_text("Save as", "" if shipped else config.arena,
                                          hint="a .json file in --arena's folder or an --allow-dir "
                                               "(never the shipped arenas'); then the arena file the viewer runs")
            gui.add_button("Save as arena file").on_click(
                lambda event: self._put("save_arena", self.save_path.value.strip(), event.client_id))

    def _obstacle_index(self, label: str) -> int | None:
        k = self.obstacle.options.index(label)
        return None if k == 0 else k - 1

    def show_obstacle(self, arena: Arena, index: int | None, edited: bool) -> None:
        """The editor's fields for obstacle `index` of the arena (None: no obstacle selected)."""
        self.obstacle.options = obstacle_options(arena)
        self.obstacle.value = self.obstacle.options[0 if index is None else index + 1]
        ob = None if index is None else arena.obstacles[index]
        if ob is not None:
            (self.centre_x.value, self.centre_y.value), (self.width.value, self.height.value) = extent(ob)
        self.centre_x.visible = self.centre_y.visible = self.width.visible = ob is not None
        self.height.visible = ob is not None and not isinstance(ob, Circle)
        self.width.label = "Diameter (m)" if isinstance(ob, Circle) else "Width (m)"
        self.show_edit_status(arena, index, edited)

    def show_edit_status(self, arena: Arena, index: int | None, edited: bool) -> None:
        ob = None if index is None else arena.obstacles[index]
        lines = [] if ob is None else [f"**{obstacle_label(index, ob)}**: {describe(ob)}"]
        if edited:
            lines.append("*edited here, not saved yet*")
        self.edit_status.content = "  \n".join(lines)

    def _put(self, *command) -> None:
        self._commands.put(command)

    def _on_input(self, handle, name: str, convert=lambda v: v) -> None:
        """Queue (name, value) when a user changes the input; values the simulation sets are not echoed."""
        handle.on_update(lambda event: event.client is not None and self._put(name, convert(event.target.value)))
