"""(18) summed over a block's columns at chosen rows, compiled: the one loop of a query that reads
the response set's bytes.

``out[p, offset + k] += weight * (rows[r_k, p] @ z[p])`` for the rows ``r_k`` of the ranges
``starts[i]:stops[i]``, in order, with ``rows`` (rows, P, columns) int16 or float32, row-major
(a row's P damping nodes side by side, so a run of rows is one stretch of memory: 1.6x
faster on a query's ~16 short runs of fine rows than damping-major), and ``z`` (P, columns)
float32 (for int16 rows the codec's scale is folded into ``z``: ``(q s) z = q (s z)``), or
(P, `vector_width`) with zeros after the columns, as `query_vectors` makes it: then the sum of
each damping node but a row's last reads on into the next node's first columns, times zero,
and runs whole turns of the vectorised loop (the rows are finite: int16, or float32 whose bytes
were checked, so the zeros add exact zeros).
Each row's sum runs in float32, as the BLAS products it replaces did; the weighted sum over speed
nodes in float64, as before.

Why compiled: numpy has no product of int16 by float32; ``np.matmul(q, z, dtype=float32)``
converts the rows in a buffer first, and on the benchmarks' 2-core machine it read int16 rows at
about the speed it read float32 ones, so storing the rows as int16 halved the bytes but not the
time.  This loop converts in registers; `benchmarks/rowdot_kernels.py` prints each against what
it replaced.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

# reassociation lets the column sum vectorise (the order of a float32 sum changes, as BLAS's does
# between machines); no other fast-math licence: NaN and inf propagate as in numpy
_FLAGS = {"reassoc", "contract"}
# the compiled column sum runs 32 columns a turn (4 x 8 lanes) and the rest one at a time: with
# the default grid's 221 columns, padding the vector to 224 made a stencil's sums 5-10 % faster on
# rows read from memory (benchmarks/rowdot_kernels.py) and about a third faster on rows in the
# caches (a throwaway timing)
LANES = 32


def add_rows(
    rows: np.ndarray,
    z: np.ndarray,
    weight: float,
    starts: np.ndarray,
    stops: np.ndarray,
    out: np.ndarray,
    offset: int,
) -> None:
    """See the module's docstring.  ``rows`` must be C-contiguous: the compiled loop vectorises
    the column sum only then, and a strided copy of the same rows would give other roundings (the
    same block read from a file and from the database would answer differently)."""
    if not rows.flags.c_contiguous:
        raise ValueError("a block's rows must be C-contiguous")
    _check_vector(z, rows.shape[2])
    _add_rows(rows, z, weight, starts, stops, out, offset)


def vector_width(n_columns: int) -> int:
    """The width of a query vector for rows of ``n_columns`` columns (`query_vectors`): zeros
    appended up to the next multiple of `LANES`, so that the column sum of every damping node but
    a row's last runs whole turns of the compiled loop (`_run`)."""
    return -(-n_columns // LANES) * LANES


def _check_vector(z: np.ndarray, n_columns: int) -> None:
    # the extra columns' zeros are checked in the compiled loops (a numpy check cost microseconds)
    if z.shape[-1] < n_columns:
        raise ValueError(f"a vector for rows of {n_columns} columns has {z.shape[-1]}")


@numba.njit(cache=True, nogil=True, inline="always")
def _check_zeros(z: np.ndarray, n_c: int) -> None:  # pragma: no cover - compiled
    for p in range(z.shape[0]):
        for c in range(n_c, z.shape[1]):
            if z[p, c] != 0.0:
                raise ValueError("a query vector's columns after the rows' must be zero")


@numba.njit(cache=True, nogil=True, inline="always")
def _run(n_p: int, n_c: int, width: int, p: int) -> int:  # pragma: no cover - compiled
    # how many columns the sum of damping node p reads: the vector's width, the next node's first
    # columns times the vector's zeros, for all but the row's last node (whose next columns may be
    # another row's or past the array), when the width stays within the next node's columns
    if p < n_p - 1 and width <= 2 * n_c:
        return width
    return n_c


@numba.njit(cache=True, nogil=True, fastmath=_FLAGS, boundscheck=False, inline="always")
def _dot(rows: np.ndarray, r: int, p: int, z: np.ndarray, n_c: int) -> np.float32:  # pragma: no cover
    # the one float32 sum of every path (a node alone, a stencil, the histories): the same rows
    # and vector give the same bits whichever loop reads them
    acc = np.float32(0.0)
    for c in range(n_c):
        acc += np.float32(rows[r, p, c]) * z[p, c]
    return acc


@numba.njit(cache=True, nogil=True, fastmath=_FLAGS, boundscheck=False)
def _add_rows(
    rows: np.ndarray,
    z: np.ndarray,
    weight: float,
    starts: np.ndarray,
    stops: np.ndarray,
    out: np.ndarray,
    offset: int,
) -> None:  # pragma: no cover - compiled; tests call it through the blocks
    n_p, n_c = rows.shape[1], rows.shape[2]
    _check_zeros(z, n_c)
    k = offset
    for i in range(starts.shape[0]):
        for r in range(starts[i], stops[i]):
            for p in range(n_p):
                out[p, k] += weight * np.float64(_dot(rows, r, p, z, _run(n_p, n_c, z.shape[1], p)))
            k += 1


def add_stencil_rows(
    rows: Sequence[np.ndarray],
    z: np.ndarray,
    weights: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    out: np.ndarray,
    offset: int,
) -> None:
    """`add_rows` for the four blocks of a speed stencil at once: ``out[p, k] += sum over n of
    weights[n] * (rows[n][r_k, p] @ z[n, p])``, z (4, P, columns) float32.  One loop reads the
    four blocks row by row in turn: four streams of memory in flight instead of one, measured
    1.3x faster than four `add_rows` on rows no cache holds (benchmarks/README.md, "Cost of a request"),
    with the same sums (`_dot`).  Pad a shorter stencil with a repeated block of weight 0."""
    if len(rows) != 4:
        raise ValueError(f"a stencil has four blocks' rows, got {len(rows)}")
    r0, r1, r2, r3 = rows
    shape = r0.shape
    if not (
        r0.flags.c_contiguous
        and r1.flags.c_contiguous
        and r2.flags.c_contiguous
        and r3.flags.c_contiguous
        and r1.shape == shape
        and r2.shape == shape
        and r3.shape == shape
    ):
        raise ValueError("a stencil's rows must be four C-contiguous arrays of one shape")
    _check_vector(z, shape[2])
    _add_stencil_rows(r0, r1, r2, r3, z, weights, starts, stops, out, offset)


@numba.njit(cache=True, nogil=True, fastmath=_FLAGS, boundscheck=False)
def _add_stencil_rows(
    r0: np.ndarray,
    r1: np.ndarray,
    r2: np.ndarray,
    r3: np.ndarray,
    z: np.ndarray,
    weights: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    out: np.ndarray,
    offset: int,
) -> None:  # pragma: no cover - compiled; tests call it through the query
    n_p, n_c = r0.shape[1], r0.shape[2]
    for j in range(4):
        _check_zeros(z[j], n_c)
    w0, w1, w2, w3 = weights[0], weights[1], weights[2], weights[3]
    k = offset
    for i in range(starts.shape[0]):
        for r in range(starts[i], stops[i]):
            for p in range(n_p):
                n = _run(n_p, n_c, z.shape[2], p)
                a0 = _dot(r0, r, p, z[0], n)
                a1 = _dot(r1, r, p, z[1], n)
                a2 = _dot(r2, r, p, z[2], n)
                a3 = _dot(r3, r, p, z[3], n)
                out[p, k] += (
                    w0 * np.float64(a0) + w1 * np.float64(a1) + w2 * np.float64(a2) + w3 * np.float64(a3)
                )
            k += 1


def entry_products(
    entries: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], s: np.ndarray, n_reached: int
) -> np.ndarray:
    """(4, P x 2nv) float32: ``E^T s`` of (18) for the four blocks of a stencil (``entries`` their
    ``entry_by_ramp``, (ramps, P, 2nv) C-contiguous; s (ramps,) float32), the first ``n_reached``
    ramps (the others' entry states are zero).  One loop over the four, as `add_stencil_rows`:
    1.8x faster than four matrix-vector products on states no cache holds."""
    if not all(e.flags.c_contiguous and e.shape == entries[0].shape for e in entries):
        raise ValueError("a stencil's entry states must be C-contiguous and of one shape")
    n_ramps, n_p, n_s = entries[0].shape
    out = np.empty((4, n_p * n_s), dtype=np.float32)
    flat = [e.reshape(n_ramps, n_p * n_s) for e in entries]
    _entry_products(flat[0], flat[1], flat[2], flat[3], s, n_reached, out)
    return out


