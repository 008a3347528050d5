"""Episode recordings: every step's Frame in one file, and the same episode as an offline HTML page.

A recording file (``.npz``, read with ``allow_pickle=False``) holds one stacked array per
Snapshot field (``step`` (T,), ``pursuer_positions`` (T, N, 2), ...), the Q-values and teleop
targets when there were any, and a JSON document ``meta`` with the format name and version,
the arena (its JSON), the per-step strings (outcome, evader mode, controlled agents, the
pursuers a shield corrected, teleop agent) and `info` (controller, seed, outcome, teleop). `load_recording` gives back Frames whose
Snapshots equal the recorded ones, so `dacoop replay` draws them with the live viewer's code.

`recording_html` plays the frames through a private, unconnected viser server while viser's
scene serializer records the messages, and returns viser's standalone page: the whole browser
client and the episode in one file that plays offline, at the episode's own pace, with a box
(web/replay.html) that says what the episode was and holds the legend.
`EpisodeWriter` saves both files on a thread of its own, so the viewer never waits for a disk.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from dacoop.files import UserFileError, check_regular_file, safe_file_name
from dacoop.sim.arena import Arena, parse_arena
from dacoop.sim.env import Snapshot
from dacoop.sim.params import N_ACTIONS
from dacoop.viewer.assets import replay_box
from dacoop.viewer.live import make_server, set_top_down, stop_server
from dacoop.viewer.scene import Frame, SceneView, legend_html

FORMAT = "dacoop-episode"
VERSION = 1
_TEXT_FIELDS = ("outcome", "evader_mode", "controlled", "corrected")
_SCALAR_FIELDS = {"step": int, "time_s": float, "capture_distance_m": float}
_ARRAY_FIELDS = tuple(f.name for f in fields(Snapshot)
                      if f.name not in ("arena", "virtual_obstacles", *_TEXT_FIELDS, *_SCALAR_FIELDS))


class RecordingError(ValueError):
    """A file that is not a recording this code can play; the message names the file."""


@dataclass
class Recording:
    """The frames of one episode, in order, and what they were made with."""

    frames: list[Frame]
    info: dict = field(default_factory=dict)

    @property
    def arena(self) -> Arena:
        return self.frames[0].snapshot.arena


def save_recording(path: str | os.PathLike, recording: Recording) -> Path:
    """Write the recording; returns the path (numpy adds .npz if it is missing)."""
    frames = recording.frames
    if not frames:
        raise ValueError("a recording needs at least one frame")
    snapshots = [f.snapshot for f in frames]
    n = len(snapshots[0].pursuer_positions)
    arrays = {name: np.stack([getattr(s, name) for s in snapshots]) for name in _ARRAY_FIELDS}
    arrays |= {name: np.array([getattr(s, name) for s in snapshots]) for name in _SCALAR_FIELDS}
    virtual = np.full((len(frames), n, 2), np.nan)
    for t, s in enumerate(snapshots):
        virtual[t, : len(s.virtual_obstacles)] = s.virtual_obstacles
    arrays["virtual_obstacles"] = virtual
    if any(f.q_values is not None for f in frames):
        arrays["q_values"] = np.stack([np.full((n, N_ACTIONS), np.nan) if f.q_values is None else f.q_values
                                       for f in frames])
    if any(f.teleop_target is not None for f in frames):
        arrays["teleop_target"] = np.stack([np.full(2, np.nan) if f.teleop_target is None else f.teleop_target
                                            for f in frames])
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "arena": recording.arena.model_dump_json(by_alias=True),
        "info": recording.info,
        "outcome": [s.outcome for s in snapshots],
        "evader_mode": [s.evader_mode for s in snapshots],
        "controlled": [list(s.controlled) for s in snapshots],
        "corrected": [list(s.corrected) for s in snapshots],
        "teleop_agent": [f.teleop_agent for f in frames],
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def load_recording(path: str | os.PathLike) -> Recording:
    """Read a recording made by save_recording; RecordingError says what is wrong with a bad file."""
    try:
        check_regular_file(path)
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except UserFileError as error:
        raise RecordingError(str(error)) from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise RecordingError(f"{path}: not a recording file ({error})") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except KeyError:
        raise RecordingError(f"{path}: not a recording file (no meta)") from None
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise RecordingError(f"{path}: format {meta.get('format')!r} version {meta.get('version')!r}, "
                             f"this code plays {FORMAT!r} version {VERSION}")
    missing = [name for name in (*_ARRAY_FIELDS, *_SCALAR_FIELDS) if name not in arrays]
    if missing:
        raise RecordingError(f"{path}: missing arrays {missing}")
    arena = parse_arena(meta["arena"], f"{path}: arena")
    q_values, targets = arrays.get("q_values"), arrays.get("teleop_target")
    frames = []
    for t in range(len(arrays["step"])):
        virtual = arrays["virtual_obstacles"][t]
        snapshot = Snapshot(
            arena=arena,
            outcome=meta["outcome"][t],
            evader_mode=meta["evader_mode"][t],
            controlled=tuple(meta["controlled"][t]),
            corrected=tuple(meta["corrected"][t]) if "corrected" in meta else (),  # (older files)
            virtual_obstacles=virtual[~np.isnan(virtual[:, 0])],
            **{name: kind(arrays[name][t]) for name, kind in _SCALAR_FIELDS.items()},
            **{name: arrays[name][t] for name in _ARRAY_FIELDS},
        )
        q = None if q_values is None or np.isnan(q_values[t]).all() else q_values[t]
        target = None if targets is None or np.isnan(targets[t]).all() else targets[t]
        frames.append(Frame(snapshot, q, meta["teleop_agent"][t], target))
    return Recording(frames, meta["info"])


def recording_html(recording: Recording) -> str:
    """A standalone HTML page (viser's client plus the episode) that plays the recording offline."""
    server = make_server(port=0, title="dacoop replay")
    try:
        set_top_down(server.initial_camera, recording.arena)
        view = SceneView(server, recording.arena, len(recording.frames[0].snapshot.pursuer_positions))
        serializer = server.get_scene_serializer()
        previous_s = recording.frames[0].snapshot.time_s
        for frame in recording.frames:
            serializer.insert_sleep(max(0.0, frame.snapshot.time_s - previous_s))
            previous_s = frame.snapshot.time_s
            view.draw(frame)
        page = serializer.as_html()
    finally:
        stop_server(server)
    end = page.rindex("</body>")
    return page[:end] + _replay_box(recording) + page[end:]


def _replay_box(recording: Recording) -> str:
    """The page's box over the player: what the episode was, and the legend."""
    info, last = recording.info, recording.frames[-1].snapshot
    details = {"controller": info.get("controller", "?"), "pursuers": len(last.pursuer_positions),
               "seed": info.get("seed", "?"), "outcome": last.outcome or "not ended",
               "length": f"{last.step} steps, {last.time_s:.1f} s"}
    if info.get("teleop"):
        details["teleop"] = info["teleop"]
    return replay_box(f"{recording.arena.name}: {details['outcome']}", details, legend_html())


def save_episode(directory: str | os.PathLike, stem: str, recording: Recording, html: bool = True) -> list[Path]:
    """Write DIR/STEM.npz (for `dacoop replay`) and DIR/STEM.html (offline page); returns the paths.
    STEM is made a safe file name first (it holds the arena's name, which a file sets), so
    nothing is written outside DIR."""
    directory = Path(directory)
    stem = safe_file_name(stem, "episode")
    paths = [save_recording(directory / f"{stem}.npz", recording)]
    if html:
        page = directory / f"{stem}.html"
        page.write_text(recording_html(recording), encoding="utf-8")
        paths.append(page)
    return paths


class EpisodeWriter:
    """Writes episodes with save_episode, one after another, on its own thread; `saved` lists the
    files written. Each failure (and each save a client asked for) is reported with `notify`,
    the files written last in the `last_saved` Markdown handle."""

    def __init__(self, notify, last_saved):
        self.saved: list[Path] = []
        self._notify, self._last_saved = notify, last_saved
        self._jobs: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="dacoop-viewer-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def save(self, directory: str | os.PathLike, stem: str, recording: Recording, client_id: int | None = None) -> None:
        """Queue the episode for writing; client_id is the browser to tell when it is written."""
        self._jobs.put((directory, stem, recording, client_id))

    def close(self) -> None:
        """Write what is queued (up to 30 s), then stop."""
        if self._thread.ident is not None:
            self._jobs.put(None)
            self._thread.join(timeout=30.0)

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            directory, stem, recording, client_id = job
            try:
                paths = save_episode(directory, stem, recording)
            except Exception as error:  # a full disk or a bad directory must not stop the viewer
                self._notify("Could not save the episode", f"{type(error).__name__}: {error}", client_id, "red")
                continue
            self.saved.extend(paths)
            if client_id is not None:
                self._notify("Episode saved", "\n".join(str(p) for p in paths), client_id)
            self._last_saved.content = "Last saved: " + ", ".join(f"`{p}`" for p in paths)
