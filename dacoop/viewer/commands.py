"""What each of the viewer's commands does, and which arena files a browser may open.

A command is a tuple ``(name, *args)`` that the panel's controls queue (dacoop.viewer.panel);
the simulation thread carries it out with ``COMMANDS[name](viewer, *args)`` on its `Viewer`
(dacoop.viewer.app), so only that thread changes the viewer's state. A command that cannot
be done raises (ValueError with the reason); the simulation thread reports it and goes on.

The "Arena file" box may name any path, and the viewer may serve beyond loopback: it opens
only shipped arenas and .json files in the `allowed_dirs`, and "Save as arena file" writes
only .json files in the `save_dirs` (those folders but the shipped arenas'), replacing no file
but an arena file.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from dacoop.files import atomic_file
from dacoop.sim.arena import ArenaError, arena_summary, load_arena, shipped_arenas
from dacoop.sim.env import EVADER
from dacoop.sim.generate import arena_json
from dacoop.viewer.editor import extent, moved, obstacle_label, resized, with_box, without
from dacoop.viewer.panel import ARENA_FILE, NOBODY
from dacoop.viewer.settings import APF_KINDS, SPEEDS, ViewerConfig, build_controller
from dacoop.viewer.watch import ArenaWatcher, arena_file


def allowed_dirs(config: ViewerConfig) -> tuple[Path, ...]:
    """The folders the browser's arena box may load .json files from: the shipped arenas',
    the folder of the arena the viewer was started with, and config.allow_dirs."""
    shipped = _shipped_dir()
    return save_dirs(config) + (() if shipped is None else (shipped,))


def save_dirs(config: ViewerConfig) -> tuple[Path, ...]:
    """The folders the browser may save arena files into: those it may load them from but the
    shipped arenas' (which are never overwritten)."""
    folders = [*config.allow_dirs]
    if config.arena not in shipped_arenas():
        folders.append(Path(config.arena).parent)
    shipped = _shipped_dir()
    return tuple(folder for folder in (Path(f).resolve() for f in folders) if folder != shipped)


def _shipped_dir() -> Path | None:
    shipped = arena_file(shipped_arenas()[0]) if shipped_arenas() else None
    return None if shipped is None else shipped.parent.resolve()


def may_open(source: str, folders: tuple[Path, ...]) -> bool:
    """Whether source names a .json file in one of the folders (links followed, so a link
    there cannot lead elsewhere)."""
    try:
        path = Path(source).resolve()
    except (OSError, ValueError, RuntimeError):  # a NUL, a loop of links
        return False
    return path.suffix == ".json" and any(path.is_relative_to(folder) for folder in folders)


# -- Run ------------------------------------------------------------------------------------


def _play(viewer) -> None:
    viewer.playing = True
    viewer.due_s = time.monotonic()
    if viewer.ended_s is not None:
        viewer.ended_s = time.monotonic() - viewer.end_pause_s()
    viewer.publish_panel()


def _pause(viewer) -> None:
    viewer.playing = False
    viewer.publish_panel()


def _step(viewer) -> None:
    viewer.playing = False
    if viewer.ended_s is not None:
        viewer.next_episode()
    else:
        viewer.step()


def _reset(viewer) -> None:
    viewer.start_episode()


def _speed(viewer, label: str) -> None:
    if label not in SPEEDS:
        raise ValueError(f"speed must be one of {', '.join(SPEEDS)}, got {label!r}")
    viewer.speed = label
    viewer.due_s = time.monotonic()
    viewer.publish_panel()


def _seed(viewer, seed: int) -> None:
    viewer.seed = int(seed)
    viewer.start_episode()


# -- Setup ----------------------------------------------------------------------------------


def _controller(viewer, kind: str) -> None:
    controller, settings = viewer.controller_for(kind)
    viewer.kind, viewer.controller = kind, controller
    controls = viewer.controls
    controls.eta.visible = controls.lam.visible = kind in APF_KINDS
    controls.shield.visible = controls.endgame.visible = kind not in APF_KINDS
    if (settings["action_space"], settings["observation"]) != (viewer.env.action_space, viewer.env.observation):
        viewer.rebuild(viewer.env.arena, viewer.env.n, settings)
    viewer.start_episode()


def _shield(viewer, on: bool) -> None:
    """Turn the shield on or off for the learned controllers, from this step on."""
    _rebuild_learned(viewer, shield=on)


