"""Parameter studies in one process: `.venv/bin/python benchmarks/simulate_batch.py [--cases N]`.

The paper's bridge (app.physics.beam.Bridge()'s defaults) and truck on the class-B road of
examples/paper-crossing.json (50 m approach), one drive-axle damping a case; N cases (default 100)
at speeds spread over 60-120 km/h and dampings cycling through 5-45 kNs/m.  Prints:

- one crossing in process: median of 5 ``app.cli.simulate()`` calls on the example's case at
  72 km/h, 10 kNs/m (file read, validation, simulation), after a warm-up; and, for comparison, the
  sum of the N cases' own in-process times (cost ~ 1/speed, so it differs from N x the 72 km/h one);
- building the bridge and vehicle of one line, what caching them between lines could save;
- N separate ``bfd simulate case.json`` processes, wall total (if 20 of them project past 3 min,
  only 20 are run and the total is scaled, saying so);
- one ``bfd simulate cases.jsonl`` of the same N cases, wall;

and whether the batch meets the goal: batch wall <= N x one crossing + 1 s.  Every process's
result is checked against the batch's line for the same case.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import median_time

# isort: split

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.cli import simulate
from app.formats.inputs import SimulateIn, vehicle_from_json
from app.physics.beam import Bridge

ROOT = Path(__file__).resolve().parents[1]
BFD = str(Path(sys.executable).with_name("bfd"))
SEPARATE_BUDGET_S = 180.0
PROBE = 20


def paper_case() -> dict:
    example = json.loads((ROOT / "examples" / "paper-crossing.json").read_text())
    bridge = {k: v for k, v in dataclasses.asdict(Bridge()).items() if v is not None}
    return {
        "bridge": {"name": "paper"} | bridge,
        "vehicle": "harris2007-5axle",
        "speed_kmh": 72.0,
        "damping_kns_m": [10.0],
        "profile": example["profile"],
    }


def study(n: int) -> list[dict]:
    base = paper_case()
    dampings = [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0]
    return [
        base | {"speed_kmh": round(float(v), 3), "damping_kns_m": [dampings[i % len(dampings)]]}
        for i, v in enumerate(np.linspace(60.0, 120.0, n))
    ]


def run_bfd(path: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run([BFD, "simulate", str(path)], capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"bfd simulate {path} failed ({done.returncode}): {done.stderr}")
    return wall, done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=100)
    n = parser.parse_args().cases
    load_before = os.getloadavg()
    print(
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, load average {load_before[0]:.2f} at the start"
    )
    cases = study(n)
    with tempfile.TemporaryDirectory(prefix="bfd-batch-") as tmp:
        folder = Path(tmp)
        one = folder / "paper.json"
        one.write_text(json.dumps(paper_case()))
        crossing_s = median_time(lambda: simulate(str(one)), 5)
        print(f"one crossing in process (72 km/h, 1 damping, median of 5): {crossing_s * 1e3:.1f} ms")

        paths = []
        for i, case in enumerate(cases):
            paths.append(folder / f"case{i:03d}.json")
            paths[-1].write_text(json.dumps(case))
        in_process = []
        for path in paths:
            t0 = time.perf_counter()
            simulate(str(path))
            in_process.append(time.perf_counter() - t0)
        print(
            f"the {n} cases in process, one after another: {sum(in_process):.2f} s "
            f"({min(in_process) * 1e3:.0f}-{max(in_process) * 1e3:.0f} ms each)"
        )

        request = SimulateIn.model_validate(cases[0])
        build_s = median_time(lambda: (vehicle_from_json(request.vehicle), request.bridge.to_physics()), 200)
        print(f"building one line's bridge and vehicle: {build_s * 1e3:.3f} ms (what a cache could save)")

        lines = folder / "cases.jsonl"
        lines.write_text("".join(json.dumps(c) + "\n" for c in cases))
        batch_s, batch_out = run_bfd(lines)
        batch = [json.loads(line) for line in batch_out.splitlines()]
        if len(batch) != n or any("results" not in r for r in batch):
            sys.exit("the batch did not answer a result for every case")

        walls = []
        for i, path in enumerate(paths):
            wall, out = run_bfd(path)
            walls.append(wall)
            if json.loads(out) != batch[i]:
                sys.exit(f"case {i}: the separate process and the batch line differ")
            if len(walls) == PROBE and sum(walls) * n / PROBE > SEPARATE_BUDGET_S:
                break
        separate_s = sum(walls) * n / len(walls)
        scaled = f" (measured {len(walls)}, scaled to {n})" if len(walls) < n else ""
        print(
            f"{n} separate `bfd simulate case.json` processes: {separate_s:.1f} s wall{scaled}, "
            f"{statistics.median(walls):.2f} s median each"
        )
        print(f"one `bfd simulate cases.jsonl` of the same {n}: {batch_s:.2f} s wall")
    goal_s = n * crossing_s + 1.0
    verdict = "meets" if batch_s <= goal_s else "misses"
    print(
        f"goal: batch <= {n} x one crossing + 1 s = {goal_s:.2f} s: {verdict} it; "
        f"batch - in-process sum = {batch_s - sum(in_process):.2f} s; "
        f"{separate_s / batch_s:.1f}x faster than separate processes"
    )
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
