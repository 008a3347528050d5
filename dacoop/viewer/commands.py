"""What each of the viewer's commands does, and which arena files a browser may open.

A command is a tuple ``(name, *args)`` that the panel's controls queue (dacoop.viewer.panel);
the simulation thread carries it out with ``COMMANDS[name](viewer, *args)`` on its `Viewer`
(dacoop.viewer.app), so only that thread changes the viewer's state. A command that cannot
be done raises (ValueError with the reason); the simulation thread reports it and goes on.

The "Arena file" box may name any path, and the viewer may serve beyond loopback: it opens
only shipped arenas and .json files in the `allowed_dirs`.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from dacoop.sim.arena import load_arena, shipped_arenas
from dacoop.sim.env import EVADER
from dacoop.viewer.panel import ARENA_FILE, NOBODY
from dacoop.viewer.settings import APF_KINDS, SPEEDS, ViewerConfig, build_controller
from dacoop.viewer.watch import ArenaWatcher, arena_file


def allowed_dirs(config: ViewerConfig) -> tuple[Path, ...]:
    """The folders the browser's arena box may load .json files from: the shipped arenas',
    the folder of the arena the viewer was started with, and config.allow_dirs."""
    folders = [*config.allow_dirs]
    if config.arena not in shipped_arenas():
        folders.append(Path(config.arena).parent)
    shipped = arena_file(shipped_arenas()[0]) if shipped_arenas() else None
    if shipped is not None:
        folders.append(shipped.parent)
    return tuple(Path(folder).resolve() for folder in folders)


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
    controller, action_space = viewer.controller_for(kind)
    viewer.kind, viewer.controller = kind, controller
    controls = viewer.controls
    controls.eta.visible = controls.lam.visible = kind in APF_KINDS
    controls.shield.visible = controls.endgame.visible = kind not in APF_KINDS
    if action_space != viewer.env.action_space:
        viewer.rebuild(viewer.env.arena, viewer.env.n, action_space)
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
    controls = viewer.controls
    if source in shipped_arenas():
        controls.arena.value = source
    else:
        controls.arena.value, controls.arena_path.value = ARENA_FILE, source
    viewer.start_episode()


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
    "take": _take,
    "click": _click,
    "turn": _turn,
    "stop_go": _stop_go,
    "save": _save,
}
"""Each command's name (as the controls queue it) and what carries it out."""