@numba.njit(cache=True, nogil=True, fastmath=_FLAGS, boundscheck=False)
def _entry_products(
    e0: np.ndarray, e1: np.ndarray, e2: np.ndarray, e3: np.ndarray, s: np.ndarray, n: int, out: np.ndarray
) -> None:  # pragma: no cover - compiled; tests call it through the query
    m = e0.shape[1]
    out[:] = 0.0
    for k in range(n):
        sk = s[k]
        for j in range(m):
            out[0, j] += sk * e0[k, j]
            out[1, j] += sk * e1[k, j]
            out[2, j] += sk * e2[k, j]
            out[3, j] += sk * e3[k, j]


def query_vectors(
    entries: Sequence[np.ndarray], scales: Sequence[np.ndarray], s: np.ndarray, n_far: int, n_reached: int
) -> np.ndarray:
    """(4, P, `vector_width` (columns)) float32: per block of a stencil
    ``scale * [1, E^T s, s_direct]`` of (18), zeros after it,
    what `add_stencil_rows` multiplies the rows by (`app.physics.responses.stencil_vectors`):
    ``entries`` the four blocks' ``entry_by_ramp`` (ramps, P, 2nv), ``scales`` their rows' scales
    (P, columns) float32, s (ramps,) float32, the first ``n_far`` ramps far (no direct column),
    those from ``n_reached`` on not reached at entry.  One compiled call: assembling the vectors
    with numpy cost about as much as the entry products themselves (a throwaway stage timing).
    `entry_products`' loop, so the same bits."""
    if len(entries) != 4 or not all(e.flags.c_contiguous and e.shape == entries[0].shape for e in entries):
        raise ValueError("a stencil's entry states must be four C-contiguous arrays of one shape")
    n_ramps, n_p, n_s = entries[0].shape
    n_c = 1 + n_s + s.shape[0] - n_far
    if not all(q.shape == (n_p, n_c) for q in scales) or len(scales) != 4:
        raise ValueError(f"a stencil's scales must be four ({n_p}, {n_c}) arrays")
    e = [entry.reshape(n_ramps, n_p * n_s) for entry in entries]
    q = scales
    out = np.zeros((4, n_p, vector_width(n_c)), dtype=np.float32)
    _query_vectors(e[0], e[1], e[2], e[3], q[0], q[1], q[2], q[3], s, n_far, n_reached, out)
    return out


