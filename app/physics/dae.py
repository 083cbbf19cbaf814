"""The Dynamic Amplification Estimate (notes §4, eq. 18) from a response set, and the optimal damping.

For a profile and speed:

1. the profile, interpolated linearly onto the set's 0.1 m knots, gives the ramp scale factors
   ``s_k = (r_k - r_{k+1}) / h_unit`` (eq. 16-17);
2. at each speed node of the interpolation stencil and each damping node, (18) is evaluated as one
   product with the block's columns: ``M = [M_f | Psi | D] [1; E^T s; s_direct]``
   (see :mod:`app.physics.responses`);
3. the histories are interpolated to the speed by cubic Lagrange interpolation in log(speed) between
   the speed nodes (4 nodes; 1 at a node), then to any damping by barycentric interpolation on the
   Chebyshev-Lobatto nodes in ``theta = c/(c + c_ref)``; ``DAE(c) = max over rows of M(c)``;
4. ``c_hat`` minimises DAE over the damping range: the curve on a fine grid, then two rounds of
   zooming between the neighbours of the best grid point, so ``c_hat`` is continuous (to
   5e-3 kNs/m).  Only the rows that can hold a peak are evaluated (`peak_rows`).

The robust variant minimises ``max over the speed band of DAE(c, v)``, the band sampled every
0.25 km/h and at its ends.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from app.physics.beam import Bridge
from app.physics.crossing import Crossing, CrossingResult, ProfileRoad, simulate_crossing
from app.physics.peaks import curve_and_optimum, peak_histories, rows_that_count
from app.physics.profile import RoadProfile
from app.physics.ramps import unit_ramp_coefficients
from app.physics.responses import (
    AnyBlock,
    QueryError,
    ResponseError,
    ResponseGrid,
    ResponseSet,
    fingerprint,
    stencil_add_rows,
    stencil_vectors,
)
from app.physics.road import KNOT_SPACING_M, KNOT_TOL, elevation_at
from app.physics.vehicle import VehicleModel

CURVE_POINTS = 81
BAND_STEP_KMH = 0.25
# A coarse (knot) row outside the window within this much of the window's max flags the result:
# between knots the moment exceeded its knot samples by up to 0.033 M0 on ISO A-D roads
# (benchmarks/dae_rows.py).
WINDOW_MARGIN = 0.05
# Fine rows are evaluated near coarse rows within this much (plus twice the change of the
# histories between neighbouring detection dampings, which usually dominates) of a coarse maximum
# (see `peak_rows`).  Not a bound: the peak exceeded its knot samples by up to 0.033 M0 on ISO A-D
# roads (benchmarks/dae_rows.py), more next to sharp potholes; no peak was missed in the checks.
COARSE_MARGIN = 0.05
# Dampings at which the coarse stage looks for peaks: uniform in theta, so dense where the
# responses change fastest (0.27 kNs/m apart at 5 kNs/m, 3.7 kNs/m at 45 kNs/m).
DETECT_POINTS = 41
# c_hat: the curve's best point, then ZOOM_ROUNDS rounds of ZOOM_POINTS dampings between the best
# point's neighbours (`app.physics.peaks.zoom`): 5e-3 kNs/m on the default grid
ZOOM_ROUNDS = 2
ZOOM_POINTS = 21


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

    The profile is interpolated linearly at the knots (no filtering here: see
    `app.physics.resample.prepare_profile`).  Computed in every call (microseconds): a sent
    profile is new in every query, and a stored one's queries read its histories instead
    (app.store.histories), so a cache per profile object cost a sent profile's query more than it saved.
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
        raise QueryError(
            "profile",
            f"profile must cover the approach and deck, x from {start:g} m to {end:g} m; "
            f"it covers {profile.x0_m:g} m to {profile.end_m:g} m ({' and '.join(missing)} missing)",
        )
    return unit_ramp_coefficients(_knot_elevations(rs, profile))


def _knot_elevations(rs: ResponseSet, profile: RoadProfile) -> np.ndarray:
    """The profile at the set's knots (approach start to deck end), read with the road kernel
    (`app.physics.road.elevation_at`, as `RoadProfile.elevation_at`): exact at the profile's own
    samples."""
    lay = rs.layout
    if "knots" not in rs._cache:
        rs._cache["knots"] = np.append(lay.ramp_x_m, lay.profile_end_m)
    knots = rs._cache["knots"]
    if profile.dx_m == KNOT_SPACING_M:
        # samples on the set's knots (a stored or resampled profile): every knot is a sample, whose
        # value the road kernel returns exactly, so they are read without locating each knot
        u = (knots[0] - profile.x0_m) / KNOT_SPACING_M
        first = round(u)
        if abs(u - first) <= KNOT_TOL and 0 <= first and first + len(knots) <= len(profile.elevation_m):
            return profile.elevation_m[first : first + len(knots)]
    return elevation_at(knots, profile.x0_m, profile.dx_m, profile.elevation_m)


def _band_stencils(
    rs: ResponseSet, speed_kmh: float, speed_uncertainty_kmh: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`speed_weights` at the band's speeds, `BAND_STEP_KMH` apart or closer, ends included."""
    g = rs.grid
    band = (speed_kmh - speed_uncertainty_kmh, speed_kmh + speed_uncertainty_kmh)
    for end in band:
        if not (g.speed_min_kmh - 1e-9 <= end <= g.speed_max_kmh + 1e-9):
            raise QueryError(
                "speed_uncertainty_kmh",
                f"speed band {band[0]:g}-{band[1]:g} km/h (speed_kmh +/- speed_uncertainty_kmh) "
                f"must lie within the response set's {g.speed_min_kmh:g}-{g.speed_max_kmh:g} km/h",
            )
    n = max(2, math.ceil((band[1] - band[0]) / BAND_STEP_KMH - 1e-9) + 1)
    return [speed_weights(rs, float(v)) for v in np.linspace(band[0], band[1], n)]


