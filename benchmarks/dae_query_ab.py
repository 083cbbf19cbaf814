"""A sent profile's in-process query, this checkout against another, in one run:
`.venv/bin/python benchmarks/dae_query_ab.py --against /tmp/old [SET]`.

``/tmp/old`` is a work tree of the other revision (``git worktree add /tmp/old 0166933``); its code
runs in a child process under this checkout's Python (``PYTHONPATH=/tmp/old``), this checkout's in
two more, and they take turns on the same machine (``--other-mapped``: the other revision's side maps
block files too, for a revision that has the block store).  The set (default
benchmarks/.cache/default-set.bfdrs, written by dae_engine.py) is stored with the int16 codec, the
product's, and each side holds it as its own code's service did, in a process that holds nothing
else: the other revision decoded whole (`decode_set`), this one as the block store maps it
(`SplitBlock`: block files on /dev/shm, the rows as stored), and, for comparison, decoded whole.
(Until 2026-12-22 the mapped side ran in the parent, beside the set decoded whole for the answers
and the block files: 0.36-0.39x where its own process gave 0.33x in the same hour.)

Each round: `dae_curve` on 300 profiles (ISO A-D, 60 m) at random speeds between speed nodes, then
at speed nodes; every query gets a new profile object, so the ramp scale factors are computed in
every query, as a sent profile's are.  Printed: each round's median, the median over rounds and
the ratio.  Then the answers of both revisions on those queries, the 60 very rough cases of
dae_rows.py and the 54 of dae_accuracy.py: the largest differences of the curve, DAE(c_hat) and
c_hat, and where c_hat differs, how much the DAE at the two dampings differs (this checkout's
curve): a flat curve's minimiser moves with float32 rounding.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import CACHE

# isort: split

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# run in the other checkout (and in this one's decoded-whole series): "go a b" times the cases
# a:b of both kinds and prints their times, "answers" prints the answers; the cases are rebuilt
# from the same seeds on both sides
SIDE = r"""
import json, sys, time, statistics
sys.path.insert(0, sys.argv[2])  # this checkout's benchmarks folder: the cases
import numpy as np
from pathlib import Path
from app.physics.response_codec import decode_set, encode_set
from app.physics.dae import dae_curve
from dae_query_ab import timed_cases, answer_cases, fresh, run_batch, mapped_set
rs = decode_set(encode_set(decode_set(Path(sys.argv[1]).read_bytes()), "int16"))
if sys.argv[3] == "mapped":
    rs = mapped_set(rs, Path(sys.argv[4]))
timed = timed_cases(rs.grid)
for p, v in timed[0][:10]:  # warm-up (and the compiled loops' first calls)
    dae_curve(rs, fresh(p), v)
for line in sys.stdin:
    if line.strip() == "answers":
        out = []
        for p, v in answer_cases(rs.grid):
            r = dae_curve(rs, p, v)
            out.append([list(map(float, r.dae)), r.optimal_damping_kns_m, r.dae_optimal, r.dae_passive])
        print(json.dumps(out), flush=True)
        continue
    a, b = (int(x) for x in line.split()[1:])
    print(json.dumps(run_batch(dae_curve, rs, timed, a, b)), flush=True)
"""


def timed_cases(grid) -> list[list[tuple]]:
    """(between nodes, at nodes): 300 (profile, speed) each, as dae_engine.py's."""
    from app.physics.synthesis import synthesize_profile

    rng = np.random.default_rng(7)
    profiles = [
        synthesize_profile(60.0, roughness="ABCD"[k % 4], seed=9000 + k, x0_m=-grid.approach_m)
        for k in range(300)
    ]
    nodes = grid.speed_nodes_kmh()
    between = rng.uniform(grid.speed_min_kmh, grid.speed_max_kmh, len(profiles))
    at = nodes[rng.integers(len(nodes), size=len(profiles))]
    return [
        list(zip(profiles, map(float, between), strict=True)),
        list(zip(profiles, map(float, at), strict=True)),
    ]


def answer_cases(grid) -> list[tuple]:
    from dae_accuracy import profiles
    from dae_rows import rough_cases

    rng = np.random.default_rng(11)
    cases = [(p, v) for p, v in timed_cases(grid)[0][:100]]
    cases += rough_cases()
    cases += [(p, float(rng.uniform(60.5, 119.5))) for _, p in profiles(54)]
    return cases


def run_batch(dae_curve, rs, timed: list[list[tuple]], a: int, b: int) -> list[list[float]]:
    """The times of the queries ``a:b`` of each kind, each on a new profile object."""
    out = []
    for cases in timed:
        times = []
        for p, v in cases[a:b]:
            q = fresh(p)
            t = time.perf_counter()
            dae_curve(rs, q, v)
            times.append(time.perf_counter() - t)
        out.append(times)
    return out


def fresh(profile):
    """A new profile object with the same samples: no per-profile cache can answer for it."""
    from app.physics.profile import RoadProfile

    return RoadProfile(profile.x0_m, profile.dx_m, profile.elevation_m)


