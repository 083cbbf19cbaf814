"""Verify's cost and answers, the bounded search against the DAE's bracket, in one run:
`.venv/bin/python benchmarks/verify_speed.py [--cases N]`.

On the paper's bridge and truck with the default set (benchmarks/.cache/default-set.bfdrs, written
by benchmarks/dae_engine.py), per case a road (the roughnesses and defects of dae_accuracy.py) and
a random speed between nodes; the simulation is the API's (the set's crossing and road,
`simulation_inputs`), the sweep the API's default 9 dampings.  Each case runs `sweep_daf` twice in
random order: without a guess (the bounded search between the sweep's neighbours: what verify did
before) and with the DAE's minimiser as the guess (what it does now).  Prints per case the two
optima and times, then the medians, their ratio, how often the bracket held, and the largest
differences of the optima (in damping and in DAF: the full simulation is the judge of both), and
what one simulation costs for 1, 3, 9 and 12 dampings in each form of the deck step.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import CACHE, need_default_set, percentile

# isort: split

import argparse
import random
import time

import numpy as np
from dae_accuracy import profiles

from app.physics import crossing as crossing_module
from app.physics.beam import Bridge
from app.physics.crossing import simulate_crossing
from app.physics.dae import dae_curve, simulation_inputs
from app.physics.presets import build_vehicle
from app.physics.response_codec import decode_set
from app.physics.verify import sweep_daf
from app.service.queries import DEFAULT_SWEEP_KNS_M


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", type=int, default=20)
    parser.add_argument("--seed", type=int, default=7000)
    args = parser.parse_args()
    need_default_set()
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    rs = decode_set(CACHE.read_bytes())
    nodes = rs.grid.speed_nodes_kmh()
    rng = np.random.default_rng(args.seed)
    order = random.Random(args.seed)
    sweep = list(DEFAULT_SWEEP_KNS_M)
    times: dict[str, list[float]] = {"bounded search": [], "DAE bracket": []}
    d_c, d_daf, held = [], [], 0
    print("| case | speed | c bounded / bracket | DAF bounded / bracket | s bounded / bracket | refined by |")
    print("|---|---|---|---|---|---|")
    for label, profile in profiles(args.cases, args.seed):
        i = int(rng.integers(len(nodes) - 1))
        v = float(nodes[i] + rng.uniform(0.2, 0.8) * (nodes[i + 1] - nodes[i]))
        crossing, road = simulation_inputs(truck, bridge, rs, profile, v)
        curve = dae_curve(rs, profile, v, passive_damping_kns_m=rs.grid.damping_min_kns_m)
        guess = curve.optimal_damping_kns_m
        runs = [("bounded search", None), ("DAE bracket", guess)]
        order.shuffle(runs)
        out = {}
        for name, g in runs:
            t = time.perf_counter()
            out[name] = sweep_daf(truck, bridge, crossing, road, sweep, g)
            times[name].append(time.perf_counter() - t)
        a, b = out["bounded search"], out["DAE bracket"]
        assert a.daf == b.daf  # the sweep's own DAFs are the same simulations
        held += b.refined_by == "dae-bracket"
        d_c.append(abs(a.optimal_damping_kns_m - b.optimal_damping_kns_m))
        d_daf.append(b.optimal_daf - a.optimal_daf)
        print(
            f"| {label} | {v:.2f} | {a.optimal_damping_kns_m:.3f} / {b.optimal_damping_kns_m:.3f} | "
            f"{a.optimal_daf:.6f} / {b.optimal_daf:.6f} | {times['bounded search'][-1]:.2f} / "
            f"{times['DAE bracket'][-1]:.2f} | {b.refined_by} |",
            flush=True,
        )
    # what one simulation costs against its number of dampings (the last case's crossing), in both
    # forms of the deck step (app.physics.crossing.run_deck): the maps (before 46696d2 the only
    # one) and the direct step a verify's one column now takes; interleaved, median of 5
    cost: dict[tuple[str, int], list[float]] = {}
    worst = 0.0
    for _ in range(5):
        for n in (1, 3, 9, 12):
            cs = np.linspace(5e3, 45e3, n)
            daf = {}
            for form, columns in (("maps", 0), ("direct", crossing_module.DIRECT_MAX_COLUMNS)):
                saved, crossing_module.DIRECT_MAX_COLUMNS = crossing_module.DIRECT_MAX_COLUMNS, columns
                try:
                    t = time.perf_counter()
                    daf[form] = simulate_crossing(truck, bridge, crossing, road, cs, detail=False).daf
                    cost.setdefault((form, n), []).append(time.perf_counter() - t)
                finally:
                    crossing_module.DIRECT_MAX_COLUMNS = saved
            worst = max(worst, float(np.max(np.abs(daf["direct"] - daf["maps"]))))
    for form in ("maps", "direct"):
        print(
            f"\none simulation, {form} form (median of 5): "
            + ", ".join(f"{n} dampings {1e3 * percentile(cost[(form, n)], 50):.0f} ms" for n in (1, 3, 9, 12))
        )
    print(f"the two forms' DAFs differ by at most {worst:.1e}")
    old, new = (percentile(times[k], 50) for k in ("bounded search", "DAE bracket"))
    print(
        f"\nverify's simulation, {args.cases} cases: median {old:.3f} s (bounded search) against {new:.3f} s "
        f"(DAE bracket): {new / old:.2f}x; the bracket held in {held} of {args.cases}"
    )
    print(
        f"optimum differences: |c| at most {max(d_c):.3f} kNs/m (median {percentile(d_c, 50):.3f}); "
        f"DAF bracket - bounded at most {max(d_daf):+.1e}, at least {min(d_daf):+.1e}"
    )


if __name__ == "__main__":
    main()
