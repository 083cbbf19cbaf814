"""DAE accuracy against full simulations: `.venv/bin/python benchmarks/dae_accuracy.py [SET]`.

SET is a response-set file (as written by benchmarks/dae_engine.py); without it the default set
is computed first (about a minute).  Cases: fresh seeds (never used in tuning: 5000+) of ISO 8608
classes A-D and of the paper's G_d(n0) = 32e-6 and 64e-6 m^3, plus class-B roads with a pothole
on the approach, a pothole on the deck and a 10 mm step at the deck joint.  For every case it
measures, each against a full simulation on the same knots and time steps:

* grid: at a speed node, |DAE - DAF_full| at every damping node;
* arbitrary: at a random speed between nodes, |DAE - DAF_full| at 4 random dampings in range;
* choice: DAF_full(c_hat) - min over c of DAF_full(c), the minimum from a 41-point sweep refined by
  a bounded scalar search of full simulations, at the arbitrary speed.

Prints one line per case and the worst and median of each measure; `--cases N` sets the count.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from app.physics.beam import Bridge
from app.physics.dae import (
    dae_curve,
    damping_weights,
    full_simulation,
    histories_at_speed,
    ramp_scale_factors,
)
from app.physics.presets import build_vehicle
from app.physics.response_codec import CODECS, decode_set, encode_set
from app.physics.responses import ResponseGrid, compute_response_set
from app.physics.synthesis import synthesize_profile, with_pothole, with_step

ROUGHNESS = ["A", "B", "C", "D", 32e-6, 64e-6]


def profiles(n_cases: int, seed0: int = 5000):
    """(label, profile) cycling through the roughnesses, then the three discrete defects."""
    out = []
    k = 0
    while len(out) < n_cases - 3:
        rough = ROUGHNESS[k % len(ROUGHNESS)]
        seed = seed0 + k
        label = f"{rough if isinstance(rough, str) else f'{rough * 1e6:g}e-6'} seed {seed}"
        out.append((label, synthesize_profile(62.0, roughness=rough, seed=seed, x0_m=-51.0)))
        k += 1
    base = synthesize_profile(62.0, roughness="B", seed=seed0 + 999, x0_m=-51.0)
    out.append(("B + pothole -3 m", with_pothole(base, -3.0, 0.6, 0.03)))
    out.append(("B + pothole deck", with_pothole(base, 4.0, 0.6, 0.03)))
    out.append(("B + step joint", with_step(base, 0.0, 0.01)))
    return out[:n_cases]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("set", nargs="?", help="response-set file; default: compute the default set")
    parser.add_argument("--cases", type=int, default=54)
    parser.add_argument("--seed", type=int, default=5000)
    parser.add_argument("--codec", choices=CODECS, help="round-trip the set through this codec first")
    args = parser.parse_args()
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    if args.set:
        rs = decode_set(Path(args.set).read_bytes())
    else:
        t0 = time.perf_counter()
        rs = compute_response_set(truck, bridge, ResponseGrid())
        print(f"computed the default set in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.codec:
        rs = decode_set(encode_set(rs, args.codec))
        print(f"set round-tripped through the {args.codec} codec", file=sys.stderr)
    g = rs.grid
    nodes_v, nodes_c = g.speed_nodes_kmh(), g.damping_nodes_kns_m()
    rng = np.random.default_rng(args.seed)
    grid_err, arb_err, choice_err = [], [], []
    print("| case | grid speed | max grid err | speed | max arbitrary err | c_hat | choice err | c_full |")
    print("|---|---|---|---|---|---|---|---|")
    for label, profile in profiles(args.cases, args.seed):
        # grid speed and dampings
        v_node = float(nodes_v[rng.integers(len(nodes_v))])
        s = ramp_scale_factors(rs, profile)
        dae_nodes = histories_at_speed(rs, s, v_node).max(axis=1)
        daf_nodes = full_simulation(truck, bridge, rs, profile, v_node, nodes_c).daf[:, 0]
        e_grid = float(np.abs(dae_nodes - daf_nodes).max())
        # arbitrary speed (between nodes) and dampings
        i = int(rng.integers(len(nodes_v) - 1))
        v = float(nodes_v[i] + rng.uniform(0.2, 0.8) * (nodes_v[i + 1] - nodes_v[i]))
        c_rand = rng.uniform(g.damping_min_kns_m, g.damping_max_kns_m, 4)
        sweep = np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, 41)
        result = dae_curve(rs, profile, v)
        cs = np.concatenate([c_rand, sweep, [result.optimal_damping_kns_m]])
        daf = full_simulation(truck, bridge, rs, profile, v, cs).daf[:, 0]
        H = histories_at_speed(rs, s, v)
        dae_rand = (damping_weights(rs, c_rand) @ H).max(axis=1)
        e_arb = float(np.abs(dae_rand - daf[:4]).max())
        # choice: the full simulation's own minimum, refined around the best sweep point
        j = int(np.argmin(daf[4:-1]))
        lo, hi = sweep[max(j - 1, 0)], sweep[min(j + 1, len(sweep) - 1)]

        def f(c: float, profile=profile, v=v) -> float:
            return float(full_simulation(truck, bridge, rs, profile, v, [c]).daf[0, 0])

        found = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 0.05})
        # the minimum over c includes c_hat itself, so the choice error is >= 0 by definition
        best_c, best = min(
            [(found.x, found.fun), (sweep[j], daf[4 + j]), (result.optimal_damping_kns_m, daf[-1])],
            key=lambda pair: pair[1],
        )
        e_choice = float(daf[-1] - best)
        grid_err.append(e_grid)
        arb_err.append(e_arb)
        choice_err.append(e_choice)
        print(
            f"| {label} | {v_node:.2f} | {e_grid:.1e} | {v:.2f} | {e_arb:.1e} | "
            f"{result.optimal_damping_kns_m:.2f} | {e_choice:.1e} | {best_c:.2f} |",
            flush=True,
        )
    print()
    for name, errs, goal in (
        ("grid |DAE - DAF|", grid_err, 1e-3),
        ("arbitrary |DAE - DAF|", arb_err, 3e-3),
        ("choice DAF(c_hat) - min DAF", choice_err, 2e-3),
    ):
        print(
            f"{name}: worst {max(errs):.2e}, median {statistics.median(errs):.2e} over {len(errs)} cases "
            f"(goal <= {goal:g}){'' if max(errs) <= goal else '  GOAL MISSED'}"
        )


if __name__ == "__main__":
    main()
