"""Where frames come from: live cameras, streams, video files, recordings (and synthetic.py).

Every source is a `FrameSource`: `read()` returns the next `Frame` (a uint8 grey image,
the time it was captured, its index) or None once a finite source is exhausted;
`close()` releases it, and a source is a context manager and an iterator of frames.

- `open_device(0)` and `open_stream("rtsp://...")`: live sources. A thread keeps reading
  so `read()` always returns the newest frame (a loop that falls behind skips frames
  instead of working on stale ones); capture times are `time.monotonic()` when the frame
  arrived, minus the camera's latency_s if it is known. `read()` waits at most
  timeout_s, then raises CameraError; a camera that stops delivering raises CameraError
  too. Nothing blocks forever.
- `VideoFileSource(path)`: every frame of a video file in order, capture times from the
  file's timeline. Lossy codecs (MJPG) move tag corners by up to 1.3 px; record FFV1.
- `RecordedSource(path)`: a directory of PNG frames or a .npy stack (N, H, W), with capture
  times in a timestamps.txt beside them (`write_recording` writes both forms).
- `dacoop.robots.synthetic.SyntheticSource`: rendered frames with known truth.

`open_source(spec)` picks one from a command-line string.

    >>> with RecordedSource("runs/take1") as frames:      # doctest: +SKIP
    ...     for frame in frames:
    ...         print(frame.index, frame.capture_time_s)
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import cv2
import numpy as np

TIMESTAMPS_FILE = "timestamps.txt"
_RETRY_PAUSE_S = 0.02


class CameraError(RuntimeError):
    """A camera, stream or recording cannot be opened or stopped delivering frames."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One image: uint8 grey (H, W), capture time in seconds on its source's clock, index."""

    image: np.ndarray
    capture_time_s: float
    index: int


def to_grey(image: np.ndarray) -> np.ndarray:
    """uint8 grey from OpenCV's BGR, BGRA or grey images."""
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        raise CameraError(f"frames must be 8-bit, got {image.dtype}")
    return image


class FrameSource(ABC):
    """A source of frames; subclasses implement `_read` and, if they hold resources, `_close`."""

    def __init__(self, name: str):
        self.name = name
        self.closed = False

    def read(self) -> Frame | None:
        """The next frame, or None when the source is exhausted."""
        if self.closed:
            raise CameraError(f"{self.name}: read after close")
        return self._read()

    @abstractmethod
    def _read(self) -> Frame | None: ...

    def _close(self) -> None:
        pass

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame


class LiveSource(FrameSource):
    """The newest frames of an opened capture (anything with read() and release()).

    A reader thread owns the capture; read() waits up to timeout_s for a frame newer than
    the last one returned. After `max_failures` failed reads in a row (a short pause after
    each) or a driver exception, the camera counts as stopped and read() raises
    CameraError with the reason.
    """

    def __init__(self, capture, name: str, timeout_s: float = 2.0, max_failures: int = 5,
                 latency_s: float = 0.0, clock: Callable[[], float] = time.monotonic):
        super().__init__(name)
        self.timeout_s, self.latency_s = timeout_s, latency_s
        self._capture, self._clock, self._max_failures = capture, clock, max_failures
        self._cond = threading.Condition()
        self._latest: tuple[np.ndarray, float] | None = None
        self._count = 0
        self._returned = 0
        self._failure: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera {name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        failures = 0
        while not self._stop.is_set():
            failure = None
            try:
                ok, image = self._capture.read()
            except Exception as error:  # a driver error ends the stream; read() reports it
                ok, image, failure = False, None, f"{type(error).__name__}: {error}"
            now = float(self._clock()) - self.latency_s
            with self._cond:
                if ok and image is not None:
                    failures = 0
                    self._latest = (image, now)
                    self._count += 1
                else:
                    failures += 1
                    if failure is None and failures >= self._max_failures:
                        failure = f"no frame in {failures} reads in a row"
                    self._failure = failure
                self._cond.notify_all()
            if failure:
                return
            if failures:
                time.sleep(_RETRY_PAUSE_S)

    def _read(self) -> Frame:
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while self._count == self._returned and self._failure is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CameraError(f"{self.name}: no frame within {self.timeout_s:g} s")
                self._cond.wait(left)
            if self._count == self._returned:
                raise CameraError(f"{self.name} stopped delivering frames: {self._failure}")
            image, capture_time = self._latest
            self._returned = self._count
            index = self._count - 1
        return Frame(to_grey(image), capture_time, index)

    def _close(self) -> None:
        self._stop.set()
        # A driver stuck inside read() cannot be interrupted; the daemon thread is then left
        # behind rather than hanging close().
        self._thread.join(timeout=self.timeout_s)
        if not self._thread.is_alive():
            self._capture.release()


def _capture_params(timeout_s: float) -> list[int]:
    ms = int(timeout_s * 1000)
    return [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]


def open_device(index: int, width: int | None = None, height: int | None = None, fps: float | None = None,
                timeout_s: float = 2.0, latency_s: float = 0.0) -> LiveSource:
    """A camera by device index (/dev/video<index> on Linux)."""
    capture = cv2.VideoCapture(index, cv2.CAP_ANY, _capture_params(timeout_s))
    if not capture.isOpened():
        raise CameraError(f"cannot open camera device {index}: no such camera or it is in use")
    for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                        (cv2.CAP_PROP_FPS, fps)):
        if value is not None:
            capture.set(prop, value)
    return LiveSource(capture, f"camera device {index}", timeout_s, latency_s=latency_s)


