"""The learning curve of a training run, live in the panel of `dacoop train --view`.

`TrainingCurve` follows the run folder's metrics.jsonl (dacoop.learning.runs, the file
progress.png is drawn from) on a thread of its own and plots it in a uPlot chart: per
episode, the success of the last `WINDOW` training episodes and, where the entries carry a
"return", the episode's return; below it a line with the latest checkpoint's greedy success.
It reads the file only when it changed, so the chart moves as fast as training writes it.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np

from dacoop.learning.report import rolling_success
from dacoop.learning.runs import read_metrics

WINDOW = 100
"""Training episodes in the success share, as in progress.png and the progress bar."""
MAX_POINTS = 2000
"""A longer run is plotted at this many evenly spread episodes, so an update stays small."""
POLL_S = 1.0
_SUCCESS = f"success, last {WINDOW} (%)"


def curve_data(entries: list[dict]) -> dict[str, np.ndarray]:
    """The plotted series of metrics.jsonl's entries: "episode", the success share in % and,
    where every episode has one, "return" (training episodes only; checkpoints have no outcome)."""
    played = [e for e in entries if "outcome" in e]
    series = {"episode": np.array([e["episode"] for e in played], dtype=float),
              _SUCCESS: 100.0 * rolling_success([e["outcome"] == "success" for e in played], WINDOW)}
    if played and all("return" in e for e in played):
        series["return"] = np.array([e["return"] for e in played], dtype=float)
    if len(played) > MAX_POINTS:
        kept = np.unique(np.linspace(0, len(played) - 1, MAX_POINTS).round().astype(int))
        series = {name: values[kept] for name, values in series.items()}
    return series


def curve_caption(entries: list[dict]) -> str:
    """What the chart shows last, in words: the episode, its success share, the last checkpoint."""
    played = [e for e in entries if "outcome" in e]
    if not played:
        return "*waiting for the first episode in metrics.jsonl*"
    last = played[-1]
    share = 100.0 * np.mean([e["outcome"] == "success" for e in played[-WINDOW:]])
    text = f"**episode** {last['episode']} · **success of the last {min(WINDOW, len(played))}** {share:.0f} %"
    if "return" in last:
        text += f" · **return** {last['return']:.2f}"
    checkpoints = [e for e in entries if "checkpoint" in e and e.get("eval")]
    if checkpoints:
        checkpoint = checkpoints[-1]
        text += f"  \n**{checkpoint['checkpoint']}**: greedy success {100 * checkpoint['eval']['success']:.0f} %"
    return text


class TrainingCurve:
    """A "Learning curve" folder in the panel that follows one run folder until `close()`."""

    def __init__(self, server, run: str | Path, poll_s: float = POLL_S):
        self.server, self.file, self.poll_s = server, Path(run) / "metrics.jsonl", poll_s
        self._plot = None
        self._stop = threading.Event()
        self._signature: tuple[int, int] | None = None
        self._folder = server.gui.add_folder("Learning curve", order=1)
        with self._folder:
            self._caption = server.gui.add_markdown(curve_caption([]), order=2)
        self._thread = threading.Thread(target=self._run, name="dacoop-viewer-curve", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            self.poll()

    def poll(self) -> None:
        """Redraw if metrics.jsonl changed since the last look."""
        try:
            st = self.file.stat()
        except OSError:  # training has not written it yet
            return
        if (st.st_mtime_ns, st.st_size) == self._signature:
            return
        self._signature = (st.st_mtime_ns, st.st_size)
        try:
            entries = read_metrics(self.file.parent)
        except ValueError:  # gone or unreadable for a moment (a resume replaces it): look again next time
            self._signature = None
            return
        self._draw(entries)

    def _draw(self, entries: list[dict]) -> None:
        series = curve_data(entries)
        data = tuple(series.values())
        if self._plot is not None and len(self._plot.data) != len(data):
            self._plot.remove()  # a "return" came or went: other series, a new chart
            self._plot = None
        if self._plot is None and len(data[0]):
            self._plot = self._new_plot(data, list(series)[1:])
        elif self._plot is not None:
            self._plot.data = data
        self._caption.content = curve_caption(entries)

    def _new_plot(self, data: tuple[np.ndarray, ...], names: list[str]):
        colours = {_SUCCESS: "#1f77b4", "return": "#d62728"}
        series = [{"label": "episode"}] + [{"label": name, "stroke": colours[name], "width": 1.5,
                                           "scale": "return" if name == "return" else "%"} for name in names]
        axes = [{"label": "episode"}, {"scale": "%", "label": "success (%)"}]
        if "return" in names:
            axes.append({"scale": "return", "label": "return", "side": 1, "grid": {"show": False}})
        scales = {"x": {"time": False}, "%": {"range": [0, 100]}}
        with self._folder:  # above the caption
            return self.server.gui.add_uplot(data, tuple(series), scales=scales, axes=tuple(axes), aspect=math.sqrt(2),
                                             order=1)
