"""Time for the robot loop: the real clock, or a virtual one that runs as fast as the machine goes.

The loop (`dacoop.robots.backend.RobotBackend`, `dacoop.robots.loop.Session`) reads the time and
waits for the next tick only through a `Clock`. `REAL_CLOCK` is `time.monotonic` and
`time.sleep`: the robots, cameras and serial threads live in real time. A `VirtualClock`'s time
passes only in `sleep()`, which runs the events scheduled meanwhile (a camera's frame, a command
reaching a robot) in time order, at their times: what the wait would have let happen, without
the wait. Only single-threaded worlds can run on it (`dacoop.robots.virtual`).

    >>> clock = VirtualClock()
    >>> clock.schedule(0.05, lambda: print(f"event at {clock.now():.2f} s"))
    >>> clock.sleep(0.1)
    event at 0.05 s
    >>> clock.now()
    0.1
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """What the loop needs of time: seconds on a monotonic scale, and waiting."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class RealClock:
    """The machine's monotonic clock and a real wait."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


REAL_CLOCK = RealClock()


class VirtualClock:
    """Time that passes only in sleep(); scheduled actions run in time order (ties in the
    order they were scheduled), each with now() at its time (or at once, if that has passed)."""

    def __init__(self, start_s: float = 0.0):
        self._now = float(start_s)
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def now(self) -> float:
        return self._now

    def schedule(self, at_s: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._events, (at_s, next(self._order), action))

    def sleep(self, seconds: float) -> None:
        end = self._now + max(0.0, seconds)
        while self._events and self._events[0][0] <= end:
            at_s, _, action = heapq.heappop(self._events)
            self._now = max(self._now, at_s)
            action()
        self._now = end
