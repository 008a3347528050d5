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
"""

from __future__ import annotations

import functools

import numpy as np

from dacoop.geometry import bearing, norm

LAYOUT_VERSION = "dacoop-obs-v1"
N_LOCAL = 5
SLOT_SIZE = 2
OUT_OF_RANGE_SLOT = (2.0, 0.0)


def observation_size(n_pursuers: int) -> int:
    return N_LOCAL + SLOT_SIZE * (n_pursuers - 1)


@functools.lru_cache(maxsize=None)
def others_index(n: int) -> np.ndarray:
    """(n, n-1) indices: row i lists the other pursuers in index order."""
    return np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp).reshape(n, n - 1)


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
    n = len(positions)
    # Every thing a pursuer looks at, as one (N, 1 + N, 2) array of vectors from it:
    # the obstacle point, the evader, then each other pursuer. One pass gives all
    # distances and bearings (the environment runs this every step, so calls are few).
    targets = np.empty((n, n + 1, 2))
    targets[:, 0] = obstacle_points
    targets[:, 1] = evader
    targets[:, 2:] = positions[others_index(n)]
    v = targets - positions[:, None, :]
    pairs = np.empty((n, n + 1, 2))
    pairs[..., 0] = norm(v) / scale_m
    pairs[..., 1] = bearing(headings[:, None, :], v) / np.pi
    teammates = pairs[:, 2:]
    teammates[teammates[..., 0] > sensing_range_m / scale_m] = OUT_OF_RANGE_SLOT
    obs = np.empty((n, observation_size(n)), dtype=np.float32)
    obs[:, :4] = pairs[:, :2].reshape(n, 4)
    obs[:, 4] = 1.0 if any_captured else 0.0
    obs[:, N_LOCAL:] = teammates.reshape(n, -1)
    return obs
