"""A range scan: each pursuer's free distance along rays fanned evenly around its heading,
to the arena's walls and obstacles, from their exact outlines, capped at the scan's range.

Ray j points 2 pi j / n_rays counter-clockwise of the heading, so ray 0 looks ahead. The
distances are measured from the robot's centre. Robots are not in the scan: the observation
gives the teammates and the evader on their own.

    geometry = ScanGeometry.of(arena)
    distances = range_scan(geometry, positions, headings)  # complex (N,) in; (N, 16) metres out
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dacoop.sim.arena import Arena, Circle

N_RAYS = 16
RANGE_M = 2.0


@dataclass(frozen=True)
class ScanGeometry:
    """What a ray can hit: straight edges and circles, as complex numbers x + iy."""

    starts: np.ndarray
    """(S,) each edge's first end."""
    edges: np.ndarray
    """(S,) each edge's vector, from its first end to its second."""
    centres: np.ndarray
    """(C,) the circles' centres."""
    radii: np.ndarray
    """(C,) their radii, m."""

    @classmethod
    def of(cls, arena: Arena) -> ScanGeometry:
        width, height = arena.size_m
        outlines = [[(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)]]
        circles = [ob for ob in arena.obstacles if isinstance(ob, Circle)]
        outlines += [ob.polygon_vertices() for ob in arena.obstacles if not isinstance(ob, Circle)]
        corners = [complex(x, y) for outline in outlines for x, y in outline]
        ends = [complex(x, y) for outline in outlines for x, y in outline[1:] + outline[:1]]
        starts = np.array(corners, dtype=complex)
        return cls(
            starts=starts,
            edges=np.array(ends, dtype=complex) - starts,
            centres=np.array([complex(*c.center_m) for c in circles], dtype=complex),
            radii=np.array([c.radius_m for c in circles], dtype=float),
        )


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (u.conjugate() * v).imag


def range_scan(
    geometry: ScanGeometry,
    positions: np.ndarray,
    headings: np.ndarray,
    n_rays: int = N_RAYS,
    range_m: float = RANGE_M,
) -> np.ndarray:
    """Free distance (N, n_rays), m, along the rays of pursuers at positions (N,) with unit
    headings (N,), both complex numbers x + iy (the environment's own form), at most range_m."""
    fan = np.exp(2j * np.pi * np.arange(n_rays) / n_rays)
    origins = positions[:, None, None]
    rays = (headings[:, None] * fan[None, :])[:, :, None]
    # Edges: origin + s ray = start + t edge, for s >= 0 and 0 <= t <= 1.
    to_start = geometry.starts - origins
    with np.errstate(divide="ignore", invalid="ignore"):
        denominator = _cross(rays, geometry.edges)
        s = _cross(to_start, geometry.edges) / denominator
        t = _cross(to_start, rays) / denominator
    hits = np.where((denominator != 0.0) & (s >= 0.0) & (t >= 0.0) & (t <= 1.0), s, np.inf)
    nearest = hits.min(axis=2, initial=range_m)
    if len(geometry.radii):
        # Circles: |origin + s ray - centre| = radius, the first root s >= 0.
        offset = origins - geometry.centres
        b = (rays.conjugate() * offset).real
        discriminant = b * b - (np.abs(offset) ** 2 - geometry.radii**2)
        root = np.sqrt(np.maximum(discriminant, 0.0))
        near, far = -b - root, -b + root
        s = np.where(near >= 0.0, near, far)
        hits = np.where((discriminant >= 0.0) & (s >= 0.0), s, np.inf)
        nearest = np.minimum(nearest, hits.min(axis=2))
    return nearest
