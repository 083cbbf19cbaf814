"""Where bridges are: great-circle distances and the corridor ahead of a truck.

Pure numerics on WGS84 degrees, with the Earth as a sphere of the mean radius: over the 10 km of
a corridor the sphere's distances differ from the ellipsoid's by at most 0.5 %, and the corridor's
30 m half-width is a tolerance of the road, not of geodesy.

The corridor is a rectangle in a local tangent plane at the truck (x east, y north, metres; an
azimuthal equidistant projection, so distances from the truck are exact on the sphere and
directions from it true): ``0 <= along <= distance_m`` along the heading and ``|across| <=
half_width_m``.  A deck, the straight segment from its start to its end, is ahead if any part of it
lies in the rectangle (Liang-Barsky clipping, for all bridges at once).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

EARTH_RADIUS_M = 6_371_008.8  # IUGG mean radius
CORRIDOR_HALF_WIDTH_M = 30.0


def distance_m(lat1: ArrayLike, lon1: ArrayLike, lat2: ArrayLike, lon2: ArrayLike) -> np.ndarray:
    """Great-circle distance (haversine), degrees in, metres out, elementwise."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    h = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def local_xy_m(lat0: float, lon0: float, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """East and north of (lat0, lon0), metres: the azimuthal equidistant projection about it (the
    distance and the initial bearing from it to each point)."""
    d = distance_m(np.full_like(lat, lat0), np.full_like(lon, lon0), lat, lon)
    p0, p = math.radians(lat0), np.radians(lat)
    dl = np.radians(lon - lon0)
    bearing = np.arctan2(
        np.sin(dl) * np.cos(p), math.cos(p0) * np.sin(p) - math.sin(p0) * np.cos(p) * np.cos(dl)
    )
    return d * np.sin(bearing), d * np.cos(bearing)


def destination(lat: float, lon: float, bearing_deg: float, d_m: float) -> tuple[float, float]:
    """The point ``d_m`` from (lat, lon) along the initial bearing (great circle), longitude in
    [-180, 180)."""
    p1, l1, b, a = math.radians(lat), math.radians(lon), math.radians(bearing_deg), d_m / EARTH_RADIUS_M
    p2 = math.asin(math.sin(p1) * math.cos(a) + math.cos(p1) * math.sin(a) * math.cos(b))
    l2 = l1 + math.atan2(math.sin(b) * math.sin(a) * math.cos(p1), math.cos(a) - math.sin(p1) * math.sin(p2))
    return math.degrees(p2), (math.degrees(l2) + 540.0) % 360.0 - 180.0


def corridor_box(
    lat0: float, lon0: float, heading_deg: float, corridor_m: float, margin_m: float
) -> tuple[float, float, list[tuple[float, float]]]:
    """Latitude bounds and longitude ranges (two where the box crosses +-180) of every point within
    ``margin_m`` of the corridor ahead (its half-width included in the margin): a prefilter that
    an index on the coordinates can serve."""
    corners = [
        destination(*destination(lat0, lon0, heading_deg, along), heading_deg + 90.0, across)
        for along in (-margin_m, corridor_m + margin_m)
        for across in (-margin_m, margin_m)
    ]
    lats = [c[0] for c in corners]
    lat_lo, lat_hi = min(lats), max(lats)
    if lat_lo <= -89.0 or lat_hi >= 89.0 or corridor_m + 2 * margin_m > 0.01 * EARTH_RADIUS_M:
        # near a pole (or a corridor of continental size) the corners do not bound the box
        dlat = math.degrees((corridor_m + margin_m) / EARTH_RADIUS_M)
        return max(-90.0, lat0 - dlat), min(90.0, lat0 + dlat), [(-180.0, 180.0)]
    # the corridor is straight on the sphere; between its corners a parallel bulges poleward by
    # at most (length^2 tan(lat) / 8R) (1 m at 10 km and 60 degrees): inside the margin
    offsets = [(c[1] - lon0 + 540.0) % 360.0 - 180.0 for c in corners]  # unwrapped about lon0
    lo, hi = lon0 + min(offsets), lon0 + max(offsets)
    if lo < -180.0:
        return lat_lo, lat_hi, [(lo + 360.0, 180.0), (-180.0, hi)]
    if hi > 180.0:
        return lat_lo, lat_hi, [(lo, 180.0), (-180.0, hi - 360.0)]
    return lat_lo, lat_hi, [(lo, hi)]


def decks_ahead(
    lat0: float,
    lon0: float,
    heading_deg: float,
    corridor_m: float,
    start_lat: np.ndarray,
    start_lon: np.ndarray,
    end_lat: np.ndarray,
    end_lon: np.ndarray,
    half_width_m: float = CORRIDOR_HALF_WIDTH_M,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which decks (segments start -> end) have a part in the corridor ahead, the distance from the
    truck to each deck's nearer end (great circle, metres), and whether the heading runs from the
    deck's start to its end (within 90 degrees), all per deck."""
    sx, sy = local_xy_m(lat0, lon0, start_lat, start_lon)
    ex, ey = local_xy_m(lat0, lon0, end_lat, end_lon)
    h = math.radians(heading_deg)
    ux, uy = math.sin(h), math.cos(h)  # along the heading (clockwise from north)
    # along and across the heading (across positive to the right)
    a0, c0 = sx * ux + sy * uy, sx * uy - sy * ux
    a1, c1 = ex * ux + ey * uy, ex * uy - ey * ux
    inside = _clip(a0, c0, a1 - a0, c1 - c0, 0.0, corridor_m, -half_width_m, half_width_m)
    nearer = np.minimum(np.hypot(sx, sy), np.hypot(ex, ey))
    forward = (a1 - a0) >= 0.0
    return inside, nearer, forward


def _clip(
    x0: np.ndarray,
    y0: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    x_lo: float,
    x_hi: float,
    y_lo: float,
    y_hi: float,
) -> np.ndarray:
    """Whether the segments ``(x0, y0) + t (dx, dy)``, 0 <= t <= 1, meet the rectangle (Liang-Barsky)."""
    t_lo = np.zeros_like(x0)
    t_hi = np.ones_like(x0)
    ok = np.ones(x0.shape, dtype=bool)
    for p, q in ((-dx, x0 - x_lo), (dx, x_hi - x0), (-dy, y0 - y_lo), (dy, y_hi - y0)):
        parallel = p == 0
        ok &= ~(parallel & (q < 0))  # parallel to this edge and outside it
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
        entering, leaving = (p < 0) & ~parallel, (p > 0) & ~parallel
        t_lo = np.where(entering, np.maximum(t_lo, t), t_lo)
        t_hi = np.where(leaving, np.minimum(t_hi, t), t_hi)
    return ok & (t_lo <= t_hi)
