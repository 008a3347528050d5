"""`dacoop replay FILE`: a recorded episode in the browser, with play, pause, steps and a time slider.

Same pattern as the live viewer: GUI callbacks queue commands, one playback thread owns the
position in the recording and hands frames to a `Renderer` (which draws them exactly as live).
"""

from __future__ import annotations

import math
import queue
import threading
import time

from dacoop.viewer.live import Renderer, make_server, server_url, stop_server
from dacoop.viewer.recording import Recording
from dacoop.viewer.settings import SPEEDS

_MAX_SPEED_FRAMES = 10
"""At "max", each drawing (30 a second) moves this many recorded frames on."""


class Playback:
    """Serves one Recording; `start()` it, open `url`, `close()` it."""

    def __init__(self, recording: Recording, host: str = "127.0.0.1", port: int = 8080):
        if not recording.frames:
            raise ValueError("the recording has no frames")
        self.recording = recording
        self.commands: queue.Queue = queue.Queue()
        self.index = 0
        self.playing = True
        self.speed = "1x"
        self.server = make_server(host, port, "dacoop replay")
        self._build_gui()
        self.renderer = Renderer(self.server, shown={"sensing": False})
        self._thread = threading.Thread(target=self._run, name="dacoop-replay", daemon=True)

    @property
    def url(self) -> str:
        return server_url(self.server)

    def start(self) -> Playback:
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread.ident is not None:
            self.commands.put(("stop",))
            self._thread.join(timeout=5.0)
        self.renderer.close()
        stop_server(self.server)

    def _build_gui(self) -> None:
        gui = self.server.gui
        info = self.recording.info
        with gui.add_folder("Replay"):
            gui.add_markdown(f"**{info.get('controller', '?')}** on **{info.get('arena', '?')}**, "
                             f"seed {info.get('seed', '?')}: {info.get('outcome') or 'unfinished'}"
                             + (" (teleop)" if info.get("teleop") else ""))
            commands = {"Play": ("play",), "Pause": ("pause",), "Back": ("move", -1), "Step": ("move", +1),
                        "Restart": ("seek", 0)}
            buttons = gui.add_button_group("", tuple(commands))
            buttons.on_click(lambda event: self.commands.put(commands[event.target.value]))
            speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value=self.speed)
            speed.on_update(lambda e: e.client is not None and self.commands.put(("speed", e.target.value)))
            self.gui_frame = gui.add_slider("Frame", 0, len(self.recording.frames) - 1, 1, 0)
            self.gui_frame.on_update(
                lambda e: e.client is not None and self.commands.put(("seek", int(e.target.value))))

    def _show(self) -> None:
        self.gui_frame.value = self.index
        frame = self.recording.frames[self.index]
        self.renderer.submit(frame, f"replay frame {self.index + 1} / {len(self.recording.frames)}")

    def _run(self) -> None:
        frames = self.recording.frames
        dt_s = frames[1].snapshot.time_s - frames[0].snapshot.time_s if len(frames) > 1 else 0.1
        due = time.monotonic()
        self._show()
        while True:
            speed = SPEEDS[self.speed]
            wait = 0.1 if not self.playing else max(0.0, min(0.1, due - time.monotonic()))
            try:
                command = self.commands.get(timeout=wait)
            except queue.Empty:
                command = None
            if command is not None:
                name, *args = command
                if name == "stop":
                    return
                if name in ("play", "pause"):
                    self.playing = name == "play"
                    if self.playing and self.index == len(frames) - 1:
                        self.index = 0
                elif name == "speed":
                    self.speed = args[0]
                elif name == "move":
                    self.playing = False
                    self.index = min(max(self.index + args[0], 0), len(frames) - 1)
                elif name == "seek":
                    self.index = min(max(args[0], 0), len(frames) - 1)
                due = time.monotonic()
                self._show()
                continue
            if self.playing and time.monotonic() >= due:
                step = _MAX_SPEED_FRAMES if speed == math.inf else 1
                self.index = min(self.index + step, len(frames) - 1)
                self.playing = self.index < len(frames) - 1
                due = time.monotonic() + (1 / 30 if speed == math.inf else dt_s / speed)
                self._show()