def _endgame(viewer, on: bool) -> None:
    """Turn the endgame planner on or off for the learned controllers, from this step on."""
    _rebuild_learned(viewer, endgame=on)


def _rebuild_learned(viewer, **changes) -> None:
    viewer.config = dataclasses.replace(viewer.config, **changes)
    viewer.learned = {kind: build_controller(kind, viewer.config, viewer.eta, viewer.lam) for kind in viewer.learned}
    if viewer.kind in viewer.learned:
        viewer.controller, _ = viewer.learned[viewer.kind]
    viewer.publish_panel()


def _eta(viewer, eta: float) -> None:
    viewer.eta = eta
    _rebuild_apf(viewer)


def _lambda(viewer, lam: float) -> None:
    viewer.lam = lam
    _rebuild_apf(viewer)


def _rebuild_apf(viewer) -> None:
    """A new eta or lambda drives an APF controller at once (a learned one has its own)."""
    if viewer.kind in APF_KINDS:
        viewer.controller, _ = viewer.controller_for(viewer.kind)
    viewer.publish_panel()


def _pursuers(viewer, n: int) -> None:
    if n != viewer.env.n:
        try:
            viewer.rebuild(viewer.env.arena, n)
        except ValueError:
            viewer.controls.pursuers.value = viewer.env.n
            raise
        viewer.start_episode()


def _arena(viewer, source: str) -> None:
    if not source:
        raise ValueError("type the path of an arena JSON file first")
    if source not in shipped_arenas() and not may_open(source, viewer.allowed_dirs):
        # The same words whatever the file is (missing, a device, a secret): a browser,
        # possibly on another machine, learns nothing about the server's files.
        raise ValueError(
            f"{source!r} is not an arena this viewer may open: name a shipped arena, or a .json "
            f"file in a folder the viewer was started with (--arena's folder, --allow-dir)"
        )
    arena = load_arena(source)
    viewer.watcher = ArenaWatcher(source)
    viewer.pending_arena, viewer.arena_error = None, None
    viewer.rebuild(arena, viewer.env.n if viewer.env.n <= arena.max_pursuers() else None)
    viewer.forget_edits()
    controls = viewer.controls
    if source in shipped_arenas():
        controls.arena.value = source
    else:
        controls.arena.value, controls.arena_path.value = ARENA_FILE, source
    viewer.start_episode()


# -- Edit arena -----------------------------------------------------------------------------


def _select_obstacle(viewer, index: int | None) -> None:
    viewer.selected = index
    viewer.controls.show_obstacle(viewer.env.arena, index, viewer.edited)


def _move_obstacle(viewer, index: int, offset) -> None:
    """A drag: obstacle `index` moved by offset (dx, dy)."""
    viewer.selected = index
    _edit(viewer, moved(viewer.env.arena, index, offset), f"moved by ({offset[0]:+.2f}, {offset[1]:+.2f}) m")


def _place_obstacle(viewer, centre) -> None:
    """The selected obstacle's centre typed in."""
    index = _selected(viewer)
    offset = np.asarray(centre, dtype=float) - extent(viewer.env.arena.obstacles[index])[0]
    _edit(viewer, moved(viewer.env.arena, index, offset), "placed", typed=True)


def _resize_obstacle(viewer, size) -> None:
    """The selected obstacle's width and height typed in."""
    _edit(viewer, resized(viewer.env.arena, _selected(viewer), size), "resized", typed=True)


def _add_box(viewer) -> None:
    arena = viewer.env.arena
    centre = viewer.last_click if viewer.last_click is not None else np.array(arena.size_m) / 2.0
    edited = with_box(arena, centre)
    viewer.selected = len(edited.obstacles) - 1
    _edit(viewer, edited, "added")


def _remove_obstacle(viewer) -> None:
    index = _selected(viewer)
    edited, label = without(viewer.env.arena, index), _selected_label(viewer)
    viewer.selected = None
    _edit(viewer, edited, f"{label} removed")


def _selected(viewer) -> int:
    if viewer.selected is None:
        raise ValueError("select an obstacle first: click it, or pick it in Edit arena's Obstacle list")
    return viewer.selected


def _selected_label(viewer) -> str:
    return obstacle_label(viewer.selected, viewer.env.arena.obstacles[viewer.selected])