def stencil_nodes(rs: ResponseSet, speed_kmh: float, speed_uncertainty_kmh: float = 0.0) -> np.ndarray:
    """The speed nodes whose blocks a query at ``speed_kmh`` (+/- the uncertainty) reads, sorted:
    1-4 for one speed, the union of the band's stencils for a band.  What a block store fetches
    before the query runs; the speed checks and their errors are the query's own."""
    if speed_uncertainty_kmh > 0:
        return np.unique(np.concatenate([i for i, _ in _band_stencils(rs, speed_kmh, speed_uncertainty_kmh)]))
    return np.sort(speed_weights(rs, speed_kmh)[0])


def speed_weights(rs: ResponseSet, speed_kmh: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed-node indices and cubic Lagrange weights (one node, weight 1, at a node)."""
    grid = rs.grid
    lo, hi = grid.speed_min_kmh, grid.speed_max_kmh
    if not (math.isfinite(speed_kmh) and lo - 1e-9 <= speed_kmh <= hi + 1e-9):
        raise QueryError(
            "speed_kmh",
            f"speed_kmh must be within the response set's {lo:g}-{hi:g} km/h, got {speed_kmh}; "
            "precompute a set that covers it",
        )
    n = grid.n_speeds
    t = math.log(speed_kmh / lo) / math.log(hi / lo) * (n - 1)
    nearest = round(t)
    if abs(t - nearest) < 1e-9:
        return np.array([nearest]), np.ones(1)
    order = min(4, n)
    first = min(max(math.floor(t) - (order // 2 - 1), 0), n - order)
    nodes = range(first, first + order)
    # nodes uniform in log(speed): the Lagrange weights in node-index units of log(speed) (in
    # Python: for 4 nodes numpy's calls cost 4x the arithmetic)
    w = [math.prod((t - j) / (i - j) for j in nodes if j != i) for i in nodes]
    return np.arange(first, first + order), np.array(w)


def damping_weights(rs: ResponseSet, damping_kns_m: np.ndarray | list[float]) -> np.ndarray:
    """(len(c), P): interpolation weights of the damping nodes at each damping (rows sum to 1)."""
    return _weights(rs.grid, np.atleast_1d(np.asarray(damping_kns_m, dtype=float)))


def _weights(grid: ResponseGrid, c: np.ndarray) -> np.ndarray:
    nodes, w = _barycentric(grid)
    diff = grid.theta(c)[:, None] - nodes[None, :]
    exact = np.abs(diff) < 1e-14
    diff[exact] = 1.0
    L = w / diff
    L /= L.sum(axis=1, keepdims=True)
    hit = exact.any(axis=1)
    L[hit] = exact[hit].astype(float)
    return L


@functools.lru_cache(maxsize=64)
def _barycentric(grid: ResponseGrid) -> tuple[np.ndarray, np.ndarray]:
    """The damping nodes in theta and their barycentric weights (Chebyshev-Lobatto)."""
    w = (-1.0) ** np.arange(grid.n_dampings)
    w[0] *= 0.5
    w[-1] *= 0.5
    return grid.theta_nodes(), w


def dae_at_dampings(
    rs: ResponseSet, profile: RoadProfile, speed_kmh: float, damping_kns_m: np.ndarray | list[float]
) -> np.ndarray:
    """DAE (18) at each damping, every row of the set (its window's and the coarse rows outside),
    interpolated in speed and damping as `dae_curve` does: what verify puts beside each DAF.

    The dampings must lie within the set's range (`QueryError` naming ``damping_kns_m``); the
    profile must cover its approach and deck (`ramp_scale_factors`).
    """
    c = np.atleast_1d(np.asarray(damping_kns_m, dtype=float))
    g = rs.grid
    outside = ~(np.isfinite(c) & (c >= g.damping_min_kns_m) & (c <= g.damping_max_kns_m))
    if outside.any():
        raise QueryError(
            "damping_kns_m",
            f"damping_kns_m must lie within the set's {g.damping_min_kns_m:g}-{g.damping_max_kns_m:g} "
            f"kNs/m, got {c[outside][0]}",
        )
    H = histories_at_speed(rs, ramp_scale_factors(rs, profile), speed_kmh)
    return np.asarray((damping_weights(rs, c) @ H).max(axis=1))


def _curve_dampings(rs: ResponseSet) -> tuple[np.ndarray, np.ndarray]:
    key = "curve"
    if key not in rs._cache:
        g = rs.grid
        c = np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, CURVE_POINTS)
        rs._cache[key] = (c, damping_weights(rs, c))
    c_grid, weights = rs._cache[key]
    return c_grid, weights


def _blocks(rs: ResponseSet, speed_indices: np.ndarray) -> list[AnyBlock]:
    """The blocks at these speed nodes, looked up once per query (a block store's lookup takes
    a lock: measured, looking up again at every row range cost 6 % of a warm query)."""
    out = []
    for i in speed_indices:
        block = rs.blocks[int(i)]
        if block is None:
            raise ResponseError(f"the response set has no block for speed node {int(i)} yet")
        out.append(block)
    return out


def _node_vectors(rs: ResponseSet, s: np.ndarray, blocks: list[AnyBlock]) -> np.ndarray:
    """(speed nodes, P, columns) float32: per speed node the vectors ``[1, E^T s, s_direct]`` of
    (18), for the rows as the block stores them (`app.physics.responses.stencil_vectors`)."""
    lay = rs.layout
    if "reached" not in rs._cache:
        rs._cache["reached"] = int((lay.entry_lags() >= 0).sum())  # entry states of the rest are 0
    return stencil_vectors(blocks, np.asarray(s, dtype=np.float32), lay.n_far, rs._cache["reached"])


def _rows_at(
    blocks: list[AnyBlock], weights: np.ndarray, z: np.ndarray, starts: np.ndarray, stops: np.ndarray
) -> np.ndarray:
    """(P, rows) float64: the sum over the speed nodes of weight x (the block's rows @ z), the rows
    of the ranges ``starts[i]:stops[i]`` in order."""
    out = np.zeros((z.shape[1], int((stops - starts).sum())))
    stencil_add_rows(blocks, weights, z, starts, stops, out)
    return out


def node_histories(rs: ResponseSet, s: np.ndarray, speed_indices: np.ndarray) -> np.ndarray:
    """(len(speed_indices), P, rows) float32: the moment / M0 of (18) at speed and damping nodes,
    all rows.  For one profile these are all a query needs (`dae_curve`'s ``histories``)."""
    blocks = _blocks(rs, speed_indices)
    starts, stops = _all_rows(rs)
    out = np.zeros((len(blocks), rs.grid.n_dampings, rs.layout.n_rows))
    for first in range(0, len(blocks), 4):  # any number of nodes: stencils of up to four
        group = blocks[first : first + 4]
        for k, (block, z) in enumerate(zip(group, _node_vectors(rs, s, group), strict=True)):
            block.add_rows(starts, stops, z, 1.0, out[first + k])
    return out.astype(np.float32)


def histories_at_speed(rs: ResponseSet, s: np.ndarray, speed_kmh: float) -> np.ndarray:
    """(P, rows): the moment / M0 at the damping nodes, interpolated to ``speed_kmh``, all rows."""
    idx, w = speed_weights(rs, speed_kmh)
    blocks = _blocks(rs, idx)
    return _rows_at(blocks, w, _node_vectors(rs, s, blocks), *_all_rows(rs))


def _all_rows(rs: ResponseSet) -> tuple[np.ndarray, np.ndarray]:
    """Every row as ranges: the coarse, then the fine (a split block's two arrays)."""
    lay = rs.layout
    return np.array([0, lay.n_coarse]), np.array([lay.n_coarse, lay.n_rows])


def peak_rows(rs: ResponseSet, s: np.ndarray, speed_kmh: float) -> tuple[np.ndarray, np.ndarray]:
    """(P, n) histories at the rows that can hold a peak of any DAE(c), and those rows' indices.

    The coarse rows (the knot rows) are evaluated first; the fine rows only in the coarse
    intervals next to a coarse row within `COARSE_MARGIN`, plus twice the change of the histories
    to the neighbouring detection damping, of the largest coarse value at one of `DETECT_POINTS`
    dampings.  For a vehicle whose axle spacings are whole knots (the paper's truck) every
    kink of the moment (an axle passing a knot, midspan or a deck end) falls on a knot row, so
    between coarse rows the moment is smooth.  The selection is a heuristic, not a bound (see
    `COARSE_MARGIN`); tests/test_dae.py and benchmarks/dae_rows.py check that the max over the
    selected rows equals the max over all rows on very rough roads and near potholes.  How many
    fine rows are read depends on the road.
    """
    lay = rs.layout
    idx, w = speed_weights(rs, speed_kmh)
    blocks = _blocks(rs, idx)
    # a stencil of 2-3 nodes padded to four with weight 0, a node alone read alone
    padded = [*blocks, *[blocks[-1]] * (4 - len(blocks))]
    z = _node_vectors(rs, s, padded)
    weights = np.zeros(4)
    weights[: len(blocks)] = w
    parts = [block.split_rows(lay.n_coarse) for block in padded]
    if not all(a.flags.c_contiguous and a.shape[2] <= z.shape[2] for part in parts for a in part):
        raise ValueError("a block's rows must be C-contiguous and no wider than the query vector")
    if "detect" not in rs._cache:
        g = rs.grid
        theta = np.linspace(g.theta(g.damping_min_kns_m), g.theta(g.damping_max_kns_m), DETECT_POINTS)
        rs._cache["detect"] = damping_weights(rs, g.damping_scale_kns_m * theta / (1.0 - theta))
    if "fine_bounds" not in rs._cache:
        # the fine rows of interval k are the contiguous rows bounds[k]:bounds[k + 1] after the coarse
        counts = np.bincount(lay.fine_intervals() + 1, minlength=lay.n_coarse + 1)
        rs._cache["fine_bounds"] = lay.n_coarse + np.concatenate([[0], np.cumsum(counts)])
    (c0, f0), (c1, f1), (c2, f2), (c3, f3) = parts
    return peak_histories(
        c0,
        c1,
        c2,
        c3,
        f0,
        f1,
        f2,
        f3,
        len(blocks),
        z,
        weights,
        rs._cache["detect"],
        COARSE_MARGIN,
        rs._cache["fine_bounds"],
    )


def _negative_weight(rs: ResponseSet) -> float:
    """``N = sup over the damping range of the sum of the negative damping weights`` (0.54 for the
    default grid's 7 nodes), from 4001 dampings and a margin for the rest."""
    if "negative_weight" not in rs._cache:
        g = rs.grid
        theta = np.linspace(g.theta(g.damping_min_kns_m), g.theta(g.damping_max_kns_m), 4001)
        L = damping_weights(rs, g.damping_scale_kns_m * theta / (1.0 - theta))
        rs._cache["negative_weight"] = float(np.clip(-L, 0.0, None).sum(axis=1).max()) * 1.01 + 1e-3
    return float(rs._cache["negative_weight"])


def _rows_that_count(rs: ResponseSet, H: np.ndarray, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The window rows and the rows outside it that can change the DAE or the window flag at some
    damping of the range; H (speeds, P, rows) at the damping nodes.

    A bound, not a heuristic: the damping weights sum to 1, so with ``hi``, ``lo`` the largest and
    smallest node value of a row and ``N`` from `_negative_weight`, the row's moment at any damping
    lies in ``[lo - N (hi - lo), hi + N (hi - lo)]``.  The window's DAE is at least the largest
    lower end over its rows; a window row whose upper end is below that never holds it, and a row
    outside never matters when its upper end is below that less `WINDOW_MARGIN`.  (On the rough
    roads of benchmarks/dae_rows.py this leaves about a fifth of the rows.)"""
    H64 = np.ascontiguousarray(H, dtype=np.float64)
    return rows_that_count(H64, np.asarray(window, dtype=bool), _negative_weight(rs), WINDOW_MARGIN)


def _history(histories: Mapping[int, np.ndarray], speed_index: int) -> np.ndarray:
    found = histories.get(speed_index)
    if found is None:
        raise ResponseError(f"no histories were given for speed node {speed_index}")
    return found


def dae_curve(
    rs: ResponseSet,
    profile: RoadProfile,
    speed_kmh: float,
    *,
    passive_damping_kns_m: float = 10.0,
    speed_uncertainty_kmh: float = 0.0,
    histories: Mapping[int, np.ndarray] | None = None,
) -> DaeResult:
    """DAE against damping, its minimiser ``c_hat`` and the passive DAE (notes §4).

    Parameters
    ----------
    rs : a complete response set for the bridge and vehicle.
    profile : road elevations covering the set's approach and deck (any spacing).
    speed_kmh : the truck's speed, within the set's range.
    passive_damping_kns_m : the damping to compare with (the paper's 10 kNs/m).
    speed_uncertainty_kmh : half-width of a speed band; > 0 minimises the worst DAE over the band.
    histories : `node_histories` of this profile by speed node, at least at the query's stencil
        (`stencil_nodes`).  Given, the query reads no block: every row of (18) is already summed
        over the columns, so the DAE is the max over all rows (no `peak_rows` selection), and a
        query costs the interpolation alone.  A stored profile's histories are kept for this
        (app.store.histories): they do not depend on the speed or damping asked.
    """
    g = rs.grid
    if not (
        math.isfinite(passive_damping_kns_m)
        and g.damping_min_kns_m <= passive_damping_kns_m <= g.damping_max_kns_m
    ):
        raise QueryError(
            "passive_damping_kns_m",
            f"passive_damping_kns_m must be within the set's {g.damping_min_kns_m:g}-"
            f"{g.damping_max_kns_m:g} kNs/m, got {passive_damping_kns_m}",
        )
    if not (math.isfinite(speed_uncertainty_kmh) and speed_uncertainty_kmh >= 0):
        raise QueryError(
            "speed_uncertainty_kmh", f"speed_uncertainty_kmh must be >= 0, got {speed_uncertainty_kmh}"
        )
    if not rs.complete:
        raise ResponseError(
            f"the response set is incomplete: speed nodes {rs.missing_speed_indices()} are missing"
        )
    band: tuple[float, float] | None = None
    if speed_uncertainty_kmh > 0:
        band = (speed_kmh - speed_uncertainty_kmh, speed_kmh + speed_uncertainty_kmh)
        stencils = _band_stencils(rs, speed_kmh, speed_uncertainty_kmh)
        used = np.unique(np.concatenate([i for i, _ in stencils]))
        if histories is None:
            at_nodes = node_histories(rs, ramp_scale_factors(rs, profile), used)
        else:
            at_nodes = np.stack([_history(histories, int(i)) for i in used])
        where = {int(i): k for k, i in enumerate(used)}
        H = np.stack([np.tensordot(w, at_nodes[[where[int(j)] for j in i]], axes=1) for i, w in stencils])
        window = rs.layout.in_window
    elif histories is None:
        rows_h, rows = peak_rows(rs, ramp_scale_factors(rs, profile), speed_kmh)
        H = rows_h[None]  # (1, P, rows)
        window = rs.layout.in_window[rows]
    else:
        idx, w = speed_weights(rs, speed_kmh)
        at_nodes = np.stack([_history(histories, int(i)) for i in idx])
        H = (w @ at_nodes.reshape(len(idx), -1)).reshape(1, *at_nodes.shape[1:])
        window = rs.layout.in_window

    c_grid, L_grid = _curve_dampings(rs)
    if "barycentric" not in rs._cache:
        rs._cache["barycentric"] = _barycentric(g)
    nodes, barycentric = rs._cache["barycentric"]
    # the rows that count (`_rows_that_count`), the DAE over the window and over the coarse rows
    # outside at the curve's dampings, worst over speeds, then the zoom on the curve's minimum:
    # ZOOM_POINTS dampings between its neighbours, ZOOM_ROUNDS times (resolution step /
    # (ZOOM_POINTS - 1)^ZOOM_ROUNDS), the passive damping riding along
    curve, inside, outside, c_hat, dae_hat, dae_passive = curve_and_optimum(
        np.ascontiguousarray(H, dtype=np.float64),
        np.asarray(window, dtype=bool),
        _negative_weight(rs),
        WINDOW_MARGIN,
        L_grid,
        nodes,
        barycentric,
        g.damping_scale_kns_m,
        c_grid,
        float(passive_damping_kns_m),
        ZOOM_ROUNDS,
        ZOOM_POINTS,
    )
    # the zoom includes the range's end points, so a minimum there is returned exactly
    at_bound: Literal["lower", "upper"] | None = None
    if c_hat <= g.damping_min_kns_m + 1e-9:
        at_bound = "lower"
    elif c_hat >= g.damping_max_kns_m - 1e-9:
        at_bound = "upper"
    return DaeResult(
        speed_kmh=float(speed_kmh),
        speed_band_kmh=band,
        damping_kns_m=c_grid,
        dae=curve,
        optimal_damping_kns_m=c_hat,
        dae_optimal=dae_hat,
        passive_damping_kns_m=float(passive_damping_kns_m),
        dae_passive=dae_passive,
        at_bound=at_bound,
        peak_in_window=bool(np.all(outside < inside - WINDOW_MARGIN)),
    )


def simulation_inputs(
    vehicle: VehicleModel,
    bridge: Bridge,
    rs: ResponseSet,
    profile: RoadProfile,
    speed_kmh: float,
    *,
    moment_form: Literal["mode-acceleration", "paper"] | None = None,
) -> tuple[Crossing, ProfileRoad]:
    """The crossing and road of the full time-domain simulation that the set's DAE stands for: the
    same knots (the profile interpolated at them, flat after the deck), start, and time steps.
    ``moment_form`` overrides the set's (to compare the paper's (12) with (12'))."""
    if fingerprint(vehicle, bridge) != rs.model_fingerprint:
        raise ResponseError("the response set was computed for a different vehicle or bridge")
    ramp_scale_factors(rs, profile)  # the same coverage check and message as the DAE
    road = ProfileRoad.from_arrays(
        float(rs.layout.ramp_x_m[0]), KNOT_SPACING_M, _knot_elevations(rs, profile)
    )
    crossing = dataclasses.replace(
        rs.grid.crossing(speed_kmh), moment_form=moment_form or rs.grid.moment_form
    )
    return crossing, road


def full_simulation(
    vehicle: VehicleModel,
    bridge: Bridge,
    rs: ResponseSet,
    profile: RoadProfile,
    speed_kmh: float,
    damping_kns_m: np.ndarray | list[float],
    *,
    detail: bool = False,
    moment_form: Literal["mode-acceleration", "paper"] | None = None,
) -> CrossingResult:
    """`simulation_inputs` simulated, all dampings in one run."""
    crossing, road = simulation_inputs(vehicle, bridge, rs, profile, speed_kmh, moment_form=moment_form)
    dampings = np.asarray(damping_kns_m, dtype=float) * 1e3
    return simulate_crossing(vehicle, bridge, crossing, road, dampings, detail=detail)


def warm_up() -> None:
    """Compile every compiled loop of a query (`app.physics.rowdot`, `app.physics.peaks`) for the
    array types queries meet (rows int16 or float32, read-only as a mapped block file's or not),
    or load them from numba's cache: a process that did this before it serves does not make its
    first queries wait for the compiler (seen: on a loaded machine, a restarted API's first query
    outlived tests/test_faults.py's 10 s client timeout)."""
    from app.physics import peaks, rowdot

    starts, stops = np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.int64)
    out = np.zeros((1, 1))
    z = np.zeros((1, 1, 1), dtype=np.float32)
    for dtype in (np.int16, np.float32):
        for writeable in (True, False):
            rows = np.zeros((1, 1, 1), dtype=dtype)
            entry = np.zeros((1, 1), dtype=np.float32)
            rows.flags.writeable = entry.flags.writeable = writeable
            rowdot.add_rows(rows, z[0], 1.0, starts, stops, out, 0)
            rowdot.add_stencil_rows((rows,) * 4, np.repeat(z, 4, axis=0), np.ones(4), starts, stops, out, 0)
            for n_blocks in (1, 4):  # one coarse row, one fine row after it
                args = (rows,) * 8 + (n_blocks, np.repeat(z, 4, axis=0), np.ones(4), out, 0.0)
                peaks.peak_histories(*args, np.array([1, 1, 2]))
            if dtype is np.float32:
                rowdot.entry_products((entry.reshape(1, 1, 1),) * 4, np.zeros(1, dtype=np.float32), 1)
                for scale_writeable in (True, False):  # a decoded split block's scale, or a file's
                    scale = np.ones((1, 3), dtype=np.float32)  # [1, E^T s, s] of one ramp and state
                    scale.flags.writeable = scale_writeable
                    one = np.zeros(1, np.float32)
                    rowdot.query_vectors((entry.reshape(1, 1, 1),) * 4, (scale,) * 4, one, 0, 1)
    # hot_ranges and rows_that_count run inside peak_histories and curve_and_optimum only
    H = np.zeros((1, 1, 1))
    c = np.array([5.0, 6.0])
    for writeable in (True, False):  # a sent profile's window rows; the layout's whole window
        window = np.ones(1, dtype=bool)
        window.flags.writeable = writeable
        peaks.curve_and_optimum(
            H, window, 0.0, 0.0, np.ones((2, 1)), np.array([0.5]), np.ones(1), 10.0, c, 5.5, 1, 2
        )