@numba.njit(cache=True, nogil=True, fastmath=_FLAGS, boundscheck=False)
def _query_vectors(
    e0: np.ndarray,
    e1: np.ndarray,
    e2: np.ndarray,
    e3: np.ndarray,
    q0: np.ndarray,
    q1: np.ndarray,
    q2: np.ndarray,
    q3: np.ndarray,
    s: np.ndarray,
    n_far: int,
    n_reached: int,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled; tests call it through the query
    products = np.empty((4, e0.shape[1]), dtype=np.float32)
    _entry_products(e0, e1, e2, e3, s, n_reached, products)
    _scaled_vector(q0, products[0], s, n_far, out[0])
    _scaled_vector(q1, products[1], s, n_far, out[1])
    _scaled_vector(q2, products[2], s, n_far, out[2])
    _scaled_vector(q3, products[3], s, n_far, out[3])


@numba.njit(cache=True, nogil=True, fastmath=_FLAGS, boundscheck=False, inline="always")
def _scaled_vector(
    q: np.ndarray, products: np.ndarray, s: np.ndarray, n_far: int, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    n_p, n_c = q.shape
    n_s = products.shape[0] // n_p
    for p in range(n_p):
        out[p, 0] = q[p, 0]
        for j in range(n_s):
            out[p, 1 + j] = q[p, 1 + j] * products[p * n_s + j]
        for c in range(1 + n_s, n_c):
            out[p, c] = q[p, c] * s[n_far + c - 1 - n_s]
