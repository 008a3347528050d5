"""The pursuers' controller (spec section 2): potential-field forces and wall following.

Owns the three force laws (attractive, repulsive, inter-individual), the wall-following rule
and ``apf_step``, which turns one DACOOP action (eta, lambda per pursuer) into new headings.
``repulsion_gain`` is the obstacle law itself, shared with the evader (which uses it with its own
eta, influence and radius).

All public functions but ``decide`` take and return ``(N, 2)`` float arrays, one pursuer per row,
in metres.
Inside, each law is written for one pursuer on Python complex numbers (x + iy: a length is
``abs``, a +90 degree turn a product with ``1j``, a dot product ``(a * b.conjugate()).real``).
The environment calls ``decide`` every step for a handful of pursuers, where one numpy call
costs more than all of a pursuer's arithmetic: plain complex numbers make it twice as fast as
the same laws on arrays for 3 pursuers, and as fast for 6, and ``decide`` takes and returns
them as they are (``apf_step`` is ``decide`` between arrays).

Example: one pursuer heading +y, evader straight ahead, wall 0.5 m to its left, eta = 0.15::

    >>> import numpy as np
    >>> from dacoop.sim.params import ApfParams
    >>> r = apf_step(np.array([[1.0, 1.0]]), np.array([[0.0, 1.0]]), np.array([1.0, 3.0]),
    ...              np.array([[0.5, 1.0]]), np.array([0.15]), np.array([0.5]), ApfParams())
    >>> r.F_r.round(4).tolist(), bool(r.wall_following[0])
    ([[1.1719, 0.0]], False)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dacoop.sim.geometry import as_complex, as_planar
from dacoop.sim.params import ApfParams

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


def repulsion_gain(distance_m: float, eta: float, influence_m: float, radius_m: float, floored: bool = True) -> float:
    """Scale k of the obstacle law F = k (x - x_o), for one centre distance.

    F = eta (1/s - 1/rho0) / s^2 (x - x_o) / d with s = d - radius, and 0 from d = rho0 on.
    The centre distance is floored at radius + MIN_SURFACE_GAP_M, which keeps the force finite
    (and zero at d = 0, where the direction is undefined). Unfloored, the law is the authors'
    release's (for comparisons): below d = radius it changes sign and attracts; only its
    divisions by zero, at exactly d = radius and d = 0, are guarded (with 1e-12).
    """
    if not distance_m < influence_m:
        return 0.0
    if floored:
        distance_m = max(distance_m, radius_m + MIN_SURFACE_GAP_M)
        surface_m = distance_m - radius_m
    else:
        surface_m = (distance_m - radius_m) or 1e-12
        distance_m = max(distance_m, 1e-12)
    return eta * (1.0 / surface_m - 1.0 / influence_m) / (surface_m * surface_m * distance_m)


# -- the laws for one pursuer, on complex numbers ------------------------------------------


def _attraction(z: complex, z_evader: complex) -> complex:
    to_evader = z_evader - z
    return to_evader / abs(to_evader)


def _repulsion(z: complex, z_obstacle: complex, eta: float, params: ApfParams) -> complex:
    away = z - z_obstacle
    return away * repulsion_gain(abs(away), eta, params.influence_m, params.robot_radius_m)


def _teammates(i: int, zs: list[complex], lam: float, params: ApfParams) -> complex:
    """F_in of pursuer i among the pursuers zs: the mean over those within sensing range."""
    zi, total, seen = zs[i], 0j, 0
    offset_m, gain, range_m = params.teammate_offset_m, params.teammate_gain, params.sensing_range_m
    # d floored so that d - offset >= MIN_SURFACE_GAP_M: overlapping teammates stay finite.
    floor_m = offset_m + MIN_SURFACE_GAP_M
    for j, zj in enumerate(zs):
        from_mate = zi - zj
        d = abs(from_mate)
        if j != i and d < range_m:
            floored = max(d, floor_m)
            total += (lam / (floored - offset_m) - gain) / floored * from_mate
            seen += 1
    return total / seen if seen else 0j


def _follow(
    f_a: complex, f_r: complex, f_in: complex, h: complex, params: ApfParams, side: int = 0
) -> tuple[complex, bool, bool]:
    """(F, wall_following, by_teammates): the wall-following rule. side 1 or -1 (a "dacoop-side"
    action's choice) takes side * R90 F_r where the rule fires, instead of the rule's side."""
    f_sum = f_a + f_r
    by_teammates = abs(f_in) >= params.wall_follow_threshold
    if (f_sum * f_a.conjugate()).real >= 0.0:
        return f_sum + f_in, False, by_teammates
    normal = 1j * f_r
    if side:
        return side * normal, True, by_teammates
    reference = f_in if by_teammates else h
    # n1 = R90 F_r where it points to the reference's side, else n2 = -n1.
    return normal * math.copysign(1.0, (normal * reference.conjugate()).real), True, by_teammates


# -- arrays in, arrays out -----------------------------------------------------------------


def _points(v: np.ndarray, name: str) -> list[complex]:
    return as_complex(v, name).tolist()


def per_pursuer(value, n: int) -> list[float]:
    """eta or lambda, a scalar or (N,), as N floats."""
    value = np.asarray(value, dtype=float)
    if value.ndim == 0:
        return [float(value)] * n
    if value.shape != (n,):
        raise ValueError(f"eta and lambda must be scalars or have shape ({n},), got {value.shape}")
    return value.tolist()


def attractive(positions: np.ndarray, evader: np.ndarray) -> np.ndarray:
    """(N, 2) unit vectors from each pursuer to the evader (undefined at the evader's very centre,
    which capture, at 0.2 m, keeps pursuers from reaching)."""
    z_evader = complex(evader[0], evader[1])
    return as_planar([_attraction(z, z_evader) for z in _points(positions, "positions")])


def repulsive(positions: np.ndarray, obstacle_points: np.ndarray, eta, params: ApfParams) -> np.ndarray:
    """(N, 2) obstacle forces from each pursuer's nearest obstacle point; eta is (N,) or a scalar."""
    zs, zo = _points(positions, "positions"), _points(obstacle_points, "obstacle_points")
    etas = per_pursuer(eta, len(zs))
    return as_planar([_repulsion(z, o, e, params) for z, o, e in zip(zs, zo, etas)])


def inter_individual(positions: np.ndarray, lam, params: ApfParams) -> np.ndarray:
    """(N, 2) teammate forces: the mean of (0.5 - lam_i / (d_ij - 0.2)) (x_j - x_i) / d_ij.

    Over the other pursuers (captured ones too) closer than the sensing range; 0 when none is.
    """
    zs = _points(positions, "positions")
    lams = per_pursuer(lam, len(zs))
    return as_planar([_teammates(i, zs, lams[i], params) for i in range(len(zs))])


def wall_follow(F_a, F_r, F_in, headings, params: ApfParams):
    """The vector each pursuer follows, (N, 2), with the wall_following and by_teammates flags.

    Where (F_a + F_r) . F_a < 0 the pursuer follows n1 = R90 F_r or n2 = -n1, whichever has a
    positive dot product with its heading when |F_in| < B, or with F_in otherwise; elsewhere it
    follows F_a + F_r + F_in.
    """
    rows = zip(_points(F_a, "F_a"), _points(F_r, "F_r"), _points(F_in, "F_in"), _points(headings, "headings"))
    f, wall_following, by_teammates = zip(*(_follow(a, r, i, h, params) for a, r, i, h in rows))
    return as_planar(list(f)), np.array(wall_following), np.array(by_teammates)


class Decision(NamedTuple):
    """One pursuer's APF decision, as complex numbers (the rows of an ``ApfResult``)."""

    F_a: complex
    F_r: complex
    F_in: complex
    F: complex
    heading: complex
    wall_following: bool
    by_teammates: bool


def decide(
    zs: list[complex],
    hs: list[complex],
    z_evader: complex,
    zo: list[complex],
    etas: list[float],
    lams: list[float],
    params: ApfParams,
    sides: list[int] | None = None,
) -> list[Decision]:
    """``apf_step`` on Python numbers, one Decision per pursuer: what the environment calls
    every step (it keeps its state as complex numbers, so no arrays are built on the way).
    sides: each pursuer's wall-following side (SIDE_SIGNS), None for the rule's."""
    decisions = []
    for i, (z, h) in enumerate(zip(zs, hs)):
        f_a = _attraction(z, z_evader)
        f_r = _repulsion(z, zo[i], etas[i], params)
        f_in = _teammates(i, zs, lams[i], params)
        f, wall_following, by_teammates = _follow(f_a, f_r, f_in, h, params, sides[i] if sides else 0)
        length = abs(f)
        # Where F is exactly zero the pursuer keeps its heading.
        decisions.append(Decision(f_a, f_r, f_in, f, f / length if length > 0.0 else h, wall_following, by_teammates))
    return decisions


def as_result(decisions: list[Decision]) -> ApfResult:
    """Decisions as one ApfResult of arrays."""
    n = len(decisions)
    v = as_planar(np.array([d[:5] for d in decisions], dtype=np.complex128).reshape(n, 5).T.copy())
    flag = np.array([d[5:] for d in decisions], dtype=bool).reshape(n, 2).T
    return ApfResult(v[0], v[1], v[2], v[3], v[4], flag[0], flag[1])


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
    zs, hs = _points(positions, "positions"), _points(headings, "headings")
    zo = _points(obstacle_points, "obstacle_points")
    n = len(zs)
    return as_result(decide(zs, hs, complex(evader[0], evader[1]), zo, per_pursuer(eta, n), per_pursuer(lam, n), params))
