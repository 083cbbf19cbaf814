"""Which rows a set keeps and a query reads: `.venv/bin/python benchmarks/dae_rows.py [SET]`.

1. Full simulations on 24 roads (ISO A-D, 32e-6 and 64e-6 m^3) at 60, 75, 90 and 120 km/h and
   three dampings: how much the maximum moment changes when only every k-th time step is kept
   (why rows are stored at every step), and where the front axle is at the maximum (why the window
   of static moment >= 0.3 M0 is wide enough).
2. With the response set (SET, default benchmarks/.cache/default-set.bfdrs): the two-stage row
   evaluation against all rows on 60 very rough cases, for the default margin and for none, with
   the query time of each.
3. The stored-profile query (the profile's histories, every row) against the full evaluation, on
   those 60 cases and the 54 of benchmarks/dae_accuracy.py.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import CACHE

# isort: split

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from app.physics import dae
from app.physics.beam import Bridge, static_midspan_moment_nm
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle
from app.physics.response_codec import decode_set
from app.physics.synthesis import synthesize_profile, with_pothole


def sampling() -> None:
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    roads = [
        synthesize_profile(61.0, roughness=r, seed=s, x0_m=-50.0)
        for r in ("A", "B", "C", "D", 32e-6, 64e-6)
        for s in range(20, 24)
    ]
    road = ProfileRoad.from_arrays(-50.0, 0.1, np.stack([p.elevation_m for p in roads], axis=1))
    print("| speed | max change keeping every 2nd / 3rd / 6th step | front axle at the max | min static/M0 |")
    print("|---|---|---|---|")
    for v in (60.0, 75.0, 90.0, 120.0):
        crossing = Crossing(v, start_x_m=-50.0, dt_max_s=0.1 / (6 * v / 3.6))
        r = simulate_crossing(truck, bridge, crossing, road, np.array([5e3, 10e3, 45e3]), detail=False)
        m = r.midspan_moment_nm / r.m0_nm
        n0 = r.grid.n_entry + 1
        full = m.max(axis=1)
        changes = [float(np.abs(full - m[:, n0::k].max(axis=1)).max()) for k in (2, 3, 6)]
        x = r.grid.front_x_m[m.argmax(axis=1)]
        static = (
            static_midspan_moment_nm(10.0, truck.static_contact_force_n, truck.contact_offset_m, x) / r.m0_nm
        )
        print(
            f"| {v:.0f} km/h | {' / '.join(f'{c:.1e}' for c in changes)} | {x.min():.1f}-{x.max():.1f} m | "
            f"{static.min():.2f} |",
            flush=True,
        )


def rough_cases() -> list[tuple]:
    """The 60 very rough cases: 40 class-D roads at 60-75 km/h, 20 class-B roads with a 5 cm deep,
    0.5 m long pothole 3-5 m along the deck at 60-79 km/h."""
    cases = [
        (synthesize_profile(60.0, roughness="D", seed=100 + k, x0_m=-50.0), 60.0 + 0.37 * k)
        for k in range(40)
    ]
    cases += [
        (
            with_pothole(
                synthesize_profile(60.0, roughness="B", seed=300 + k, x0_m=-50.0), 3.0 + 0.1 * k, 0.5, 0.05
            ),
            60.0 + k,
        )
        for k in range(20)
    ]
    return cases


def two_stage(path: Path) -> None:
    rs = decode_set(path.read_bytes())
    _, L = dae._curve_dampings(rs)
    cases = rough_cases()
    default = dae.COARSE_MARGIN
    for margin in (default, 0.0):
        dae.COARSE_MARGIN = margin
        worst, fine, times = 0.0, [], []
        for profile, v in cases:
            s = dae.ramp_scale_factors(rs, profile)
            part, rows = dae.peak_rows(rs, s, v)
            every = dae.histories_at_speed(rs, s, v)
            worst = max(worst, float(np.abs((L @ part).max(axis=1) - (L @ every).max(axis=1)).max()))
            fine.append(len(rows) - rs.layout.n_coarse)
            t = time.perf_counter()
            dae.dae_curve(rs, profile, v)
            times.append(time.perf_counter() - t)
        print(
            f"margin {margin:g}: largest miss of a curve maximum {worst:.1e}; fine rows read median "
            f"{statistics.median(fine):.0f}, max {max(fine)} (of {rs.layout.n_rows - rs.layout.n_coarse}); "
            f"query median {statistics.median(times) * 1e3:.2f} ms"
        )
    dae.COARSE_MARGIN = default


def histories_against_full(path: Path) -> None:
    """The stored-profile query (`dae_curve` with the profile's histories, every row, the rows
    bound by `_rows_that_count`) against the full evaluation (every row at 81 dampings, then the
    blocks' query's own optimum), on the 60 very rough cases above and the 54 of
    benchmarks/dae_accuracy.py at random speeds between nodes."""
    from dae_accuracy import profiles

    rs = decode_set(path.read_bytes())
    _, L = dae._curve_dampings(rs)
    rng = np.random.default_rng(11)
    cases = rough_cases()
    cases += [(p, float(rng.uniform(60.5, 119.5))) for _, p in profiles(54)]
    worst_curve, worst_dae, worst_c, kept, times = 0.0, 0.0, 0.0, [], []
    for profile, v in cases:
        s = dae.ramp_scale_factors(rs, profile)
        every = dae.histories_at_speed(rs, s, v)
        hist = dict(enumerate(dae.node_histories(rs, s, np.arange(rs.grid.n_speeds))))
        t = time.perf_counter()
        got = dae.dae_curve(rs, profile, v, histories=hist)
        times.append(time.perf_counter() - t)
        blocks = dae.dae_curve(rs, profile, v)
        worst_curve = max(worst_curve, float(np.abs(got.dae - (L @ every).max(axis=1)).max()))
        worst_dae = max(worst_dae, abs(got.dae_optimal - blocks.dae_optimal))
        worst_c = max(worst_c, abs(got.optimal_damping_kns_m - blocks.optimal_damping_kns_m))
        inside, outside = dae._rows_that_count(rs, every[None], rs.layout.in_window)
        kept.append(len(inside) + len(outside))
    print(
        f"stored-profile query (histories) on {len(cases)} cases: largest difference from the full "
        f"evaluation's curve {worst_curve:.1e}; from the blocks' query: DAE {worst_dae:.1e}, c_hat "
        f"{worst_c:.1e} kNs/m; rows kept by the bound median {statistics.median(kept):.0f}, max {max(kept)} "
        f"(of {rs.layout.n_rows}); query median {statistics.median(times) * 1e3:.2f} ms"
    )


if __name__ == "__main__":
    sampling()
    two_stage(Path(sys.argv[1]) if len(sys.argv) > 1 else CACHE)
    histories_against_full(Path(sys.argv[1]) if len(sys.argv) > 1 else CACHE)
