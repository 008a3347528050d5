"""The pursuers' controller (spec section 2): potential-field forces and wall following.

Owns the three force laws (attractive, repulsive, inter-individual), the wall-following rule
and ``apf_step``, which turns one DACOOP action (eta, lambda per pursuer) into new headings.
``repulsion_gain`` is the obstacle law itself, shared with the evader (which uses it with its own
eta, influence and radius).

All public functions take and return ``(N, 2)`` float arrays, one pursuer per row, in metres.
Internally a 2-vector is one complex number (x + iy): a length is ``abs``, a +90 degree turn is
a product with ``1j`` and a dot product is ``(a * b.conjugate()).real``, which keeps
``apf_step`` to a few numpy calls (it runs every environment step).

Example: one pursuer heading +y, evader straight ahead, wall 0.5 m to its left, eta = 0.15::

    >>> import numpy as np
    >>> from dacoop.params import ApfParams
    >>> r = apf_step(np.array([[1.0, 1.0]]), np.array([[0.0, 1.0]]), np.array([1.0, 3.0]),
    ...              np.array([[0.5, 1.0]]), np.array([0.15]), np.array([0.5]), ApfParams())
    >>> r.F_r.round(4).tolist(), bool(r.wall_following[0])
    ([[1.1719, 0.0]], False)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dacoop.params import ApfParams

MIN_SURFACE_GAP_M = 1e-3
"""Floor on the gaps the laws divide by: the surface distance ``d - radius`` of the obstacle law
and the ``d_ij - 0.2`` of the teammate law. Bodies that overlap (which solid walls and the
collision rule prevent, so no reference case has one) then get a large, finite push apart
instead of a division by zero or, past zero, a sign flip that would pull them together."""


class ApfResult(NamedTuple):
    """One APF decision for every pursuer; vectors are ``(N, 2)``, flags ``(N,)``."""

    F_a: np.ndarray
    F_r: np.ndarray
    F_in: np.ndarray
    F: np.ndarray
    """The vector actually followed, before normalising (the wall-following normal or the sum)."""
    heading: np.ndarray
    """F / |F|; where F is exactly zero the pursuer keeps its heading."""
    wall_following: np.ndarray
    by_teammates: np.ndarray
    """|F_in| >= B: wall following (where it fires) takes the side of F_in, not of the heading."""


def repulsion_gain(distance_m, eta, influence_m: float, radius_m: float):
    """Scale k of the obstacle law F = k (x - x_o), for a float or an array of centre distances.

    F = eta (1/s - 1/rho0) / s^2 (x - x_o) / d with s = d - radius, and 0 from d = rho0 on.
    The centre distance is floored at radius + MIN_SURFACE_GAP_M, which keeps the force finite
    (and zero at d = 0, where the direction is undefined).
    """
    clamped_m = np.maximum(distance_m, radius_m + MIN_SURFACE_GAP_M)
    surface_m = clamped_m - radius_m
    return eta * (1.0 / surface_m - 1.0 / influence_m) / (surface_m * surface_m * clamped_m) * (
        distance_m < influence_m
    )


def _complex(v: np.ndarray, name: str) -> np.ndarray:
    """(N, 2) floats as (N,) complex x + iy (a view when v is already contiguous float64)."""
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {v.shape}")
    return v.view(np.complex128)[:, 0]


def _planar(z: np.ndarray) -> np.ndarray:
    """(N,) complex as (N, 2) floats (a view)."""
    return z[..., None].view(np.float64)


def _attractive(z: np.ndarray, z_evader: complex) -> np.ndarray:
    to_evader = z_evader - z
    return to_evader / np.abs(to_evader)


def _repulsive(z: np.ndarray, z_obstacle: np.ndarray, eta, params: ApfParams) -> np.ndarray:
    away = z - z_obstacle
    return away * repulsion_gain(np.abs(away), eta, params.influence_m, params.robot_radius_m)


def _inter_individual(z: np.ndarray, lam: np.ndarray, params: ApfParams) -> np.ndarray:
    from_mate = np.subtract.outer(z, z)  # [i, j] = x_i - x_j
    d = np.abs(from_mate)
    # i itself is in range; its term vanishes (from_mate[i, i] = 0) and the count drops it.
    seen = d < params.sensing_range_m
    # d floored so that d - offset >= MIN_SURFACE_GAP_M: overlapping teammates stay finite.
    floored = np.maximum(d, params.teammate_offset_m + MIN_SURFACE_GAP_M)
    weight = (lam[:, None] / (floored - params.teammate_offset_m) - params.teammate_gain) / floored * seen
    others = np.maximum(seen.sum(axis=1, dtype=np.float64) - 1.0, 1.0)
    return (weight * from_mate).sum(axis=1) / others


def attractive(positions: np.ndarray, evader: np.ndarray) -> np.ndarray:
    """(N, 2) unit vectors from each pursuer to the evader (undefined at the evader's very centre,
    which capture, at 0.2 m, keeps pursuers from reaching)."""
    return _planar(_attractive(_complex(positions, "positions"), complex(evader[0], evader[1])))


def repulsive(positions: np.ndarray, obstacle_points: np.ndarray, eta, params: ApfParams) -> np.ndarray:
    """(N, 2) obstacle forces from each pursuer's nearest obstacle point; eta is (N,) or a scalar."""
    z_obstacle = _complex(obstacle_points, "obstacle_points")
    return _planar(_repulsive(_complex(positions, "positions"), z_obstacle, eta, params))