def _edit(viewer, arena, what: str, typed: bool = False) -> None:
    """Run the edited arena from a new episode and say what changed (`what`, after the selected
    obstacle's name if one is). An edit that fails raised before getting here (ArenaError: the
    viewer says why and keeps its arena). typed: the editor's numbers are being typed in, so
    only its status line follows."""
    viewer.pending_arena = None  # an edit overrides a changed file that waits for the next episode
    viewer.rebuild(arena, viewer.env.n)
    viewer.edited = True
    if typed:
        viewer.controls.show_edit_status(arena, viewer.selected, True)
    else:
        viewer.controls.show_obstacle(arena, viewer.selected, True)
    # In the place of the last refusal ("Cannot do that"), so an edit that works clears one that did not.
    viewer.notices.show("Arena edited", what if viewer.selected is None else f"{_selected_label(viewer)} {what}",
                        replaces="command")
    viewer.start_episode()


def _save_arena(viewer, path: str, client_id: int | None = None) -> None:
    """Write the running arena to path (a .json file in a save folder), then watch that file."""
    if not path:
        raise ValueError("type the path of the arena file to write (ending in .json) in Save as first")
    if not may_open(path, viewer.save_dirs):
        raise ValueError(f"{path!r} is not a file this viewer may write: name a .json file in --arena's folder or "
                         f"an --allow-dir folder (the shipped arenas are never overwritten)")
    if Path(path).exists():
        try:
            load_arena(path)
        except ArenaError:
            raise ValueError(f"{path} exists and is no arena file: not overwritten") from None
    arena = viewer.env.arena
    with atomic_file(path) as f:
        f.write(arena_json(arena).encode())
    viewer.watcher = ArenaWatcher(path)  # the saved file is the one watched from now on
    viewer.edited = False
    controls = viewer.controls
    controls.arena.value, controls.arena_path.value = ARENA_FILE, path
    controls.show_edit_status(arena, viewer.selected, False)
    viewer.notices.show("Arena saved", f"{path}: {arena_summary(arena)}", client_id, replaces="command")


# -- Teleop ---------------------------------------------------------------------------------


def _take(viewer, label: str) -> None:
    if label == NOBODY:
        viewer.teleop = None
        viewer.controls.take.value = NOBODY
    else:
        agent = EVADER if label == EVADER else int(label.split()[-1])
        if agent != EVADER and not 0 <= agent < viewer.env.n:
            raise ValueError(f"there is no {label} in a team of {viewer.env.n}")
        viewer.take_over(agent)
        viewer.controls.take.value = label
    viewer.republish()


def _click(viewer, point) -> None:
    viewer.last_click = point  # where "Add box" puts a box
    if viewer.teleop is not None:
        viewer.teleop.steer_to(point)
        viewer.republish()


def _turn(viewer, sense: int) -> None:
    if viewer.teleop is not None:
        viewer.teleop.turn(sense)
        viewer.republish()


def _stop_go(viewer) -> None:
    if viewer.teleop is not None:
        viewer.teleop.toggle()
        viewer.republish()


# -- Record ---------------------------------------------------------------------------------


def _save(viewer, client_id: int | None = None) -> None:
    recording = viewer.episode_recording()
    directory = viewer.config.record_dir or "recordings"
    info = recording.info
    stem = f"{info['arena']}-seed{info['seed']}-{time.strftime('%Y%m%d-%H%M%S')}"
    viewer.writer.save(directory, stem, recording, client_id)


COMMANDS = {
    "play": _play,
    "pause": _pause,
    "step": _step,
    "reset": _reset,
    "speed": _speed,
    "seed": _seed,
    "controller": _controller,
    "shield": _shield,
    "endgame": _endgame,
    "eta": _eta,
    "lambda": _lambda,
    "pursuers": _pursuers,
    "arena": _arena,
    "select_obstacle": _select_obstacle,
    "move_obstacle": _move_obstacle,
    "place_obstacle": _place_obstacle,
    "resize_obstacle": _resize_obstacle,
    "add_box": _add_box,
    "remove_obstacle": _remove_obstacle,
    "save_arena": _save_arena,
    "take": _take,
    "click": _click,
    "turn": _turn,
    "stop_go": _stop_go,
    "save": _save,
}
"""Each command's name (as the controls queue it) and what carries it out."""
