"""(18) summed over a block's columns at chosen rows, compiled: the one loop of a query that reads
the response set's bytes.

``out[p, offset + k] += weight * (rows[r_k, p] @ z[p])`` for the rows ``r_k`` of the ranges
``starts[i]:stops[i]``, in order, with ``rows`` (rows, P, columns) int16 or float32, row-major
(a row's P damping nodes side by side, so a run of rows is one stretch of memory: measured 2x
faster on a query's ~16 short runs of fine rows than damping-major), and ``z`` (P, columns)
float32 (for int16 rows the codec's scale is folded into ``z``: ``(q s) z = q (s z)``).
Each row's sum runs in float32, as the BLAS products it replaces did; the weighted sum over speed
nodes in float64, as before.

Why compiled: numpy has no product of int16 by float32; ``np.matmul(q, z, dtype=float32)``
converts the rows in a buffer first, and on the 2-core machine of issue 14 it read int16 rows at
about the speed it read float32 ones, so storing the rows as int16 halved the bytes but not the
time.  This loop converts in registers; `benchmarks/dae_engine.py` prints both.
"""

from __future__ import annotations

import numba
import numpy as np

# reassociation lets the column sum vectorise (the order of a float32 sum changes, as BLAS's does
# between machines); no other fast-math licence: NaN and inf propagate as in numpy
_FLAGS = {"reassoc", "contract"}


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
    _add_rows(rows, z, weight, starts, stops, out, offset)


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
    k = offset
    for i in range(starts.shape[0]):
        for r in range(starts[i], stops[i]):
            # four damping nodes at a time: four sums in flight over one stretch of memory
            p = 0
            while p + 4 <= n_p:
                a0 = a1 = a2 = a3 = np.float32(0.0)
                for c in range(n_c):
                    a0 += np.float32(rows[r, p, c]) * z[p, c]
                    a1 += np.float32(rows[r, p + 1, c]) * z[p + 1, c]
                    a2 += np.float32(rows[r, p + 2, c]) * z[p + 2, c]
                    a3 += np.float32(rows[r, p + 3, c]) * z[p + 3, c]
                out[p, k] += weight * np.float64(a0)
                out[p + 1, k] += weight * np.float64(a1)
                out[p + 2, k] += weight * np.float64(a2)
                out[p + 3, k] += weight * np.float64(a3)
                p += 4
            while p < n_p:
                acc = np.float32(0.0)
                for c in range(n_c):
                    acc += np.float32(rows[r, p, c]) * z[p, c]
                out[p, k] += weight * np.float64(acc)
                p += 1
            k += 1
