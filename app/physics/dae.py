"""The Dynamic Amplification Estimate (notes §4, eq. 18) from a response set, and the optimal damping.

For a profile and speed:

1. the profile, interpolated linearly onto the set's 0.1 m knots, gives the ramp scale factors
   ``s_k = (r_k - r_{k+1}) / h_unit`` (eq. 16-17);
2. at each speed node of the interpolation stencil and each damping node, (18) is evaluated as one
   product with the block's columns: ``M = [M_f | Psi | D] [1; E^T s; s_direct]``
   (see :mod:`app.physics.responses`);
3. the histories are interpolated to the speed by cubic Lagrange interpolation between the uniform
   speed nodes (4 nodes; 1 at a node), then to any damping by barycentric interpolation on the
   Chebyshev-Lobatto nodes in ``theta = c/(c + c_ref)``; ``DAE(c) = max over rows of M(c)``;
4. ``c_hat`` minimises DAE over the damping range: the curve on a fine grid, then a bounded scalar
   minimisation between the neighbours of the best grid point, so ``c_hat`` is continuous.

The robust variant minimises ``max over the speed band of DAE(c, v)``, the band sampled every
0.25 km/h and at its ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import minimize_scalar

from app.physics.beam import Bridge
from app.physics.crossing import KNOT_SPACING_M, CrossingResult, ProfileRoad, simulate_crossing
from app.physics.profiles import H_UNIT_M, RoadProfile
from app.physics.responses import ResponseError, ResponseSet, fingerprint
from app.physics.vehicle import VehicleModel

CURVE_POINTS = 161
BAND_STEP_KMH = 0.25
# A coarse (knot) row outside the window within this much of the window's max flags the result:
# between knots the moment can exceed its knot samples by ~0.02 M0 on a class D road (measured).
WINDOW_MARGIN = 0.05


@dataclass(frozen=True, eq=False)
class DaeResult:
    """DAE over the damping range for one profile and speed (or speed band), and its minimum.

    ``at_bound`` says when the optimum is at the range's lower or upper end: the method then wants
    a damping outside the damper's range.  ``peak_in_window`` is False when a peak outside the
    set's time window may have been missed (see `WINDOW_MARGIN`).
    """

    speed_kmh: float
    speed_band_kmh: tuple[float, float] | None
    damping_kns_m: np.ndarray
    dae: np.ndarray
    optimal_damping_kns_m: float
    dae_optimal: float
    passive_damping_kns_m: float
    dae_passive: float
    at_bound: Literal["lower", "upper"] | None
    peak_in_window: bool


def ramp_scale_factors(rs: ResponseSet, profile: RoadProfile) -> np.ndarray:
    """``s_k`` on the set's knots (K,), from a profile that covers its approach and deck.

    The profile is interpolated linearly at the knots (no filtering here: see `prepare_profile`).
    """
    lay = rs.layout
    start, end = float(lay.ramp_x_m[0]), lay.profile_end_m
    tol = 1e-6
    if profile.x0_m > start + tol or profile.end_m < end - tol:
        missing = []
        if profile.x0_m > start + tol:
            missing.append(f"{profile.x0_m - start:.3f} m of approach before x = {profile.x0_m:g} m")
        if profile.end_m < end - tol:
            missing.append(f"{end - profile.end_m:.3f} m after x = {profile.end_m:g} m")
        raise ResponseError(
            f"profile must cover the approach and deck, x from {start:g} m to {end:g} m; "
            f"it covers {profile.x0_m:g} m to {profile.end_m:g} m ({' and '.join(missing)} missing)"
        )
    knots = np.append(lay.ramp_x_m, end)
    r = profile.elevation_at(knots)
    return (r[:-1] - r[1:]) / H_UNIT_M


def speed_weights(rs: ResponseSet, speed_kmh: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed-node indices and cubic Lagrange weights (one node, weight 1, at a node)."""
    grid = rs.grid
    lo, hi = grid.speed_min_kmh, grid.speed_max_kmh
    if not (math.isfinite(speed_kmh) and lo - 1e-9 <= speed_kmh <= hi + 1e-9):
        raise ResponseError(
            f"speed_kmh must be within the response set's {lo:g}-{hi:g} km/h, got {speed_kmh}; "
            "precompute a set that covers it"
        )
    n = grid.n_speeds
    t = (speed_kmh - lo) / (hi - lo) * (n - 1)
    nearest = round(t)
    if abs(t - nearest) < 1e-9:
        return np.array([nearest]), np.ones(1)
    order = min(4, n)
    first = min(max(math.floor(t) - (order // 2 - 1), 0), n - order)
    idx = np.arange(first, first + order)
    # uniform nodes: the Lagrange weights in node-index units
    w = np.array(
        [np.prod([(t - idx[m]) / (idx[j] - idx[m]) for m in range(order) if m != j]) for j in range(order)]
    )
    return idx, w


def _barycentric_matrix(rs: ResponseSet, damping_kns_m: np.ndarray) -> np.ndarray:
    """(len(c), P): interpolation weights of the damping nodes at each damping (rows sum to 1)."""
    nodes = rs.grid.theta_nodes()
    p = nodes.shape[0]
    w = (-1.0) ** np.arange(p)
    w[0] *= 0.5
    w[-1] *= 0.5
    theta = rs.grid.theta(np.atleast_1d(damping_kns_m))
    diff = theta[:, None] - nodes[None, :]
    exact = np.abs(diff) < 1e-14
    diff[exact] = 1.0
    L = w / diff
    L /= L.sum(axis=1, keepdims=True)
    hit = exact.any(axis=1)
    L[hit] = exact[hit].astype(float)
    return L


def _curve_dampings(rs: ResponseSet) -> np.ndarray:
    key = "curve"
    if key not in rs._cache:
        g = rs.grid
        c = np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, CURVE_POINTS)
        rs._cache[key] = (c, _barycentric_matrix(rs, c))
    return rs._cache[key]  # type: ignore[return-value]


def node_histories(rs: ResponseSet, s: np.ndarray, speed_indices: np.ndarray) -> np.ndarray:
    """(len(speed_indices), P, rows): the moment / M0 of (18) at speed and damping nodes."""
    lay = rs.layout
    s32 = np.asarray(s, dtype=np.float32)
    out = np.empty((len(speed_indices), rs.grid.n_dampings, lay.n_rows))
    for n, i in enumerate(speed_indices):
        block = rs.blocks[int(i)]
        if block is None:
            raise ResponseError(f"the response set has no block for speed node {int(i)} yet")
        z = np.empty((rs.grid.n_dampings, lay.n_columns), dtype=np.float32)
        z[:, 0] = 1.0
        z[:, 1 : 1 + lay.n_state] = s32 @ block.entry  # (P, ns)
        z[:, 1 + lay.n_state :] = s32[lay.n_far :]
        out[n] = np.matmul(block.moment, z[:, :, None])[:, :, 0]
    return out


def histories_at_speed(rs: ResponseSet, s: np.ndarray, speed_kmh: float) -> np.ndarray:
    """(P, rows): the moment / M0 at the damping nodes, interpolated to ``speed_kmh``."""
    idx, w = speed_weights(rs, speed_kmh)
    return np.tensordot(w, node_histories(rs, s, idx), axes=1)


def dae_curve(
    rs: ResponseSet,
    profile: RoadProfile,
    speed_kmh: float,
    *,
    passive_damping_kns_m: float = 10.0,
    speed_uncertainty_kmh: float = 0.0,
) -> DaeResult:
    """DAE against damping, its minimiser ``c_hat`` and the passive DAE (notes §4).

    Parameters
    ----------
    rs : a complete response set for the bridge and vehicle.
    profile : road elevations covering the set's approach and deck (any spacing).
    speed_kmh : the truck's speed, within the set's range.
    passive_damping_kns_m : the damping to compare with (the paper's 10 kNs/m).
    speed_uncertainty_kmh : half-width of a speed band; > 0 minimises the worst DAE over the band.
    """
    g = rs.grid
    if not (
        math.isfinite(passive_damping_kns_m)
        and g.damping_min_kns_m <= passive_damping_kns_m <= g.damping_max_kns_m
    ):
        raise ResponseError(
            f"passive_damping_kns_m must be within the set's {g.damping_min_kns_m:g}-"
            f"{g.damping_max_kns_m:g} kNs/m, got {passive_damping_kns_m}"
        )
    if not (math.isfinite(speed_uncertainty_kmh) and speed_uncertainty_kmh >= 0):
        raise ResponseError(f"speed_uncertainty_kmh must be >= 0, got {speed_uncertainty_kmh}")
    if not rs.complete:
        raise ResponseError(
            f"the response set is incomplete: speed nodes {rs.missing_speed_indices()} are missing"
        )
    s = ramp_scale_factors(rs, profile)
    if speed_uncertainty_kmh > 0:
        band = (speed_kmh - speed_uncertainty_kmh, speed_kmh + speed_uncertainty_kmh)
        for end in band:
            if not (g.speed_min_kmh - 1e-9 <= end <= g.speed_max_kmh + 1e-9):
                raise ResponseError(
                    f"speed band {band[0]:g}-{band[1]:g} km/h (speed_kmh +/- speed_uncertainty_kmh) must lie "
                    f"within the response set's {g.speed_min_kmh:g}-{g.speed_max_kmh:g} km/h"
                )
        n = max(2, math.ceil((band[1] - band[0]) / BAND_STEP_KMH - 1e-9) + 1)
        speeds = np.linspace(band[0], band[1], n)
        stencils = [speed_weights(rs, float(v)) for v in speeds]
        used = np.unique(np.concatenate([i for i, _ in stencils]))
        at_nodes = node_histories(rs, s, used)
        where = {int(i): k for k, i in enumerate(used)}
        H = np.stack([np.tensordot(w, at_nodes[[where[int(j)] for j in i]], axes=1) for i, w in stencils])
    else:
        band = None
        H = histories_at_speed(rs, s, speed_kmh)[None]  # (1, P, rows)
    window = rs.layout.in_window

    def worst(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # (c, P) weights -> DAE over the window and over the coarse rows outside, worst over speeds
        m = np.matmul(L[None], H)  # (speeds, c, rows)
        inside = m[:, :, window].max(axis=2).max(axis=0)
        outside = (
            m[:, :, ~window].max(axis=2).max(axis=0) if (~window).any() else np.full(L.shape[0], -np.inf)
        )
        return inside, outside

    c_grid, L_grid = _curve_dampings(rs)
    inside, outside = worst(L_grid)
    curve = np.maximum(inside, outside)
    j = int(np.argmin(curve))

    def f(c: float) -> float:
        a, b = worst(_barycentric_matrix(rs, np.array([c])))
        return float(max(a[0], b[0]))

    lo_c, hi_c = c_grid[max(j - 1, 0)], c_grid[min(j + 1, len(c_grid) - 1)]
    found = minimize_scalar(f, bounds=(lo_c, hi_c), method="bounded", options={"xatol": 1e-4})
    c_hat, dae_hat = float(found.x), float(found.fun)
    if curve[j] < dae_hat:  # the bounded search stays inside; an end point can be the minimum
        c_hat, dae_hat = float(c_grid[j]), float(curve[j])
    step = c_grid[1] - c_grid[0]
    at_bound: Literal["lower", "upper"] | None = None
    if c_hat - g.damping_min_kns_m < 0.5 * step:
        at_bound = "lower"
    elif g.damping_max_kns_m - c_hat < 0.5 * step:
        at_bound = "upper"
    return DaeResult(
        speed_kmh=float(speed_kmh),
        speed_band_kmh=band,
        damping_kns_m=c_grid,
        dae=curve,
        optimal_damping_kns_m=c_hat,
        dae_optimal=dae_hat,
        passive_damping_kns_m=float(passive_damping_kns_m),
        dae_passive=f(passive_damping_kns_m),
        at_bound=at_bound,
        peak_in_window=bool(np.all(outside < inside - WINDOW_MARGIN)),
    )


def full_simulation(
    vehicle: VehicleModel,
    bridge: Bridge,
    rs: ResponseSet,
    profile: RoadProfile,
    speed_kmh: float,
    damping_kns_m: np.ndarray | list[float],
    *,
    detail: bool = False,
) -> CrossingResult:
    """The full time-domain simulation that the set's DAE stands for: the same knots (the profile
    interpolated at them, flat after the deck), start, and time steps; all dampings in one run."""
    if fingerprint(vehicle, bridge) != rs.model_fingerprint:
        raise ResponseError("the response set was computed for a different vehicle or bridge")
    lay = rs.layout
    ramp_scale_factors(rs, profile)  # the same coverage check and message as the DAE
    knots = np.append(lay.ramp_x_m, lay.profile_end_m)
    road = ProfileRoad.from_arrays(float(knots[0]), KNOT_SPACING_M, profile.elevation_at(knots))
    dampings = np.asarray(damping_kns_m, dtype=float) * 1e3
    return simulate_crossing(vehicle, bridge, rs.grid.crossing(speed_kmh), road, dampings, detail=detail)