def mapped_set(whole, folder: Path):
    """``whole`` (a set decoded whole) with its blocks as the block store holds them: block files
    of the int16 codec in ``folder``, mapped."""
    from app.physics.response_codec import decode_split_block, encode_block
    from app.store.blockstore import map_block_file, write_block_file

    blocks = []
    for b in whole.blocks:
        path = folder / f"{b.speed_index}.blk"
        _, file_sha256 = write_block_file(
            path, "ab", "cd", decode_split_block(encode_block(b, "int16"), whole.layout.n_coarse)
        )
        blocks.append(map_block_file(path, "ab", b.speed_index, "cd", file_sha256)[0])
    return type(whole)(
        *(whole.grid, whole.layout, whole.m0_nm, whole.vehicle_name, whole.model_fingerprint), tuple(blocks)
    )


def _side(
    checkout: Path, set_path: Path, mode: str = "whole", folder: Path | None = None
) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    return subprocess.Popen(
        [sys.executable, "-c", SIDE, str(set_path), str(Path(__file__).parent), mode, str(folder)],
        cwd=checkout,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )


def _ask(side: subprocess.Popen, what: str):
    assert side.stdin is not None and side.stdout is not None
    side.stdin.write(what + "\n")
    side.stdin.flush()
    return json.loads(side.stdout.readline())


BATCH = 25


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("set", nargs="?", type=Path, default=CACHE)
    parser.add_argument("--against", type=Path, required=True, help="the other revision's work tree")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument(
        "--other-mapped",
        action="store_true",
        help="the other revision maps block files too (a revision with the block store)",
    )
    args = parser.parse_args()
    from app.physics.dae import dae_curve
    from app.physics.response_codec import decode_set, encode_set

    here = Path(__file__).resolve().parent.parent
    whole = decode_set(encode_set(decode_set(args.set.read_bytes()), "int16"))
    # as the service reads them: block files of the block store, mapped (in memory when it can)
    folder = Path(tempfile.mkdtemp(dir="/dev/shm" if Path("/dev/shm").is_dir() else None))
    other_folder = folder / "other"  # its own files: the other revision's file format
    other_folder.mkdir()
    timed = timed_cases(whole.grid)
    # each side in a process of its own, holding only its set, so that none has the others' memory
    sides = {
        "other": _side(args.against, args.set, *(("mapped", other_folder) if args.other_mapped else ())),
        "this, decoded whole": _side(here, args.set),
        "this, as the block store maps it": _side(here, args.set, "mapped", folder),
    }
    names = list(sides)
    # the machine's speed drifts by tens of percent within seconds: the sides take turns every
    # BATCH queries, so that each meets the same drift; each round is all 300 cases of each kind
    times: dict[str, list[list[list[float]]]] = {name: [] for name in names}  # [round][kind][query]
    for _ in range(args.rounds):
        for name in names:
            times[name].append([[], []])
        for a in range(0, len(timed[0]), BATCH):
            for name in names:
                got = _ask(sides[name], f"go {a} {a + BATCH}")
                for k in range(2):
                    times[name][-1][k].extend(got[k])
    print(
        f"sent-profile query, {args.rounds} rounds of 300 queries of each kind, the three taking turns "
        f"every {BATCH} queries; median per round (ms):"
    )
    label = {"other": f"{args.against}{', as its block store maps it' if args.other_mapped else ''}"}
    for name in names:
        for k, where in enumerate(("between speed nodes", "at a speed node")):
            values = [statistics.median(r[k]) * 1e3 for r in times[name]]
            every = statistics.median([t for r in times[name] for t in r[k]]) * 1e3
            rounds_ms = ", ".join(f"{x:.3f}" for x in values)
            print(f"  {label.get(name, name)}, {where}: {rounds_ms}; median of all {every:.3f}")
    for k, where in enumerate(("between speed nodes", "at a speed node")):
        parts = []
        base = [statistics.median(r[k]) for r in times["other"]]
        for name in names[1:]:
            ratios = [statistics.median(r[k]) / b for r, b in zip(times[name], base, strict=True)]
            parts.append(
                f"{name} {statistics.median(ratios):.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f})"
            )
        print(f"  ratio {where}, per round: {'; '.join(parts)}")

    theirs = _ask(sides["other"], "answers")
    mapped = mapped_set(whole, folder)
    for side in sides.values():
        assert side.stdin is not None
        side.stdin.close()
        side.wait()
    d_curve = d_dae = d_c = d_flat = 0.0
    moved = 0
    cases = answer_cases(whole.grid)
    for (p, v), (curve, c_hat, dae_hat, passive) in zip(cases, theirs, strict=True):
        r = dae_curve(mapped, p, v)
        d_curve = max(d_curve, float(np.abs(r.dae - np.asarray(curve)).max()), abs(r.dae_passive - passive))
        d_dae = max(d_dae, abs(r.dae_optimal - dae_hat))
        if abs(r.optimal_damping_kns_m - c_hat) > 1e-12:
            moved += 1
            d_c = max(d_c, abs(r.optimal_damping_kns_m - c_hat))
            from app.physics.dae import dae_at_dampings

            at = dae_at_dampings(mapped, p, v, [c_hat, r.optimal_damping_kns_m])
            d_flat = max(d_flat, float(abs(at[0] - at[1])))
    shutil.rmtree(folder, ignore_errors=True)
    print(
        f"answers on {len(cases)} cases against {args.against}: curve and passive DAE within {d_curve:.1e}, "
        f"DAE(c_hat) within {d_dae:.1e}; c_hat the same in {len(cases) - moved}, moved in {moved} "
        f"(at most {d_c:.3f} kNs/m; the DAE at the two within {d_flat:.1e})"
    )


if __name__ == "__main__":
    main()
