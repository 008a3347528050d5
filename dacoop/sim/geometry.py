"""Plane geometry on (N, 2) float arrays, one vector per row, in metres and radians.

The per-step laws also use a 2-vector as one complex number x + iy (``as_complex``): a length
is ``abs``, a direction ``np.angle``, a +90 degree turn a product with ``1j`` and a dot product
``(a * b.conjugate()).real``. On arrays of a few rows one numpy call costs more than the
arithmetic, and the complex form needs about half the calls.
"""

from __future__ import annotations

import numpy as np


def as_complex(v: np.ndarray, name: str = "vectors") -> np.ndarray:
    """(N, 2) floats as (N,) complex x + iy (a view when v is already contiguous float64)."""
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {v.shape}")
    return v.view(np.complex128)[:, 0]


def as_planar(z) -> np.ndarray:
    """(...,) complex, an array or a list, as (..., 2) floats (a view of the array)."""
    return np.asarray(z, dtype=np.complex128)[..., None].view(np.float64)


def norm(v: np.ndarray) -> np.ndarray:
    """Lengths of the rows of v, shape v.shape[:-1]."""
    return np.hypot(v[..., 0], v[..., 1])


def normalize(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to unit length; zero rows stay zero."""
    n = norm(v)[..., None]
    return np.divide(v, n, out=np.zeros_like(v, dtype=float), where=n > 0)


def rotate90(v: np.ndarray) -> np.ndarray:
    """Rows of v turned +90 degrees (counter-clockwise)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def angle_of(v: np.ndarray) -> np.ndarray:
    """Direction angle of rows of v from +x."""
    return np.arctan2(v[..., 1], v[..., 0])


def unit(angle: np.ndarray) -> np.ndarray:
    """Unit vectors at the given angles from +x."""
    angle = np.asarray(angle, dtype=float)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)
