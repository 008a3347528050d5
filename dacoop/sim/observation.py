"""What a pursuer sees (spec section 4): one float32 row per pursuer.

| index | value |
|---|---|
| 0 | centre distance to the nearest obstacle point (virtual obstacles included) / 5 m |
| 1 | bearing of that point / pi |
| 2 | distance to the evader / 5 m |
| 3 | bearing of the evader / pi |
| 4 | 1 if any pursuer has captured, else 0 |
| 5+2k, 6+2k | k-th other pursuer in index order: distance / 5 m and bearing / pi within the sensing range, else 2.0 and 0.0 |

Bearings are measured from the pursuer's current heading, counter-clockwise positive.

That is the paper's layout ("paper", version dacoop-obs-v1). The "scan" layout (dacoop-scan-v1,
issue 28) puts after the first five numbers a range scan (``dacoop.sim.scan``: 16 free
distances / 2 m, ray 0 ahead, counter-clockwise) and the number of teammates / 5, then the
same teammate slots: it tells a wall that ends from a dead end, and the team size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dacoop.sim.geometry import as_complex
from dacoop.sim.scan import N_RAYS

LAYOUT_VERSION = "dacoop-obs-v1"
N_LOCAL = 5
SLOT_SIZE = 2
OUT_OF_RANGE_SLOT = (2.0, 0.0)
MAX_TEAMMATES = 5
"""The scan layout's team-size number is teammates / MAX_TEAMMATES: 1 for a team of 6."""


@dataclass(frozen=True)
class Layout:
    """An observation layout: the version checkpoints record, and how many numbers come
    before the teammate slots."""

    version: str
    n_local: int
    extends: str | None = None
    """The layout whose local numbers this one's begin with (a policy of that layout can be
    widened to this one: dacoop.control.policy.widen)."""


LAYOUTS = {
    "paper": Layout(LAYOUT_VERSION, N_LOCAL),
    "scan": Layout("dacoop-scan-v1", N_LOCAL + N_RAYS + 1, extends="paper"),
}


def layout_of_version(version: str) -> str:
    """The name in LAYOUTS of a layout version; ValueError naming the known ones."""
    for name, layout in LAYOUTS.items():
        if layout.version == version:
            return name
    known = ", ".join(layout.version for layout in LAYOUTS.values())
    raise ValueError(f"observation layout {version!r} is not one this code reads ({known})")


def observation_size(n_pursuers: int, layout: str = "paper") -> int:
    return LAYOUTS[layout].n_local + SLOT_SIZE * (n_pursuers - 1)


def with_scan(obs: np.ndarray, scan_m: np.ndarray, range_m: float) -> np.ndarray:
    """The scan layout's rows (N, 22 + 2 (N - 1)) from the paper's rows obs and the scan (N, rays), m."""
    n = len(obs)
    teammates = np.full((n, 1), (n - 1) / MAX_TEAMMATES, dtype=np.float32)
    scan = (np.asarray(scan_m) / range_m).astype(np.float32)
    return np.concatenate([obs[:, :N_LOCAL], scan, teammates, obs[:, N_LOCAL:]], axis=1)


def observe(
    positions: np.ndarray,
    headings: np.ndarray,
    evader: np.ndarray,
    obstacle_points: np.ndarray,
    any_captured: bool,
    sensing_range_m: float,
    scale_m: float,
) -> np.ndarray:
    """Observations (N, 5 + 2 (N - 1)) of pursuers at positions (N, 2) with unit headings (N, 2).

    obstacle_points (N, 2) is each pursuer's nearest obstacle point, virtual obstacles included.
    """
    zs, hs = as_complex(positions, "positions").tolist(), as_complex(headings, "headings").tolist()
    zo = as_complex(obstacle_points, "obstacle_points").tolist()
    return observe_complex(zs, hs, complex(evader[0], evader[1]), zo, any_captured, sensing_range_m, scale_m)


def observe_complex(
    zs: list[complex],
    hs: list[complex],
    z_evader: complex,
    zo: list[complex],
    any_captured: bool,
    sensing_range_m: float,
    scale_m: float,
) -> np.ndarray:
    """``observe`` with positions, headings and obstacle points as Python complex numbers x + iy
    (the environment's own state, so no arrays are built on the way in)."""
    captured = 1.0 if any_captured else 0.0
    # One pursuer at a time on Python complex numbers: for a handful of pursuers this is half
    # the cost of the same on arrays (see dacoop.sim.forces). The bearing of v seen from heading h
    # is the angle of v h*.
    rows = []
    for i, (z, h) in enumerate(zip(zs, hs)):
        back = h.conjugate()
        row = []
        for target in (zo[i], z_evader):
            v = target - z
            w = v * back
            row += (abs(v) / scale_m, math.atan2(w.imag, w.real) / math.pi)
        row.append(captured)
        for j, mate in enumerate(zs):
            if j == i:
                continue
            v = mate - z
            distance = abs(v)
            if distance > sensing_range_m:
                row += OUT_OF_RANGE_SLOT
            else:
                w = v * back
                row += (distance / scale_m, math.atan2(w.imag, w.real) / math.pi)
        rows.append(row)
    return np.array(rows, dtype=np.float32).reshape(len(zs), observation_size(len(zs)))
