"""Plane geometry on (N, 2) float arrays, one vector per row, in metres and radians."""

from __future__ import annotations

import numpy as np


def norm(v: np.ndarray) -> np.ndarray:
    """Lengths of the rows of v, shape v.shape[:-1]."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def normalize(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to unit length; zero rows stay zero."""
    n = norm(v)[..., None]
    return np.divide(v, n, out=np.zeros_like(v, dtype=float), where=n > 0)


def rotate90(v: np.ndarray) -> np.ndarray:
    """Rows of v turned +90 degrees (counter-clockwise)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products."""
    return np.einsum("...i,...i->...", a, b)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def bearing(heading: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Signed angle from unit heading rows to direction rows, counter-clockwise positive, in [-pi, pi]."""
    hx, hy = heading[..., 0], heading[..., 1]
    dx, dy = direction[..., 0], direction[..., 1]
    return np.arctan2(hx * dy - hy * dx, hx * dx + hy * dy)


def angle_of(v: np.ndarray) -> np.ndarray:
    """Direction angle of rows of v from +x."""
    return np.arctan2(v[..., 1], v[..., 0])


def unit(angle: np.ndarray) -> np.ndarray:
    """Unit vectors at the given angles from +x."""
    angle = np.asarray(angle, dtype=float)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)