def open_stream(url: str, timeout_s: float = 5.0, latency_s: float = 0.0) -> LiveSource:
    """A network stream (rtsp://, http://, ...) read through FFmpeg."""
    capture = cv2.VideoCapture(url, cv2.CAP_FFMPEG, _capture_params(timeout_s))
    if not capture.isOpened():
        raise CameraError(f"cannot open camera stream {url}")
    return LiveSource(capture, f"camera stream {url}", timeout_s, latency_s=latency_s)


class VideoFileSource(FrameSource):
    """All frames of a video file, in order; capture times from the file's frame rate
    (or its timestamps when it states none), offset by start_time_s."""

    def __init__(self, path: str | Path, start_time_s: float = 0.0):
        path = Path(path)
        super().__init__(f"video file {path}")
        if not path.is_file():
            raise CameraError(f"video file {path} does not exist")
        self._capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        if not self._capture.isOpened():
            raise CameraError(f"cannot decode video file {path}")
        self._fps = self._capture.get(cv2.CAP_PROP_FPS) or 0.0
        self._start = start_time_s
        self._index = 0

    def _read(self) -> Frame | None:
        ok, image = self._capture.read()
        if not ok:
            return None
        # Index over the stated rate is exact for constant-rate recordings such as ours.
        t = self._index / self._fps if self._fps > 0 else self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        frame = Frame(to_grey(image), self._start + t, self._index)
        self._index += 1
        return frame

    def _close(self) -> None:
        self._capture.release()


def _read_timestamps(path: Path, count: int) -> np.ndarray:
    if not path.is_file():
        raise CameraError(f"recording has no {path}: one capture time in seconds per line")
    times = np.loadtxt(path, dtype=np.float64, ndmin=1)
    if len(times) != count:
        raise CameraError(f"{path} has {len(times)} times for {count} frames")
    return times


class RecordedSource(FrameSource):
    """Frames recorded losslessly: a directory of PNGs (sorted by name) or a .npy stack.

    Capture times come from timestamps.txt in the directory, or <stem>.timestamps.txt
    beside the .npy file. The .npy stack is memory-mapped, so long recordings load lazily.
    """

    def __init__(self, path: str | Path):
        path = Path(path)
        super().__init__(f"recording {path}")
        if path.is_dir():
            self._files = sorted(path.glob("*.png"))
            if not self._files:
                raise CameraError(f"recording {path} contains no .png frames")
            self._stack = None
            count, stamps = len(self._files), path / TIMESTAMPS_FILE
        elif path.suffix == ".npy" and path.is_file():
            self._stack = np.load(path, mmap_mode="r")
            if self._stack.ndim != 3 or self._stack.dtype != np.uint8:
                raise CameraError(f"{path}: need a uint8 (N, H, W) stack, got {self._stack.dtype} {self._stack.shape}")
            count, stamps = len(self._stack), path.with_name(f"{path.stem}.{TIMESTAMPS_FILE}")
        else:
            raise CameraError(f"recording {path} does not exist (a directory of PNGs or a .npy file)")
        self._times = _read_timestamps(stamps, count)
        self._index = 0

    def _read(self) -> Frame | None:
        k = self._index
        if k >= len(self._times):
            return None
        if self._stack is not None:
            image = np.array(self._stack[k])
        else:
            image = cv2.imread(str(self._files[k]), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise CameraError(f"cannot read frame {self._files[k]}")
            image = to_grey(image)
        self._index += 1
        return Frame(image, float(self._times[k]), k)


def write_recording(path: str | Path, frames: Sequence[Frame]) -> Path:
    """Write frames losslessly for RecordedSource: a .npy stack if path ends in .npy, else PNGs."""
    path = Path(path)
    times = np.array([f.capture_time_s for f in frames], dtype=np.float64)
    if path.suffix == ".npy":
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, np.stack([f.image for f in frames]))
        np.savetxt(path.with_name(f"{path.stem}.{TIMESTAMPS_FILE}"), times, fmt="%.6f")
    else:
        path.mkdir(parents=True, exist_ok=True)
        for k, frame in enumerate(frames):
            cv2.imwrite(str(path / f"frame{k:06d}.png"), frame.image)
        np.savetxt(path / TIMESTAMPS_FILE, times, fmt="%.6f")
    return path


def open_source(spec: str | int, timeout_s: float = 2.0) -> FrameSource:
    """A source from a command-line string: a device index ("0"), a URL ("rtsp://..."),
    a recording (a directory or .npy file) or a video file."""
    if isinstance(spec, int) or spec.isdigit():
        return open_device(int(spec), timeout_s=timeout_s)
    if "://" in spec:
        return open_stream(spec, timeout_s=max(timeout_s, 5.0))
    path = Path(spec)
    if path.is_dir() or path.suffix == ".npy":
        return RecordedSource(path)
    return VideoFileSource(path)
