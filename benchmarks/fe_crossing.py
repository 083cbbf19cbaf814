"""The crossing on any modal beam: `.venv/bin/python benchmarks/fe_crossing.py --against /tmp/old`.

``/tmp/old`` is a work tree of the revision before it (``git worktree add /tmp/old c41db08``, with
``.venv`` linked in); its code runs in child processes under this checkout's Python
(``PYTHONPATH=/tmp/old``), this checkout's in others, taking turns, so both see the same machine.

Printed: the paper's bridge and truck (10 m, 6 modes; class B road, 50 m approach, 72 km/h, one
damping), one crossing's median time, old against new; then a 15 + 20 + 15 m three-span bridge
(EI 4.8654e10 N m^2, 18358 kg/m, 6 modes) with its 5 default effects: the modal build (mesh, modes,
influence lines and mode-acceleration weights, the caches cleared each time) and one crossing of the
same truck and road, with the effects' extremes between steps (its default) and at the steps.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import median_time

# isort: split

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

# run in each checkout: times one crossing of the paper's case `repeats` times after a warm-up
SIDE = r"""
import json, sys, time
from app.blas import one_blas_thread
one_blas_thread()
from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle
from app.physics.synthesis import synthesize_profile
truck = build_vehicle("harris2007-5axle")
p = synthesize_profile(60.0, roughness="B", seed=1, x0_m=-50.0)
road = ProfileRoad.from_arrays(p.x0_m, p.dx_m, p.elevation_m)
crossing = Crossing(72.0, start_x_m=-50.0)
run = lambda: simulate_crossing(truck, Bridge(), crossing, road, 10e3)
daf = float(run().daf[0, 0])
times = []
for _ in range(int(sys.argv[1])):
    t0 = time.perf_counter(); run(); times.append(time.perf_counter() - t0)
print(json.dumps({"times": times, "daf": daf}))
"""


def side(checkout: Path | None, repeats: int) -> dict:
    env = dict(os.environ)
    if checkout is not None:
        env["PYTHONPATH"] = str(checkout)
    done = subprocess.run(
        [sys.executable, "-c", SIDE, str(repeats)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd="/",  # not this checkout: its app/ must not shadow the other's
    )
    return json.loads(done.stdout)


def three_spans(repeats: int) -> None:
    from app.physics import fe_beam, influence
    from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
    from app.physics.effects import load_effects
    from app.physics.presets import build_vehicle
    from app.physics.structure import Structure
    from app.physics.synthesis import synthesize_profile

    structure = Structure.build(
        spans_m=[15.0, 20.0, 15.0],
        supports=["pin"] * 4,
        flexural_rigidity_n_m2=4.8654e10,
        mass_per_length_kg_m=18358.0,
    )

    def build():
        for cached in (fe_beam.fe_model, fe_beam.static_model, fe_beam.modal_beam):
            cached.cache_clear()
        for cached in (influence.influence_model, influence.modal_coefficients):
            cached.cache_clear()
        beam = fe_beam.modal_beam(structure)
        return beam, load_effects(beam)

    build_s = median_time(build, repeats)
    beam, effects = build()
    truck = build_vehicle("harris2007-5axle")
    p = synthesize_profile(100.0, roughness="B", seed=1, x0_m=-50.0)
    road = ProfileRoad.from_arrays(p.x0_m, p.dx_m, p.elevation_m)
    print(
        f"three spans 15 + 20 + 15 m: {sum(structure.elements_per_span)} elements, "
        f"{len(effects.effects)} effects; modal build {1e3 * build_s:.1f} ms (median of {repeats})"
    )
    for dampings in ([10e3], [5e3 * k for k in range(1, 10)]):
        # the two kinds of extreme take turns, so both see the same load on the machine
        times: dict[str, list[float]] = {"between-steps": [], "at-steps": []}
        results = {}
        for k in range(repeats + 1):
            for peaks, spent in times.items():
                crossing = Crossing(72.0, start_x_m=-50.0, effect_peaks=peaks)
                t0 = time.perf_counter()
                results[peaks] = simulate_crossing(truck, beam, crossing, road, dampings, effects=effects)
                if k:  # the first is a warm-up
                    spent.append(time.perf_counter() - t0)
        for peaks, spent in times.items():
            res = results[peaks]
            g = int(res.governing_effect[0, 0])
            print(
                f"  one crossing, extremes {peaks:13s}, {len(dampings)} damping(s): "
                f"{1e3 * statistics.median(spent):6.1f} ms; governing DAF {res.governing_daf[0, 0]:.6f} "
                f"(effect {g}: the {res.effects[g].kind} at {res.effects[g].x_m:g} m)"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", type=Path, required=True, help="a work tree of the old revision")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    here = Path(__file__).resolve().parent.parent
    old_t, new_t = [], []
    for _ in range(args.rounds):
        old, new = side(args.against, args.repeats), side(here, args.repeats)
        old_t.append(statistics.median(old["times"]))
        new_t.append(statistics.median(new["times"]))
    assert old["daf"] == new["daf"], (old["daf"], new["daf"])
    print(f"paper bridge (10 m, 6 modes), one crossing at 72 km/h, median of {args.repeats}, per round:")
    print("  old " + " ".join(f"{1e3 * t:6.1f}" for t in old_t) + " ms")
    print("  new " + " ".join(f"{1e3 * t:6.1f}" for t in new_t) + " ms")
    ratio = statistics.median(new_t) / statistics.median(old_t)
    fastest = min(new_t) / min(old_t)
    print(
        f"  new / old: {ratio:.3f} (medians over rounds), {fastest:.3f} (fastest rounds); "
        f"the same DAF to the bit ({new['daf']!r})"
    )
    three_spans(args.repeats)


if __name__ == "__main__":
    main()
