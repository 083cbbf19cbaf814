"""Would a low-rank form of the coarse rows let a sent profile's query read fewer bytes?

Each block's coarse rows A (dampings x coarse rows x columns) are written as A V V^T + R, with V
the first r right singular vectors of coarse rows from every third block (one basis for the set),
and each row's residual norm |R_i| kept.  A query would read A V (r numbers a row) and V, bound
each row's error by |R_i| |z| (Cauchy-Schwarz), drop the rows that the bound of
`app.physics.dae._rows_that_count` proves can matter at no damping, and read the exact rows of the
rest.  Prints, per rank, the median bound, the share of coarse rows that survive, and the bytes
such a query would read against today's (all coarse rows), on 30 of the very rough cases of
dae_rows.py and 20 ISO A-D roads.  Reads the set that dae_engine.py writes.

    .venv/bin/python benchmarks/dae_lowrank.py [--set benchmarks/.cache/default-set.bfdrs]
"""

from _common import CACHE

# isort: split

import argparse
from pathlib import Path

import numpy as np
from dae_rows import rough_cases

from app.physics import dae
from app.physics.response_codec import decode_set
from app.physics.synthesis import synthesize_profile


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--set", type=Path, default=CACHE)
    args = parser.parse_args()
    rs = decode_set(args.set.read_bytes())
    lay = rs.layout
    nc, columns = lay.n_coarse, lay.n_columns
    print(f"{nc} coarse rows, {columns} columns ({lay.n_state} state), {rs.grid.n_dampings} dampings")
    roads = [
        (synthesize_profile(60.0, roughness="ABCD"[k % 4], seed=9000 + k, x0_m=-50.0), 60 + 1.7 * k)
        for k in range(20)
    ]
    cases = rough_cases()[:30] + roads
    sample = np.concatenate(
        [rs.blocks[i].moment[:, :nc].reshape(-1, columns) for i in range(0, rs.grid.n_speeds, 3)]
    ).astype(np.float64)
    _, sv, vt = np.linalg.svd(sample, full_matrices=False)
    print("singular values / the first, at 1, 6, 11, 21, 31, 41, 61, 81, 121:")
    print("   ", np.array2string(sv[[0, 5, 10, 20, 30, 40, 60, 80, 120]] / sv[0], precision=6))
    n_weight = dae._negative_weight(rs)
    for rank in (16, 24, 32, 48, 64):
        basis = vt[:rank].T
        kept, bounds = [], []
        for profile, v in cases:
            s = dae.ramp_scale_factors(rs, profile)
            idx, w = dae.speed_weights(rs, v)
            blocks = dae._blocks(rs, idx)
            z = dae._node_vectors(rs, s, blocks)
            exact = dae._rows_at(blocks, w, z, slice(0, nc)).astype(np.float64)
            approx, err = np.zeros_like(exact), np.zeros_like(exact)
            for block, wi, zi in zip(blocks, w, z, strict=True):
                a = block.moment[:, :nc].astype(np.float64)
                b = a @ basis
                residual = np.linalg.norm(a - b @ basis.T, axis=2)
                zz = zi.astype(np.float64)
                approx += wi * np.einsum("pnr,pr->pn", b, zz @ basis)
                err += abs(wi) * residual * np.linalg.norm(zz, axis=1)[:, None]
            assert np.all(np.abs(approx - exact) <= err + 1e-6)  # the bound holds
            hi, lo = (approx + err).max(axis=0), (approx - err).min(axis=0)
            upper = hi + n_weight * (hi - lo)
            floor = (lo - n_weight * (hi - lo)).max()
            kept.append(float((upper >= floor - dae.WINDOW_MARGIN).mean()))
            bounds.append(float(np.median(err)))
        read = (rank * (nc + columns) + np.mean(kept) * nc * columns) / (nc * columns)
        print(
            f"rank {rank}: median bound {np.median(bounds):.4f} M0, coarse rows kept {np.mean(kept):.2f} "
            f"(max {np.max(kept):.2f}), bytes read against today's {read:.2f}"
        )


if __name__ == "__main__":
    main()
