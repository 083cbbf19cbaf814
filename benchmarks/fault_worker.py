"""Fault 1 of benchmarks/faults.py: `kill -9` of the precompute worker mid-job.

The default precompute (paper bridge and truck, `ResponseGrid()`: 61 speed blocks) on a fresh SQLite
database, run by `python -m app.cli worker` in its own process group (2 Dask worker processes, 3 s
job lease, 0.2 s poll).  The whole group gets `kill -9` after about 10, 25 and 45 blocks are stored,
and a new worker is started each time.  Measures the blocks stored at each kill, what the next
worker computed (only the missing blocks?), attempts, total time, and whether every stored block is
byte-identical to the uninterrupted set in the cache (re-encoded as the worker encodes; checked
first on one block computed here, else the reference is computed here).
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _faults_common import TRUCK, Outcome, kill_group, spawn, stop_group

# isort: split

import hashlib
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from _common import CACHE
from sqlalchemy import select

from app.local import SEED_BRIDGE
from app.physics.response_codec import decode_set, encode_block
from app.physics.responses import ResponseGrid
from app.service.catalog import create_bridge, ensure_presets
from app.service.precompute import block_tasks, request_precompute
from app.store.db import session_scope
from app.store.migrate import upgrade
from app.store.tables import Job, ResponseBlockRecord, ResponseSetRecord
from workers.tasks import compute_block_bytes

KILL_AT_BLOCKS = (10, 25, 45)


def stored_blocks(url: str, set_id: str) -> dict[int, tuple[str, str]]:
    """speed index -> (row id, sha256) of the set's stored blocks."""
    with session_scope(url) as session:
        rows = session.execute(
            select(ResponseBlockRecord.speed_index, ResponseBlockRecord.id, ResponseBlockRecord.sha256).where(
                ResponseBlockRecord.set_id == set_id
            )
        )
        return {i: (row_id, sha) for i, row_id, sha in rows}


def start_worker(url: str, log_path: Path) -> subprocess.Popen:
    env = {
        **os.environ,
        "BFD_DATABASE_URL": url,
        "BFD_DASK_WORKERS": "2",
        "BFD_JOB_LEASE_S": "3",
        "BFD_WORKER_POLL_S": "0.2",
    }
    return spawn([sys.executable, "-m", "app.cli", "worker"], env, log_path)


