"""Reading and writing the user's files: bounded reads of regular files, atomic writes,
safe file names.

Every file a user hands the package (arena, lab, run state, metrics, checkpoint) is read
through `read_user_file`: a FIFO, a device such as /dev/zero or a file larger than any
real arena would otherwise hang the caller or exhaust its memory.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

MAX_FILE_BYTES = 16 * 1024 * 1024
"""Generous for a 10,000-obstacle arena (about 1.5 MB) or a lab file; far below a checkpoint's
replay, which is read by numpy from a file this module has checked (`check_regular_file`)."""


class UserFileError(ValueError):
    """A user file that cannot be read: `path` and `reason` say which and why."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{path}: {reason}")


def _open_regular(path: str | os.PathLike) -> int:
    """A descriptor of `path`, opened without blocking (a FIFO would wait for a writer) and
    only if it is a regular file (after following links)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise UserFileError(path, "no such file") from None
    except IsADirectoryError:
        raise UserFileError(path, "cannot read: is a folder, not a file") from None
    except (OSError, ValueError) as error:  # ValueError: a NUL in the path
        raise UserFileError(path, f"cannot read: {getattr(error, 'strerror', None) or error}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = "a folder" if stat.S_ISDIR(mode) else "a pipe" if stat.S_ISFIFO(mode) else "a device or socket"
        raise UserFileError(path, f"cannot read: is {kind}, not a regular file")
    return fd


def _check_size(path: str | os.PathLike, fd: int, max_bytes: int | None) -> None:
    size = os.fstat(fd).st_size
    if max_bytes is not None and size > max_bytes:
        raise UserFileError(path, f"cannot read: {size} bytes, more than the {max_bytes} this reads")


def check_regular_file(path: str | os.PathLike, max_bytes: int | None = None) -> None:
    """Raise UserFileError unless `path` is a regular file (of at most max_bytes, if given)."""
    fd = _open_regular(path)
    try:
        _check_size(path, fd, max_bytes)
    finally:
        os.close(fd)


def read_user_file(path: str | os.PathLike, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most max_bytes; UserFileError (path, reason) otherwise."""
    fd = _open_regular(path)
    try:
        os.set_blocking(fd, True)
        _check_size(path, fd, max_bytes)
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)  # the file may grow while it is read
    except OSError as error:
        raise UserFileError(path, f"cannot read: {error.strerror or error}") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise UserFileError(path, f"cannot read: more than the {max_bytes} bytes this reads")
    return data


def read_user_text(path: str | os.PathLike, max_bytes: int = MAX_FILE_BYTES) -> str:
    """`read_user_file` decoded as UTF-8, with a named error for other encodings."""
    data = read_user_file(path, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise UserFileError(path, f"is not UTF-8 text (byte {error.start})") from None


@contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[IO[bytes]]:
    """A binary file that replaces `path` only once fully written, so a killed run leaves
    either the old file or the new one, never half of one. Missing folders are made."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def safe_file_name(text: str, fallback: str = "unnamed") -> str:
    """`text` as one file name: letters, digits, '.', '-' and '_' kept, every other run of
    characters one '_'; no leading dot (so never '..' or a hidden file), at most 80 characters.

    >>> safe_file_name("../../tmp/x/escaped")
    'tmp_x_escaped'
    >>> safe_file_name("arena (b)")
    'arena_b'
    """
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._")[:80].strip("._")
    return name or fallback


def inside(folder: str | os.PathLike, name: str) -> Path:
    """folder / name, if that resolves to a place inside folder (links followed); otherwise
    ValueError: a name read from a file must not point elsewhere on disk."""
    base = Path(folder).resolve()
    path = (base / name).resolve() if isinstance(name, str) and name else base
    if not path.is_relative_to(base) or path == base:
        raise ValueError(f"{name!r} is not a file inside {folder}")
    return path
