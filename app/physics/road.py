"""The road as the vehicle sees it: columns of elevations at uniform knots, read piecewise-linearly.

Every road input of the package (a measured or synthetic profile, the road columns of a crossing,
the unit ramps of the method) is read with the one kernel here.  Sign convention: elevation
positive UP, in metres; x along the direction of travel, in metres, x = 0 at the start of the deck.

The rule.  Elevations ``e[k, ...]`` are given at the knots ``x_k = x0 + k*dx``, k = 0..K-1 (K >= 2);
any trailing axes are independent columns read at the same positions.  With ``u = (x - x0)/dx``:

* elevation: linear between knots, ``(1 - t) e[k] + t e[k+1]`` with ``k = floor(u)``,
  ``t = u - k``; flat outside, the first (last) knot's value before (after) the knots; at a knot
  exactly that knot's value;
* slope (d elevation / dx, dimensionless): the segment's slope inside a segment, 0 outside, and at
  a knot the mean of the two adjoining segments' slopes, the flat extension counting as a segment
  of slope 0, so half the one segment's slope at an end knot.  The mean is written
  ``(e[k+1] - e[k-1]) / (2 dx)`` (indices clamped to the knots, which is the flat extension): with
  it the trapezoidal rule's errors on the two steps that meet at a knot cancel, so the integrated
  slope the crossing's first-order-hold road input sees is exact at every step between knots
  (tests/test_road.py).

"On a knot".  A position within `KNOT_TOL` of a spacing of a knot is that knot (its elevation is
the knot's value, its slope the mean).  Positions are computed as ``x0 + k*dx`` or
``start + n*step``; their round-off is a few ulp of x, i.e. below 1e-11 of a 0.1 m spacing for
|x| <= 10 km (the furthest a profile may reach) and below 1e-12 within a 1 km approach, so 1e-9
leaves a margin of 100 or more.  It is far below the nearest a genuine off-knot position of a
crossing comes to a knot, one time step, ``1/substeps`` of a spacing (>= 1.4e-4 for every grid a
response set may have: 5 km/h at a 10 us step), and moves an elevation by at most 1e-9 of a
segment's rise, so snapping changes nothing a simulation can see.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

KNOT_SPACING_M = 0.1
"""Knot spacing of the unit-ramp method (physics notes section 4), m."""
KNOT_TOL = 1e-9
"""Distance from a knot, in spacings, within which a position is that knot (module docstring)."""

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


def _locate(
    x_m: npt.ArrayLike, x0_m: float, dx_m: float, n_knots: int
) -> tuple[FloatArray, IntArray, FloatArray, npt.NDArray[np.bool_]]:
    """``u`` snapped to a knot within `KNOT_TOL`, the segment ``k`` (0..K-2), ``t`` in [0, 1] and
    whether the position is on one of the knots, each of the shape of ``x_m``."""
    if n_knots < 2:
        raise ValueError(f"a piecewise-linear road needs at least 2 knots, got {n_knots}")
    u = (np.asarray(x_m, dtype=np.float64) - x0_m) / dx_m
    if not np.all(np.isfinite(u)):
        raise ValueError("x_m must be finite positions in metres")
    nearest = np.rint(u)
    near = np.abs(u - nearest) <= KNOT_TOL
    u = np.where(near, nearest, u)
    last = n_knots - 1
    clipped = np.clip(u, 0.0, float(last))
    k = np.minimum(clipped.astype(np.intp), last - 1)  # floor: clipped >= 0
    on_knot = near & (u >= 0.0) & (u <= last)
    return u, k, clipped - k, on_knot


def _columns(weight: FloatArray, table: FloatArray) -> FloatArray:
    """Per-position weights shaped to broadcast against ``table[index]`` (trailing column axes)."""
    return weight.reshape(weight.shape + (1,) * (table.ndim - 1))


def _table(elevation_m: npt.ArrayLike) -> FloatArray:
    table = np.asarray(elevation_m, dtype=np.float64)
    if table.ndim < 1:
        raise ValueError(f"elevation_m must have a knot axis first, got shape {table.shape}")
    return table


def _elevation(table: FloatArray, k: IntArray, t: FloatArray) -> FloatArray:
    # (1-t)*e_k + t*e_{k+1} returns e_{k+1} exactly at t = 1 (the last knot), e_k at t = 0.
    w = _columns(t, table)
    return np.asarray((1.0 - w) * table[k] + w * table[k + 1])


def _slope(
    table: FloatArray, dx_m: float, u: FloatArray, k: IntArray, on_knot: npt.NDArray[np.bool_]
) -> FloatArray:
    last = table.shape[0] - 1
    inside = (u > 0.0) & (u < last)
    # clipped before the integer cast: far outside the knots is flat all the same
    knot = np.rint(np.clip(u, -1.0, last + 1.0)).astype(np.intp)
    # on a knot: (e[j+1] - e[j-1]) / (2 dx), clamped; in a segment: (e[k+1] - e[k]) / dx; outside:
    # the same index twice, so exactly 0
    lo = np.where(on_knot, np.maximum(knot - 1, 0), np.where(inside, k, np.clip(knot, 0, last)))
    hi = np.where(on_knot, np.minimum(knot + 1, last), np.where(inside, k + 1, lo))
    scale = np.where(on_knot, 0.5 / dx_m, 1.0 / dx_m)
    return np.asarray((table[hi] - table[lo]) * _columns(scale, table))


def elevation_at(x_m: npt.ArrayLike, x0_m: float, dx_m: float, elevation_m: npt.ArrayLike) -> FloatArray:
    """Elevation of the piecewise-linear road (module docstring), m.

    Parameters
    ----------
    x_m : array_like
        Positions, m (any shape), finite.
    x0_m, dx_m : float
        First knot and knot spacing (> 0), m.
    elevation_m : array_like, shape (K, ...)
        Elevations at the K >= 2 knots, m; trailing axes are columns.

    Returns
    -------
    ndarray, shape ``x_m.shape + elevation_m.shape[1:]``
    """
    table = _table(elevation_m)
    _, k, t, _ = _locate(x_m, x0_m, dx_m, table.shape[0])
    return _elevation(table, k, t)


def slope_at(x_m: npt.ArrayLike, x0_m: float, dx_m: float, elevation_m: npt.ArrayLike) -> FloatArray:
    """Slope d(elevation)/dx of the piecewise-linear road (module docstring), dimensionless.

    Parameters and shape as `elevation_at`.
    """
    table = _table(elevation_m)
    u, k, _, on_knot = _locate(x_m, x0_m, dx_m, table.shape[0])
    return _slope(table, dx_m, u, k, on_knot)


def elevation_and_slope_at(
    x_m: npt.ArrayLike, x0_m: float, dx_m: float, elevation_m: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """`elevation_at` and `slope_at` from one location of the positions, m and dimensionless."""
    table = _table(elevation_m)
    u, k, t, on_knot = _locate(x_m, x0_m, dx_m, table.shape[0])
    return _elevation(table, k, t), _slope(table, dx_m, u, k, on_knot)