def run(tmp: Path) -> Outcome:
    """Run the fault with its databases and logs in ``tmp``; the summary row."""
    out = Outcome("`kill -9` of the precompute worker mid-job")
    print("\n## 1. kill -9 of the precompute worker mid-job (default grid, 2 Dask processes)", flush=True)
    grid = ResponseGrid()
    n = grid.n_speeds
    url = f"sqlite:///{tmp / 'worker.sqlite3'}"
    upgrade(url)
    with session_scope(url) as session:
        ensure_presets(session=session)
        bridge = create_bridge(session=session, data=SEED_BRIDGE)
        job = request_precompute(session=session, bridge_id=bridge.id, vehicle_id=TRUCK, grid=grid)
        job_id, set_id = job.id, job.set_id
        tasks = block_tasks(session=session, job=job)

    # the reference: the uninterrupted set in the cache, encoded as the worker encodes a block; first
    # check on one block, computed here exactly as a Dask task computes it, that this gives its bytes
    reference = decode_set(CACHE.read_bytes())
    expected = [encode_block(b) for b in reference.blocks if b is not None] if reference.grid == grid else []
    del reference
    probe = tasks[-1]
    t = time.perf_counter()
    round_trip = len(expected) == n and compute_block_bytes(probe) == expected[probe.speed_index]
    print(
        f"reference: {CACHE.name}; encode_block(decoded block {probe.speed_index}) == the bytes a worker "
        f"computes and stores: {'yes' if round_trip else 'NO'} ({time.perf_counter() - t:.1f} s)",
        flush=True,
    )
    if not round_trip:
        print("  the cache is not what this build computes: computing the reference here, uninterrupted")
        expected = [compute_block_bytes(task) for task in tasks]

    first_seen: dict[int, float] = {}  # speed index -> when this script first saw it stored

    def poll() -> dict[int, tuple[str, str]]:
        blocks = stored_blocks(url, set_id)
        now = time.monotonic()
        for i in blocks:
            first_seen.setdefault(i, now)
        return blocks

    def job_row() -> tuple[str, int]:
        with session_scope(url) as session:
            row = session.get(Job, job_id)
            assert row is not None
            return row.state, row.attempts

    kills: list[dict] = []
    logs = [tmp / "worker-0.log"]
    t_start = time.monotonic()
    process = start_worker(url, logs[0])
    state = "running"
    try:
        for threshold in KILL_AT_BLOCKS:
            deadline = time.monotonic() + 900
            while len(poll()) < threshold:
                state = job_row()[0]
                if process.poll() is not None or state in ("done", "failed") or time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            if len(first_seen) < threshold:
                out.must(False, f"no kill at {threshold} blocks: worker exit {process.poll()}, job {state}")
                break
            t_kill = time.monotonic()
            killed = kill_group(process.pid)
            process.wait(timeout=10)
            out.must(killed, f"process group {process.pid} still alive after kill -9")
            before = poll()
            missing = sorted(set(range(n)) - set(before))
            kills.append({"t": t_kill, "before": before, "missing": missing})
            print(
                f"kill -9 #{len(kills)} at {t_kill - t_start:.1f} s: {len(before)} of {n} blocks stored; "
                f"lowest missing (most likely in flight: Dask runs the tasks in submission order, "
                f"2 at a time) {missing[:2]}",
                flush=True,
            )
            logs.append(tmp / f"worker-{len(kills)}.log")
            process = start_worker(url, logs[-1])
        deadline = time.monotonic() + 900
        while (state := job_row()[0]) not in ("done", "failed"):
            poll()
            if process.poll() is not None or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        t_done = time.monotonic()
    finally:
        stop_group(process)
    state, attempts = job_row()
    final = poll()
    print(f"job {state} after {t_done - t_start:.1f} s (kills and restarts included), attempts {attempts}")
    out.must(state == "done", f"job ended {state!r}; log: {logs[-1]}")
    out.must(attempts == 1 + len(kills), f"attempts {attempts}, expected {1 + len(kills)}")

    # what each restarted worker did: its log names the blocks it had to compute and those it stored
    recomputed_stored = 0
    for k, kill in enumerate(kills):
        text = logs[k + 1].read_text(errors="replace")
        to_compute = [int(m) for m in re.findall(r"(\d+) blocks to compute", text)]
        stored_by = {int(m) for m in re.findall(r"block (\d+) stored", text)}
        again = stored_by & set(kill["before"])
        recomputed_stored += len(again)
        later = set().union(
            *({int(m) for m in re.findall(r"block (\d+) stored", p.read_text())} for p in logs[k + 1 :])
        )
        in_flight = kill["missing"][:2]
        new = [first_seen[i] for i in first_seen if first_seen[i] > kill["t"]]
        lost_s = (min(new) - kill["t"]) if new else float("nan")
        print(
            f"restart #{k + 1}: computed {to_compute[0] if to_compute else '?'} blocks "
            f"({len(kill['missing'])} were missing), stored {len(stored_by)} before "
            f"{'its own kill' if k + 1 < len(kills) else 'the end'}; blocks stored before the kill "
            f"recomputed: {sorted(again) or 'none'}; the likely in-flight {in_flight} recomputed: "
            f"{'yes' if set(in_flight) <= later else 'NO'}; kill to next block stored {lost_s:.1f} s",
            flush=True,
        )
        out.must(to_compute == [len(kill["missing"])], f"restart #{k + 1} computed {to_compute} blocks")
        out.must(not again, f"restart #{k + 1} recomputed stored blocks {sorted(again)}")
        changed = [i for i, row in kill["before"].items() if final.get(i) != row]
        out.must(not changed, f"blocks stored before kill #{k + 1} were rewritten: {changed}")

    with session_scope(url) as session:
        rows = dict(
            session.execute(
                select(ResponseBlockRecord.speed_index, ResponseBlockRecord.data).where(
                    ResponseBlockRecord.set_id == set_id
                )
            ).all()
        )
        record = session.get(ResponseSetRecord, set_id)
        complete = bool(record and record.complete)
    different = [i for i in range(n) if rows.get(i) != expected[i]]
    bad_sha = [i for i, data in rows.items() if hashlib.sha256(data).hexdigest() != final[i][1]]
    identical = not different and not bad_sha and len(rows) == n
    print(
        f"stored {len(rows)} of {n} blocks, set complete: {complete}; byte-identical to the uninterrupted "
        f"set: {'yes' if identical else 'NO'}"
        + (f" (differ: {different}, bad sha256: {bad_sha})" * (not identical)),
        flush=True,
    )
    out.must(
        identical and complete,
        f"blocks not byte-identical {different} / bad sha {bad_sha} / complete {complete}",
    )

    at = ", ".join(str(len(k["before"])) for k in kills)
    out.injected = f"{len(kills)} x kill -9 of the process group (at {at} blocks stored)"
    out.survived = f"{len(kills) if state == 'done' else 0}/{len(kills)}: job done, attempts {attempts}"
    out.requests = f"{n} blocks, {t_done - t_start:.0f} s"
    out.errors = "none" if not out.violations else "; ".join(out.violations)
    out.data_lost = (
        f"none: {len(rows)}/{n} blocks byte-identical, {recomputed_stored} stored blocks redone"
        if identical
        else f"{len(different)} blocks differ"
    )
    return out
