"""The small-array steps of a query (app.physics.dae), compiled: which fine rows to read, which rows
can hold the DAE, and the DAE at a set of damping weights.

Each is a handful of numpy operations on arrays of a few hundred numbers, where numpy's cost is
its calls (a few microseconds each), not the arithmetic: together they were about half of a
sent profile's query after its reads (a throwaway stage timing).  The rules are stated in
`app.physics.dae` (`peak_rows`, `_rows_that_count`, `dae_curve`); these functions are their only
implementation.
"""

from __future__ import annotations

import numba
import numpy as np

from app.physics.rowdot import _add_rows, _add_stencil_rows

# reassociation and no NaN: the sums and maxima vectorise.  The histories are finite (a block's
# bytes are checked against their SHA-256, a profile's samples must be finite), so no NaN is lost.
_FLAGS = {"reassoc", "contract", "nnan", "nsz"}


@numba.njit(cache=True, nogil=True, boundscheck=False, fastmath=_FLAGS)
def hot_ranges(
    coarse: np.ndarray, detect: np.ndarray, margin: float, bounds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tests call it through dae
    """The fine-row ranges ``starts[i]:stops[i]`` next to a hot coarse row (`dae.peak_rows`), and
    the indices of the coarse rows and of those fine rows, in that order.

    ``coarse`` (P, n_coarse) histories at the damping nodes, ``detect`` (D, P) the weights of the
    detection dampings, ``bounds`` (n_coarse + 2,) the first fine row of each coarse interval.
    A coarse row is hot when at some detection damping it is within ``margin`` plus twice the
    largest change of the histories to a neighbouring detection damping of that damping's max."""
    n_d = detect.shape[0]
    n_c = coarse.shape[1]
    m = detect @ coarse  # BLAS (numba calls scipy's)
    change = np.zeros(max(n_d - 1, 0))
    for d in range(n_d - 1):
        for r in range(n_c):
            change[d] = max(change[d], abs(m[d + 1, r] - m[d, r]))
    hot = np.zeros(n_c, dtype=np.bool_)
    for d in range(n_d):
        near = 0.0
        if d > 0:
            near = change[d - 1]
        if d < n_d - 1:
            near = max(near, change[d])
        top = m[d, 0]
        for r in range(1, n_c):
            top = max(top, m[d, r])
        floor = top - margin - 2.0 * near
        for r in range(n_c):
            if m[d, r] >= floor:
                hot[r] = True
    # interval i (of n_coarse + 1, the two open ends included) lies between coarse rows i - 1 and i
    starts = np.empty(n_c + 1, dtype=np.int64)
    stops = np.empty(n_c + 1, dtype=np.int64)
    n = 0
    first = -1
    for i in range(n_c + 2):
        on = i <= n_c and ((i < n_c and hot[i]) or (i > 0 and hot[i - 1]))
        if on and first < 0:
            first = i
        elif not on and first >= 0:
            a, b = bounds[first], bounds[i]
            if b > a:
                starts[n] = a
                stops[n] = b
                n += 1
            first = -1
    n_rows = n_c
    for i in range(n):
        n_rows += stops[i] - starts[i]
    rows = np.empty(n_rows, dtype=np.int64)
    for r in range(n_c):
        rows[r] = r
    k = n_c
    for i in range(n):
        for r in range(starts[i], stops[i]):
            rows[k] = r
            k += 1
    return starts[:n], stops[:n], rows


@numba.njit(cache=True, nogil=True, boundscheck=False)
def rows_that_count(
    H: np.ndarray, window: np.ndarray, negative_weight: float, window_margin: float
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tests call it through dae
    """Window rows and rows outside it that can change the DAE or the window flag at some damping
    (`dae._rows_that_count` states the bound); H (speeds, P, rows) at the damping nodes."""
    n_s, n_p, n_r = H.shape
    upper = np.full(n_r, -np.inf)
    floor = -np.inf
    for s in range(n_s):
        for r in range(n_r):
            hi = H[s, 0, r]
            lo = hi
            for p in range(1, n_p):
                hi = max(hi, H[s, p, r])
                lo = min(lo, H[s, p, r])
            reach = negative_weight * (hi - lo)
            upper[r] = max(upper[r], hi + reach)
            if window[r]:
                floor = max(floor, lo - reach)
    floor -= 1e-9
    inside = np.empty(n_r, dtype=np.int64)
    outside = np.empty(n_r, dtype=np.int64)
    n_in = n_out = 0
    for r in range(n_r):
        if window[r]:
            if upper[r] >= floor:
                inside[n_in] = r
                n_in += 1
        elif upper[r] >= floor - window_margin:
            outside[n_out] = r
            n_out += 1
    return inside[:n_in], outside[:n_out]


@numba.njit(cache=True, nogil=True, boundscheck=False, fastmath=_FLAGS)
def window_maxima(
    L: np.ndarray, H: np.ndarray, n_in: int
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tests call it through dae
    """(c,) and (c,): the max over speeds and the first ``n_in`` rows, and over the other rows
    (-inf if none), of ``L @ H`` (L (c, P) damping weights, H (speeds, P, rows) C-contiguous)."""
    n_c = L.shape[0]
    n_s, _, n_r = H.shape
    inside = np.full(n_c, -np.inf)
    outside = np.full(n_c, -np.inf)
    for s in range(n_s):
        m = L @ H[s]  # BLAS (numba calls scipy's): (c, rows)
        for i in range(n_c):
            top = inside[i]
            for r in range(n_in):
                top = max(top, m[i, r])
            inside[i] = top
            top = outside[i]
            for r in range(n_in, n_r):
                top = max(top, m[i, r])
            outside[i] = top
    return inside, outside


@numba.njit(cache=True, nogil=True, boundscheck=False)
def damping_weights_at(
    c: np.ndarray, nodes: np.ndarray, barycentric: np.ndarray, scale_kns_m: float
) -> np.ndarray:  # pragma: no cover - compiled; tests call it through dae
    """(len(c), P): the barycentric interpolation weights of the damping nodes (``nodes`` in
    ``theta = c/(c + scale)``, their ``barycentric`` weights) at the dampings ``c``, each row
    summing to 1 (a node's own row exactly one-hot): `dae.damping_weights`' rule, compiled for
    the zoom."""
    n_p = nodes.shape[0]
    L = np.empty((c.shape[0], n_p))
    for i in range(c.shape[0]):
        theta = c[i] / (c[i] + scale_kns_m)
        hit = -1
        for p in range(n_p):
            if abs(theta - nodes[p]) < 1e-14:
                hit = p
                break
        if hit >= 0:
            for p in range(n_p):
                L[i, p] = 1.0 if p == hit else 0.0
            continue
        total = 0.0
        for p in range(n_p):
            L[i, p] = barycentric[p] / (theta - nodes[p])
            total += L[i, p]
        for p in range(n_p):
            L[i, p] /= total
    return L


@numba.njit(cache=True, nogil=True, boundscheck=False)
def zoom(
    H: np.ndarray,
    n_in: int,
    nodes: np.ndarray,
    barycentric: np.ndarray,
    scale_kns_m: float,
    c_grid: np.ndarray,
    curve: np.ndarray,
    extra_c: float,
    rounds: int,
    points: int,
) -> tuple[float, float, float]:  # pragma: no cover - compiled; tests call it through dae
    """`dae._refine` on the DAE ``max(window_maxima(L, H, n_in))``: ``points`` dampings between
    the grid minimum's neighbours, ``rounds`` times; the minimiser, the minimum and the DAE at
    ``extra_c`` (evaluated with the first round)."""
    j = 0
    for i in range(1, curve.shape[0]):
        if curve[i] < curve[j]:
            j = i
    lo, hi = c_grid[max(j - 1, 0)], c_grid[min(j + 1, c_grid.shape[0] - 1)]
    best_c, best = c_grid[j], curve[j]
    extra = np.nan
    for n in range(rounds):
        cs = np.linspace(lo, hi, points)
        at = np.append(cs, extra_c) if n == 0 else cs
        inside, outside = window_maxima(damping_weights_at(at, nodes, barycentric, scale_kns_m), H, n_in)
        values = np.maximum(inside, outside)
        if n == 0:
            extra = values[-1]
        k = 0
        for i in range(1, points):
            if values[i] < values[k]:
                k = i
        if values[k] < best:
            best_c, best = cs[k], values[k]
        step = cs[1] - cs[0]
        lo, hi = max(lo, best_c - step), min(hi, best_c + step)
    return best_c, best, extra


@numba.njit(cache=True, nogil=True, boundscheck=False)
def gather_rows(
    H: np.ndarray, inside: np.ndarray, outside: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled; tests call it through dae
    """(speeds, P, len(inside) + len(outside)) C-contiguous: H's rows ``inside``, then ``outside``
    (the order `window_maxima` reads them in)."""
    n_s, n_p, _ = H.shape
    n_in = inside.shape[0]
    out = np.empty((n_s, n_p, n_in + outside.shape[0]))
    for s in range(n_s):
        for p in range(n_p):
            for k in range(n_in):
                out[s, p, k] = H[s, p, inside[k]]
            for k in range(outside.shape[0]):
                out[s, p, n_in + k] = H[s, p, outside[k]]
    return out


@numba.njit(cache=True, nogil=True, boundscheck=False)
def peak_histories(
    c0: np.ndarray,
    c1: np.ndarray,
    c2: np.ndarray,
    c3: np.ndarray,
    f0: np.ndarray,
    f1: np.ndarray,
    f2: np.ndarray,
    f3: np.ndarray,
    n_blocks: int,
    z: np.ndarray,
    weights: np.ndarray,
    detect: np.ndarray,
    margin: float,
    bounds: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tests call it through dae
    """`dae.peak_rows` after its vectors, in one call: the coarse rows of a stencil's blocks
    (``c0..c3``, ``n_blocks`` of them real, the rest repeats of weight 0; z (4, P, width) from
    `app.physics.responses.stencil_vectors`), the `hot_ranges` they make hot, and those ranges'
    fine rows (``f0..f3``: the fine rows from ``bounds[0]`` on, row-major).  Returns (P, rows) and
    the rows' indices, coarse first.  The row sums are `app.physics.rowdot`'s loops: a block alone
    reads as `_add_rows` does, a stencil as `_add_stencil_rows`.  They are compiled into this
    function, and numba's cache checks only this file's timestamp: after editing rowdot.py in a
    work tree, delete ``app/physics/__pycache__/peaks.*`` (a fresh checkout or install has no cache
    to go stale)."""
    n_coarse, n_p = c0.shape[0], c0.shape[1]
    first = np.zeros(1, dtype=np.int64)
    last = np.full(1, n_coarse, dtype=np.int64)
    coarse = np.zeros((n_p, n_coarse))
    if n_blocks == 1:
        _add_rows(c0, z[0], weights[0], first, last, coarse, 0)
    else:
        _add_stencil_rows(c0, c1, c2, c3, z, weights, first, last, coarse, 0)
    starts, stops, rows = hot_ranges(coarse, detect, margin, bounds)
    out = np.empty((n_p, rows.shape[0]))
    out[:, :n_coarse] = coarse
    out[:, n_coarse:] = 0.0
    fine_starts = starts - n_coarse
    fine_stops = stops - n_coarse
    if n_blocks == 1:
        _add_rows(f0, z[0], weights[0], fine_starts, fine_stops, out, n_coarse)
    else:
        _add_stencil_rows(f0, f1, f2, f3, z, weights, fine_starts, fine_stops, out, n_coarse)
    return out, rows


@numba.njit(cache=True, nogil=True, boundscheck=False)
def curve_and_optimum(
    H: np.ndarray,
    window: np.ndarray,
    negative_weight: float,
    window_margin: float,
    L_grid: np.ndarray,
    nodes: np.ndarray,
    barycentric: np.ndarray,
    scale_kns_m: float,
    c_grid: np.ndarray,
    passive_kns_m: float,
    rounds: int,
    points: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float]:  # pragma: no cover - compiled
    """`dae.dae_curve` after its histories, in one call: the rows that count (`rows_that_count`),
    gathered window rows first, the DAE at the curve's dampings (``L_grid`` their weights; over
    the window and outside it, worst over speeds) and `zoom`.  Returns the curve, its window and
    outside parts, c_hat, the DAE there and at ``passive_kns_m``."""
    inside_rows, outside_rows = rows_that_count(H, window, negative_weight, window_margin)
    n_in = inside_rows.shape[0]
    G = gather_rows(H, inside_rows, outside_rows)
    inside, outside = window_maxima(L_grid, G, n_in)
    curve = np.maximum(inside, outside)
    c_hat, best, extra = zoom(
        G, n_in, nodes, barycentric, scale_kns_m, c_grid, curve, passive_kns_m, rounds, points
    )
    return curve, inside, outside, c_hat, best, extra