def inter_individual(positions: np.ndarray, lam: np.ndarray, params: ApfParams) -> np.ndarray:
    """(N, 2) teammate forces: the mean of (0.5 - lam_i / (d_ij - 0.2)) (x_j - x_i) / d_ij.

    Over the other pursuers (captured ones too) closer than the sensing range; 0 when none is.
    """
    return _planar(_inter_individual(_complex(positions, "positions"), np.asarray(lam, dtype=float), params))


def _wall_follow(f_a, f_r, f_in, h, params: ApfParams):
    """(F, wall_following, by_teammates) on complex vectors."""
    f_sum = f_a + f_r
    f = f_sum + f_in
    wall_following = (f_sum * f_a.conjugate()).real < 0.0
    by_teammates = np.abs(f_in) >= params.wall_follow_threshold
    if np.count_nonzero(wall_following):  # rare: most steps skip the normals
        normal = 1j * f_r
        side = np.where(by_teammates, f_in, h)
        # n1 = R90 F_r where it points to the reference's side, else n2 = -n1.
        normal *= np.copysign(1.0, (normal * side.conjugate()).real)
        f = np.where(wall_following, normal, f)
    return f, wall_following, by_teammates


def wall_follow(F_a, F_r, F_in, headings, params: ApfParams):
    """The vector each pursuer follows, (N, 2), with the wall_following and by_teammates flags.

    Where (F_a + F_r) . F_a < 0 the pursuer follows n1 = R90 F_r or n2 = -n1, whichever has a
    positive dot product with its heading when |F_in| < B, or with F_in otherwise; elsewhere it
    follows F_a + F_r + F_in.
    """
    f, wall_following, by_teammates = _wall_follow(
        _complex(F_a, "F_a"), _complex(F_r, "F_r"), _complex(F_in, "F_in"), _complex(headings, "headings"),
        params,
    )
    return _planar(f), wall_following, by_teammates


def apf_step(
    positions: np.ndarray,
    headings: np.ndarray,
    evader: np.ndarray,
    obstacle_points: np.ndarray,
    eta: np.ndarray,
    lam: np.ndarray,
    params: ApfParams,
) -> ApfResult:
    """One APF decision for N pursuers at positions (N, 2) with unit headings (N, 2).

    evader (2,) is the evader's centre, obstacle_points (N, 2) each pursuer's nearest obstacle
    point (captured pursuers included), eta and lam (N,) the chosen action's parameters.
    """
    z = _complex(positions, "positions")
    h = _complex(headings, "headings")
    f_a = _attractive(z, complex(evader[0], evader[1]))
    f_r = _repulsive(z, _complex(obstacle_points, "obstacle_points"), eta, params)
    f_in = _inter_individual(z, np.asarray(lam, dtype=float), params)
    f, wall_following, by_teammates = _wall_follow(f_a, f_r, f_in, h, params)
    length = np.abs(f)
    if np.count_nonzero(length) == len(length):
        heading = f / length
    else:
        heading = np.divide(f, length, out=h.copy(), where=length > 0.0)
    return ApfResult(
        _planar(f_a), _planar(f_r), _planar(f_in), _planar(f), _planar(heading), wall_following, by_teammates,
    )
