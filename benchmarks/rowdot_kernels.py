"""The query's row sums, kernel by kernel: `.venv/bin/python benchmarks/rowdot_kernels.py`.

On synthetic blocks of the default grid's shapes (7 damping nodes, 204 coarse rows, 221 columns,
500 reached ramps x 16 entry states), 400 of them (1.2 GB, far more than any cache) so that
every read comes from memory, as a query's does on a network of bridges; medians of 400 calls on
random blocks.  Prints, per speed node or per stencil of four:

* the coarse rows: numpy's float32 product (what the code of 0166933 did), numpy on the int16 rows
  (``np.matmul(q, z, dtype=float32)``: it converts the rows first), the compiled loop on int16
  rows damping-major and row-major, four blocks one after another and in one loop;
* a query's fine rows (16 runs of 5 rows), damping-major against row-major;
* the entry products of four blocks: numpy's four products against one compiled loop;
* the ceiling: a compiled sum of the same int16 bytes (no arithmetic to speak of);
* the query vector as wide as the rows (221 columns: the compiled sum's last 29 one at a time)
  against `vector_width` (224, zeros after: every damping node's sum but a row's last in whole
  turns of 32), for the stencil's coarse and fine rows.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import statistics
import time

import numpy as np

from app.physics.rowdot import add_rows, add_stencil_rows, entry_products, vector_width

N_BLOCKS, P, ROWS, COLUMNS, RAMPS, STATES = 400, 7, 919, 221, 500, 16
N_COARSE = 204


def _median_us(f, n_blocks: int, rng: np.random.Generator, calls: int = 400) -> float:
    times = []
    for _ in range(calls):
        i = int(rng.integers(n_blocks - 4))
        t = time.perf_counter()
        f(i)
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e6


def main() -> None:
    import numba

    rng = np.random.default_rng(0)
    by_row = [rng.integers(-32767, 32767, size=(ROWS, P, COLUMNS), dtype=np.int16) for _ in range(N_BLOCKS)]
    by_damping = [np.ascontiguousarray(b.transpose(1, 0, 2)) for b in by_row]
    as_float = [b[:, :N_COARSE].astype(np.float32) for b in by_damping]
    entries = [rng.normal(size=(RAMPS, P, STATES)).astype(np.float32) for _ in range(N_BLOCKS)]
    z = rng.normal(size=(4, P, COLUMNS)).astype(np.float32)
    s = rng.normal(size=RAMPS).astype(np.float32)
    out = np.zeros((P, ROWS))
    coarse = (np.zeros(1, np.int64), np.full(1, N_COARSE, np.int64))
    fine_starts = np.sort(rng.choice(np.arange(N_COARSE + 5, ROWS - 10, 8), 16, replace=False))
    fine = (fine_starts, fine_starts + 5)
    weights = np.array([0.1, 0.4, 0.4, 0.1])

    @numba.njit(cache=False, fastmath={"reassoc", "contract"}, boundscheck=False)
    def by_damping_rows(rows, zp, starts, stops, o):  # the same sum, damping-major rows
        n_p, n_c = rows.shape[0], rows.shape[2]
        for p in range(n_p):
            k = 0
            for i in range(starts.shape[0]):
                for r in range(starts[i], stops[i]):
                    acc = np.float32(0.0)
                    for c in range(n_c):
                        acc += np.float32(rows[p, r, c]) * zp[p, c]
                    o[p, k] += np.float64(acc)
                    k += 1

    @numba.njit(cache=False, boundscheck=False)
    def touch(rows, n_rows):  # every byte read once, nothing computed: the memory's ceiling
        total = 0
        for r in range(n_rows):
            for p in range(rows.shape[1]):
                for c in range(rows.shape[2]):
                    total += rows[r, p, c]
        return total

    by_damping_rows(by_damping[0], z[0], *coarse, out)
    touch(by_row[0], N_COARSE)
    add_rows(by_row[0], z[0], 1.0, *coarse, out, 0)
    add_stencil_rows(tuple(by_row[:4]), z, weights, *coarse, out, 0)
    entry_products(tuple(entries[:4]), s, RAMPS)

    zf = z[0][:, :, None]
    rows = by_row
    wide = np.zeros((4, P, vector_width(COLUMNS)), dtype=np.float32)
    wide[:, :, :COLUMNS] = z
    add_stencil_rows(tuple(by_row[:4]), wide, weights, *coarse, out, 0)

    def stencil_wide(i: int, part: tuple[np.ndarray, np.ndarray]) -> None:
        add_stencil_rows(tuple(rows[i : i + 4]), wide, weights, *part, out, 0)

    def stencil(i: int, part: tuple[np.ndarray, np.ndarray]) -> None:
        add_stencil_rows(tuple(rows[i : i + 4]), z, weights, *part, out, 0)

    def one_by_one(i: int, part: tuple[np.ndarray, np.ndarray]) -> None:
        for k in range(4):
            add_rows(rows[i + k], z[k], weights[k], *part, out, 0)

    table = {
        "coarse rows of one block (7 x 204 x 221)": [
            ("numpy float32 product (0166933 code)", lambda i: np.matmul(as_float[i], zf)),
            (
                "numpy on int16, dtype=float32",
                lambda i: np.matmul(by_damping[i][:, :N_COARSE], zf, dtype=np.float32),
            ),
            ("compiled, int16 damping-major", lambda i: by_damping_rows(by_damping[i], z[0], *coarse, out)),
            ("compiled, int16 row-major (add_rows)", lambda i: add_rows(rows[i], z[0], 1.0, *coarse, out, 0)),
            ("ceiling: a compiled sum of the same bytes", lambda i: touch(rows[i], N_COARSE)),
        ],
        "coarse rows of a stencil of four blocks": [
            ("add_rows four times", lambda i: one_by_one(i, coarse)),
            ("add_stencil_rows (one loop)", lambda i: stencil(i, coarse)),
        ],
        "fine rows of one block (16 runs of 5 rows)": [
            ("compiled, damping-major", lambda i: by_damping_rows(by_damping[i], z[0], *fine, out)),
            ("compiled, row-major (add_rows)", lambda i: add_rows(rows[i], z[0], 1.0, *fine, out, 0)),
        ],
        "fine rows of a stencil of four blocks": [
            ("add_rows four times", lambda i: one_by_one(i, fine)),
            ("add_stencil_rows (one loop)", lambda i: stencil(i, fine)),
        ],
        "a stencil's rows, the query vector 221 wide against vector_width (224)": [
            ("coarse rows, 221", lambda i: stencil(i, coarse)),
            ("coarse rows, 224 (zeros after)", lambda i: stencil_wide(i, coarse)),
            ("fine rows, 221", lambda i: stencil(i, fine)),
            ("fine rows, 224 (zeros after)", lambda i: stencil_wide(i, fine)),
        ],
        "entry products E^T s of four blocks (500 ramps x 7 x 16)": [
            (
                "numpy, four products",
                lambda i: [s @ entries[i + k].reshape(RAMPS, P * STATES) for k in range(4)],
            ),
            ("entry_products (one loop)", lambda i: entry_products(tuple(entries[i : i + 4]), s, RAMPS)),
        ],
    }
    print(
        f"{N_BLOCKS} synthetic blocks ({N_BLOCKS * by_row[0].nbytes / 2**30:.1f} GiB int16), medians in us:"
    )
    for title, rows_of in table.items():
        print(f"{title}:")
        for label, f in rows_of:
            print(f"  {label:<44} {_median_us(f, N_BLOCKS, rng):7.1f}")


if __name__ == "__main__":
    main()
