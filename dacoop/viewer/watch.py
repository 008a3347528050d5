"""Watching the arena file the viewer runs, so saving it in an editor reloads it.

`ArenaWatcher.poll()` is called from the simulation thread; at most every `interval_s` it
compares the file's modification time and size with the last look. When they changed it
loads the file and returns an `ArenaUpdate`: the new arena, or the loader's message (file,
field, reason) when the file is broken. A broken file changes nothing else: the caller keeps
running its last good arena.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from dacoop.sim.arena import ARENAS, Arena, ArenaError, load_arena, shipped_arenas

POLL_INTERVAL_S = 0.5


def arena_file(source: str | os.PathLike) -> Path | None:
    """The file behind an arena source: a shipped name's JSON in arenas/, or the path itself."""
    if isinstance(source, str) and source in shipped_arenas():
        # dacoop.sim.arena resolves names this way; a shipped arena inside a zip has no file to watch.
        file = ARENAS.file(source)
        return file if file.is_file() else None
    return Path(source)


@dataclass(frozen=True)
class ArenaUpdate:
    arena: Arena | None
    """The reloaded arena, or None when the file is broken."""
    error: str | None = None
    """ArenaError's message: one `file: field: reason` line per problem."""


class ArenaWatcher:
    """Reports each change of one arena file as an ArenaUpdate."""

    def __init__(self, source: str | os.PathLike, interval_s: float = POLL_INTERVAL_S):
        self.source = source
        self.path = arena_file(source)
        self.interval_s = interval_s
        self._next_s = 0.0
        self._signature = self._stat()

    def _stat(self) -> tuple[int, int] | None:
        try:
            st = self.path.stat() if self.path is not None else None
        except OSError:
            return None
        return None if st is None else (st.st_mtime_ns, st.st_size)

    def poll(self) -> ArenaUpdate | None:
        """An update if the file changed since the last look, else None (cheap between looks)."""
        now = time.monotonic()
        if self.path is None or now < self._next_s:
            return None
        self._next_s = now + self.interval_s
        signature = self._stat()
        if signature == self._signature:
            return None
        self._signature = signature
        try:
            return ArenaUpdate(load_arena(self.path))
        except ArenaError as error:
            return ArenaUpdate(None, str(error))
