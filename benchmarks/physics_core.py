"""Physics-core benchmark: run with `make bench` or `.venv/bin/python benchmarks/physics_core.py`.

Prints wall time (median of repeats, after one warm-up) and peak traced memory (tracemalloc, which
sees numpy's buffers) for: one full crossing, the batched responses to 600 unit ramps for one and
for nine damping values, and how the cost grows with approach length, ramp count and mode count.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import os
import platform
import statistics
import time
import tracemalloc

import numpy as np

from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle
from app.physics.ramps import unit_ramp_responses
from app.physics.synthesis import synthesize_profile

TRUCK = build_vehicle("harris2007-5axle")
NINE = np.linspace(5e3, 45e3, 9)


def measure(fn, repeats):
    fn()  # warm-up: imports, caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return statistics.median(times), peak / 2**20


def crossing_on_profile(approach_m=50.0, modes=6, speed=72.0):
    profile = synthesize_profile(approach_m + 10.0, roughness="B", seed=1, x0_m=-approach_m)
    road = ProfileRoad.from_arrays(profile.x0_m, profile.dx_m, profile.elevation_m)
    bridge = Bridge(n_modes=modes)
    crossing = Crossing(speed, start_x_m=-approach_m)
    return lambda: simulate_crossing(TRUCK, bridge, crossing, road, 10e3)


def ramps(n_ramps=600, dampings=10e3, approach_m=50.0, modes=6, speed=72.0):
    bridge = Bridge(n_modes=modes)
    crossing = Crossing(speed, start_x_m=-approach_m)
    return lambda: unit_ramp_responses(TRUCK, bridge, crossing, n_ramps, dampings)


def row(label, fn, repeats, goal=""):
    seconds, mib = measure(fn, repeats)
    print(f"| {label:<58} | {seconds * 1e3:9.1f} | {mib:8.1f} | {goal:<8} |")
    return seconds


def main():
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"numpy {np.__version__}, BLAS threads {os.environ['OPENBLAS_NUM_THREADS']}"
    )
    print("time step 1 ms (default), 6 modes, 72 km/h, 50 m approach unless stated\n")
    print(f"| {'case':<58} | {'ms':>9} | {'peak MiB':>8} | {'goal':<8} |")
    print(f"|{'-' * 60}|{'-' * 11}|{'-' * 10}|{'-' * 10}|")
    row("one full crossing, 1 damping, class-B profile", crossing_on_profile(), 15, "<= 50 ms")
    row("600 unit ramps, 1 damping", ramps(), 3, "<= 1 s")
    row("600 unit ramps, 9 dampings", ramps(dampings=NINE), 2, "")
    one_by_one = [ramps(dampings=c) for c in NINE]
    row("600 unit ramps, 9 dampings one after another", lambda: [f() for f in one_by_one], 1, "")
    print()
    print("scaling (one full crossing unless stated):")
    print(f"| {'case':<58} | {'ms':>9} | {'peak MiB':>8} | {'':<8} |")
    print(f"|{'-' * 60}|{'-' * 11}|{'-' * 10}|{'-' * 10}|")
    for approach in (0.0, 25.0, 50.0, 100.0, 200.0):
        row(f"approach {approach:g} m", crossing_on_profile(approach_m=approach), 7)
    for n in (150, 300, 600, 1200):
        row(f"{n} unit ramps, 1 damping", ramps(n_ramps=n), 2)
    for modes in (3, 6, 12, 24):
        row(f"{modes} modes", crossing_on_profile(modes=modes), 7)
    for speed in (60.0, 90.0, 120.0):
        row(f"{speed:g} km/h", crossing_on_profile(speed=speed), 7)


if __name__ == "__main__":
    main()
