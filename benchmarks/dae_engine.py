"""DAE-engine cost: `.venv/bin/python benchmarks/dae_engine.py [--grid KEY=VALUE ...]`.

Prints, for the default response set of the paper's bridge and truck (or the grid given):

* precompute time, blocks one after another in one process, and over 2 processes (one block per
  task, BLAS threads 1 in each, as the Dask workers run them);
* stored size with each codec, and the in-memory size;
* query time in-process for a 60 m profile: DAE curve + optimum, at a speed node and between nodes
  (median and 99th percentile of 300 queries on fresh profiles), and the robust +/- 5 km/h query.

Writes the set (float32) to benchmarks/.cache/default-set.bfdrs (or --out) for
benchmarks/dae_accuracy.py.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import CACHE, percentile

# isort: split

import argparse
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from app.physics.beam import Bridge
from app.physics.dae import dae_curve
from app.physics.presets import build_vehicle
from app.physics.response_codec import CODECS, encode_set
from app.physics.responses import ResponseGrid, compute_block, empty_response_set
from app.physics.synthesis import synthesize_profile


def _block(args):
    grid, i = args
    return compute_block(build_vehicle("harris2007-5axle"), Bridge(), grid, i)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--grid", nargs="*", default=[], help="ResponseGrid fields, e.g. n_speeds=31")
    parser.add_argument("--skip-serial", action="store_true", help="only the 2-process precompute")
    parser.add_argument("--out", type=Path, default=CACHE, help=f"where to write the set (default {CACHE})")
    args = parser.parse_args()
    fields = {}
    for item in args.grid:
        key, value = item.split("=")
        fields[key] = type(getattr(ResponseGrid(), key))(value)
    grid = ResponseGrid(**fields)
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    rs = empty_response_set(truck, bridge, grid)
    lay = rs.layout
    print(f"grid: {grid.as_dict()}")
    print(
        f"layout: {lay.n_rows} rows ({int(lay.in_window.sum())} in the window), {lay.n_ramps} ramps, "
        f"{lay.n_columns} columns ({lay.n_direct} direct), "
        f"{grid.n_speeds} speeds x {grid.n_dampings} dampings"
    )
    if not args.skip_serial:
        t0 = time.perf_counter()
        for i in range(grid.n_speeds):
            rs = rs.with_block(compute_block(truck, bridge, grid, i))
        print(f"precompute, 1 process: {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        blocks = list(pool.map(_block, [(grid, i) for i in range(grid.n_speeds)]))
    print(f"precompute, 2 processes: {time.perf_counter() - t0:.1f} s")
    for b in blocks:
        rs = rs.with_block(b)
    for codec in CODECS:
        data = encode_set(rs, codec)
        print(f"stored size, {codec}: {len(data) / 2**20:.1f} MiB")
        if codec == "float32":
            args.out.parent.mkdir(exist_ok=True)
            args.out.write_bytes(data)
    print(f"in memory: {rs.nbytes / 2**20:.1f} MiB")

    rng = np.random.default_rng(7)
    nodes = grid.speed_nodes_kmh()
    cases = [
        synthesize_profile(60.0, roughness=["A", "B", "C", "D"][k % 4], seed=9000 + k, x0_m=-grid.approach_m)
        for k in range(300)
    ]
    for label, speeds in (
        ("at a speed node", nodes[rng.integers(len(nodes), size=len(cases))]),
        ("between nodes", rng.uniform(grid.speed_min_kmh, grid.speed_max_kmh, len(cases))),
    ):
        for p, v in list(zip(cases, speeds, strict=True))[:10]:  # warm-up
            dae_curve(rs, p, float(v))
        times = []
        for p, v in zip(cases, speeds, strict=True):
            t = time.perf_counter()
            dae_curve(rs, p, float(v))
            times.append(time.perf_counter() - t)
        print(
            f"query {label}: median {statistics.median(times) * 1e3:.2f} ms, "
            f"p99 {percentile(times, 99) * 1e3:.2f} ms over {len(times)}"
        )
    times = []
    for p in cases[:40]:
        v = float(rng.uniform(grid.speed_min_kmh + 5, grid.speed_max_kmh - 5))
        t = time.perf_counter()
        dae_curve(rs, p, v, speed_uncertainty_kmh=5.0)
        times.append(time.perf_counter() - t)
    print(f"robust query +/- 5 km/h: median {statistics.median(times) * 1e3:.1f} ms over {len(times)}")


if __name__ == "__main__":
    main()
