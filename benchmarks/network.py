"""The road-network benchmark: `.venv/bin/python benchmarks/network.py`.

200 bridges on PostgreSQL, each with its own rows: a bridge, a class-B profile of its own (seeded
by its number) and a complete response set for the paper's truck over the bridge's speed band
(60-90 km/h, 37 nodes); one set is computed by the worker, the others are row-for-row copies of
it made by PostgreSQL (``INSERT ... SELECT``), under each bridge's own set id.  The database,
``bfd_network`` on the server of BFD_TEST_POSTGRES_URL, is kept for the next run (``--rebuild``
makes it again; ``DROP DATABASE bfd_network`` frees its ~22 GB).

Then, each run with `bfd serve --workers 2` started afresh over an empty cache directory:

* network: wrk offering ~200 requests/s, bridges drawn by a Zipf law (s = 1.1), speeds uniform
  over the band: the first 30 s, then 90 s more; p50, p99 and max of each part, errors; then the
  API processes' total PSS (the server and every process under it), the cache directory's size,
  and what the block stores did (GET /v1/block-store of each process);
* cold and hot (``--cache-bytes`` as given): the hot bridge warmed; its p99 alone (wrk, ~100/s for
  20 s); cold queries (one at a time, each to a bridge nothing of which is in memory) alone, then
  the hot bridge's p99 while cold queries run beside it;
* warm in-process query: `dae_curve` on a set read from mapped block files against the same set
  decoded whole, in this process.

``--cache-bytes`` is BFD_CACHE_BYTES for the network run (default 12 GiB: the cache directory is
where the service would put it, in memory (/dev/shm) when it has room, so it must leave memory to
PostgreSQL on a 24 GiB machine; the 200 bridges' block files would be 42 GB);
``--small-cache-bytes`` (default 2 GiB, the service's default) runs the network part again with a
cache smaller still.  ``--only profile``: what one cold block costs, step by step, with the cache
directory in memory and on disk.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import need_wrk, percentile

# isort: split

import argparse
import json
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
from api_load import ADMIN, figures, start_server, wrk
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from app.formats.inputs import BridgeIn, SpeedRange
from app.physics.synthesis import synthesize_profile
from app.service.catalog import add_profile, create_bridge, ensure_presets
from app.service.precompute import DEFAULT_SPEED_RANGE_KMH, precompute_grid, request_precompute
from app.settings import Settings
from app.store.cachedir import default_candidates, trusted_directory
from app.store.db import get_engine, session_scope
from app.store.migrate import upgrade
from app.store.tables import new_id
from tests.support.databases import PG_URL
from workers.runner import run as run_worker

TRUCK = "harris2007-5axle"
BAND_KMH = (60.0, 90.0)
DATABASE = "bfd_network"

LUA = """
local ids = {%(ids)s}
local cdf = {%(cdf)s}
math.randomseed(%(seed)d)
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
wrk.headers["X-API-Key"] = "%(key)s"
%(close)s
delay = function()
  return %(delay_ms)d
end
request = function()
  local u = math.random()
  local lo, hi = 1, #cdf
  while lo < hi do
    local mid = math.floor((lo + hi) / 2)
    if cdf[mid] < u then lo = mid + 1 else hi = mid end
  end
  local v = %(vmin)f + math.random() * %(vspan)f
  local body = string.format('{"vehicle_id":"%(truck)s","speed_kmh":%%.3f}', v)
  return wrk.format(nil, "/v1/bridges/" .. ids[lo] .. "/optimal-damping", nil, body)
end
"""


def database_url() -> str:
    return make_url(PG_URL).set(database=DATABASE).render_as_string(hide_password=False)


def bridge_ids(url: str) -> list[str]:
    with get_engine(url).connect() as connection:
        rows = connection.execute(
            text(
                "SELECT b.id FROM bridges b JOIN response_sets s ON s.bridge_id = b.id AND s.complete "
                "WHERE b.name LIKE 'net-%' ORDER BY b.name"
            )
        )
        return [r[0] for r in rows]


def build(url: str, n_bridges: int, rebuild: bool) -> list[str]:
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        exists = connection.execute(
            text("SELECT 1 FROM pg_database WHERE datname = :n"), {"n": DATABASE}
        ).first()
        if exists and rebuild:
            connection.execute(text(f'DROP DATABASE "{DATABASE}" WITH (FORCE)'))
            exists = None
        if not exists:
            connection.execute(text(f'CREATE DATABASE "{DATABASE}"'))
    admin.dispose()
    upgrade(url)
    ids = bridge_ids(url)
    if len(ids) >= n_bridges:
        return ids[:n_bridges]
    t0 = time.perf_counter()
    band = SpeedRange(min=BAND_KMH[0], max=BAND_KMH[1])
    with session_scope(url) as session:
        ensure_presets(session=session)
        template_bridge = None
        if not ids:
            template_bridge = _bridge(session, 0, band)
            request_precompute(
                session=session,
                bridge_id=template_bridge,
                vehicle_id=TRUCK,
                grid=precompute_grid(speed_kmh=BAND_KMH, damping_kns_m=(5.0, 45.0), approach_m=50.0),
            )
    if template_bridge is not None:
        run_worker(Settings(database_url=url, worker_poll_s=0.05), until_idle=True)
        print(f"template set (60-90 km/h) computed by the worker: {time.perf_counter() - t0:.0f} s")
    ids = bridge_ids(url)
    engine = get_engine(url)
    with engine.connect() as connection:
        template = connection.execute(
            text("SELECT id FROM response_sets WHERE bridge_id = :b AND complete"), {"b": ids[0]}
        ).scalar_one()
    t1 = time.perf_counter()
    for k in range(len(ids), n_bridges):
        with session_scope(url) as session:
            bridge_id = _bridge(session, k, band)
        with engine.begin() as connection:
            set_id = new_id("rs")
            connection.execute(
                text(
                    "INSERT INTO response_sets (id, bridge_id, vehicle_id, grid, header, model_fingerprint, "
                    "n_blocks, complete, created_at, completed_at) SELECT :s, :b, vehicle_id, grid, header, "
                    "model_fingerprint, n_blocks, true, now(), now() FROM response_sets WHERE id = :t"
                ),
                {"s": set_id, "b": bridge_id, "t": template},
            )
            connection.execute(
                text(
                    "INSERT INTO response_blocks (set_id, speed_index, data, sha256, created_at) "
                    "SELECT :s, speed_index, data, sha256, now() FROM response_blocks WHERE set_id = :t"
                ),
                {"s": set_id, "t": template},
            )
        if k % 20 == 0:
            print(f"  bridge {k}: {time.perf_counter() - t1:.0f} s", flush=True)
    print(f"{n_bridges} bridges with their own rows: {time.perf_counter() - t0:.0f} s")
    return bridge_ids(url)[:n_bridges]


def _bridge(session, k: int, band: SpeedRange) -> str:
    bridge = create_bridge(
        session=session,
        data=BridgeIn(
            name=f"net-{k:04d}",
            span_m=10.0,
            first_frequency_hz=10.0,
            mass_per_length_kg_m=17125.0,
            speed_band_kmh=band,
        ),
    )
    add_profile(
        session=session,
        bridge_id=bridge.id,
        profile=synthesize_profile(61.0, roughness="B", seed=1000 + k, x0_m=-50.0),
        source="benchmark",
    )
    return bridge.id


def stored_bytes(url: str, set_id: str | None = None) -> tuple[int, int]:
    """(blocks, bytes) of one stored set, as PostgreSQL holds the block bytes."""
    with get_engine(url).connect() as connection:
        if set_id is None:
            set_id = connection.execute(
                text("SELECT id FROM response_sets WHERE complete LIMIT 1")
            ).scalar_one()
        row = connection.execute(
            text("SELECT count(*), sum(pg_column_size(data)) FROM response_blocks WHERE set_id = :s"),
            {"s": set_id},
        ).one()
        return int(row[0]), int(row[1])


def tree_pss_mib(pid: int) -> float:
    """PSS of ``pid`` and every process under it, MiB (/proc/*/smaps_rollup)."""
    total_kb = 0
    for p in tree_pids(pid):
        try:
            with open(f"/proc/{p}/smaps_rollup") as f:
                total_kb += next(int(line.split()[1]) for line in f if line.startswith("Pss:"))
        except (OSError, StopIteration):
            continue
    return total_kb / 1024


def cpu_seconds(pids: list[int]) -> tuple[float, float]:
    """(user, system) CPU seconds of these processes so far (those gone count 0)."""
    tick, user, system = os.sysconf("SC_CLK_TCK"), 0, 0
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            user, system = user + int(fields[11]), system + int(fields[12])
        except (OSError, IndexError, ValueError):
            continue
    return user / tick, system / tick


def tree_pids(pid: int) -> list[int]:
    """``pid`` and every process under it."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def machine_ticks() -> tuple[int, int]:
    """(busy, all) CPU ticks of the machine so far (/proc/stat; idle and I/O wait are not busy)."""
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    return sum(values) - values[3] - values[4], sum(values)


def store_counts(base: str) -> dict[int, dict]:
    """GET /v1/block-store until each of the two processes has answered (newest answer each)."""
    seen: dict[int, dict] = {}
    for _ in range(200):  # a new connection each time: a kept-alive one stays with one process
        body = httpx.get(f"{base}/v1/block-store", headers={"X-API-Key": ADMIN}, timeout=30).json()
        seen[body["pid"]] = body
        if len(seen) >= 2:
            break
    return seen


def db_blocks(base: str) -> int:
    """Blocks read from the database by the API processes so far."""
    return sum(body["counts"]["db_blocks"] for body in store_counts(base).values())


def lua(path: Path, ids: list[str], seed: int, delay_ms: int, s: float = 1.1, close: bool = True) -> None:
    """wrk's script; ``close``: a new connection per request, as trucks each calling once would
    (kept-alive connections stay with the API process that accepted them: the kernel handed
    most of 16 of them to one of the two processes, which then did most of the work)."""
    weights = [(k + 1) ** -s for k in range(len(ids))]
    total, acc, cdf = sum(weights), 0.0, []
    for w in weights:
        acc += w / total
        cdf.append(acc)
    cdf[-1] = 1.0
    path.write_text(
        LUA
        % {
            "ids": ",".join(f'"{i}"' for i in ids),
            "cdf": ",".join(f"{c:.9f}" for c in cdf),
            "seed": seed,
            "key": ADMIN,
            "delay_ms": delay_ms,
            "vmin": BAND_KMH[0],
            "vspan": BAND_KMH[1] - BAND_KMH[0],
            "truck": TRUCK,
            "close": 'wrk.headers["Connection"] = "close"' if close else "",
        }
    )


def wrk_line(label: str, out: str) -> None:
    f = figures(out)
    latency_max = next(
        (line.split()[3] for line in out.splitlines() if line.strip().startswith("Latency")), "?"
    )
    print(
        f"  {label}: p50 {f['p50']}, p99 {f['p99']}, max {latency_max}, {f['rate']} requests/s "
        f"({f['requests']} requests), non-2xx {f['non2xx']}, socket errors: {f['socket_errors']}",
        flush=True,
    )


def serve(url: str, cache_dir: Path, cache_bytes: int, log: Path) -> tuple[subprocess.Popen, str]:
    os.environ.update(
        {
            "BFD_CACHE_DIR": str(cache_dir),
            "BFD_CACHE_BYTES": str(cache_bytes),
            "BFD_RATE_LIMIT_PER_S": "0",
            "BFD_QUERY_QUEUE": "1024",
            "BFD_QUERY_QUEUE_PER_KEY": "1024",
        }
    )
    server, base = start_server(url, 2, log=log.open("w"))
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{base}/healthz", timeout=2).status_code == 200:
                return server, base
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline or server.poll() is not None:
            raise SystemExit(f"the server did not start: see {log}")
        time.sleep(0.2)


def stop(server: subprocess.Popen) -> None:
    server.terminate()
    try:
        server.wait(timeout=30)
    except subprocess.TimeoutExpired:
        server.kill()


def histories(url: str, ids: list[str], made: bool, work: Path) -> None:
    """No stored histories (``made`` False: the first queries of each node read its block, as on
    the day after a bulk import), or every bridge's made ahead as the product makes them (the
    worker when a set finishes, the API after an upload: `app.service.queries.fill_histories`), timed."""
    from app.service.queries import Caches, fill_histories

    engine = get_engine(url)
    if not made:
        with engine.begin() as connection:
            gone = connection.execute(text("DELETE FROM profile_histories")).rowcount
        print(f"\nstored histories deleted ({gone} speed nodes)")
        return
    directory = work / "cache-fill"
    caches = Caches.for_settings(Settings(database_url=url, cache_dir=str(directory), cache_bytes=2 * 2**30))
    t0, made_nodes = time.perf_counter(), 0
    for bridge in ids:
        with session_scope(url) as session:
            made_nodes += fill_histories(caches, session, bridge)
    elapsed = time.perf_counter() - t0
    shutil.rmtree(directory, ignore_errors=True)
    with engine.connect() as connection:
        rows, size = connection.execute(
            text("SELECT count(*), coalesce(sum(pg_column_size(data)), 0) FROM profile_histories")
        ).one()
    print(
        f"\nhistories made for {len(ids)} bridges' stored profiles in one process: {made_nodes} speed "
        f"nodes in {elapsed:.0f} s ({1e3 * elapsed / max(made_nodes, 1):.1f} ms a node, a block read "
        f"each); stored: {rows} rows, {size / 2**20:.0f} MiB"
    )


def network_run(url: str, ids: list[str], cache_bytes: int, work: Path, rate: int, seconds: int) -> None:
    cache_dir = work / f"cache-{cache_bytes}"
    shutil.rmtree(cache_dir, ignore_errors=True)
    print(f"\nnetwork, BFD_CACHE_BYTES {cache_bytes / 2**30:.1f} GiB, starting with nothing in memory:")
    server, base = serve(url, cache_dir, cache_bytes, work / "network-server.log")
    try:
        connections = 16
        script = work / "zipf.lua"
        lua(script, ids, seed=7, delay_ms=round(1000 * connections / rate))
        wrk_line("first 30 s", wrk(base, script, connections, 30))
        api = tree_pids(server.pid)
        before = cpu_seconds(api), machine_ticks(), db_blocks(base)
        out = wrk(base, script, connections, seconds - 30)
        wrk_line(f"the {seconds - 30} s after", out)
        (user, system), (busy_ticks, all_ticks) = cpu_seconds(api), machine_ticks()
        user, system = user - before[0][0], system - before[0][1]
        api_s, busy = user + system, (busy_ticks - before[1][0]) / max(all_ticks - before[1][1], 1)
        blocks, served = db_blocks(base) - before[2], int(figures(out)["requests"].replace("?", "0"))
        print(
            f"  CPU in those {seconds - 30} s: API processes {api_s:.0f} s "
            f"({100 * api_s / (seconds - 30):.0f} % of a core; system {system:.0f} s of it), the machine "
            f"{100 * busy:.0f} % busy; {served} "
            f"requests and {blocks} blocks read from the database: "
            f"{1e3 * api_s / max(served, 1):.1f} ms of API CPU a request"
        )
        print(f"  API processes' PSS, total: {tree_pss_mib(server.pid):.0f} MiB")
        counts = store_counts(base)
        size = sum(p.stat().st_size for p in cache_dir.rglob("*.blk"))
        print(
            f"  cache directory: {size / 2**20:.0f} MiB in {len(list(cache_dir.rglob('*.blk')))} block files"
        )
        for pid, body in sorted(counts.items()):
            c, h = body["counts"], body["history_counts"]
            print(
                f"  process {pid}: blocks read from the database {c['db_blocks']}, files mapped "
                f"{c['files_mapped']}, evicted {c['files_evicted']}, replaced {c['files_replaced']}, "
                f"waits {c['waits']}, mapped now {body['mapped_bytes'] / 2**20:.0f} MiB; histories "
                f"(speed nodes) kept {h['hits']}, read {h['db_rows']}, made {h['computed']}, "
                f"{body['history_bytes'] / 2**20:.0f} MiB kept now"
            )
    finally:
        stop(server)


def cold_and_hot(url: str, ids: list[str], cache_bytes: int, work: Path) -> None:
    cache_dir = work / "cache-cold"
    shutil.rmtree(cache_dir, ignore_errors=True)
    print("\ncold queries and a hot bridge (fresh server, empty cache):")
    server, base = serve(url, cache_dir, cache_bytes, work / "cold-server.log")
    hot, cold = ids[0], ids[1:]
    rng = random.Random(3)

    def ask(http: httpx.Client, bridge: str) -> float:
        speed = rng.uniform(*BAND_KMH)
        t = time.perf_counter()
        r = http.post(f"/v1/bridges/{bridge}/optimal-damping", json={"vehicle_id": TRUCK, "speed_kmh": speed})
        assert r.status_code == 200, r.text
        return time.perf_counter() - t

    try:
        with httpx.Client(base_url=base, headers={"X-API-Key": ADMIN}, timeout=60) as http:
            for _ in range(400):  # every node of the hot bridge, in both processes
                ask(http, hot)
            alone = [ask(http, b) for b in cold[:60]]
        print(
            "  cold query alone (PostgreSQL, one at a time, 60 bridges): "
            f"p50 {1e3 * percentile(alone, 50):.1f} ms, "
            f"p99 {1e3 * percentile(alone, 99):.1f} ms, max {1e3 * max(alone):.1f} ms"
        )
        script = work / "hot.lua"
        lua(script, [hot], seed=9, delay_ms=40)  # 4 connections: ~100 requests/s
        wrk_line("hot bridge alone, 20 s", wrk(base, script, 4, 20))
        beside: list[float] = []
        stop_cold = threading.Event()

        def cold_client() -> None:
            with httpx.Client(base_url=base, headers={"X-API-Key": ADMIN}, timeout=60) as http:
                for b in cold[60:]:
                    if stop_cold.is_set():
                        return
                    beside.append(ask(http, b))

        thread = threading.Thread(target=cold_client)
        thread.start()
        out = wrk(base, script, 4, 20)
        stop_cold.set()
        thread.join()
        wrk_line(f"hot bridge while {len(beside)} cold queries run, 20 s", out)
        print(
            f"  those cold queries: p50 {1e3 * percentile(beside, 50):.1f} ms, p99 "
            f"{1e3 * percentile(beside, 99):.1f} ms, max {1e3 * max(beside):.1f} ms"
        )
    finally:
        stop(server)


def _mapped_set(url: str, bridge: str, directory: Path):
    """(set id, the bridge's stored profile, its set read from block files in ``directory``, every
    node mapped and pinned as a query's are)."""
    set_id, profile, stored, _ = _mapped_set_and_histories(url, bridge, directory)
    return set_id, profile, stored


def _mapped_set_and_histories(url: str, bridge: str, directory: Path):
    """`_mapped_set`, and the stored profile's histories at every node (app.store.histories)."""
    from app.service.catalog import current_profile
    from app.store.blockstore import BlockStore
    from app.store.histories import HistoryStore
    from app.store.rows import profile_physics

    with session_scope(url) as session:
        set_id = session.execute(
            text("SELECT id FROM response_sets WHERE bridge_id = :b AND complete"), {"b": bridge}
        ).scalar_one()
        row = current_profile(session=session, bridge_id=bridge)
        profile = profile_physics(row)
        store = BlockStore(directory, 8 * 2**30, lambda: session_scope(url))
        rs = store.response_set(session, set_id)
        stored = store.pinned(rs, set_id, store.ensure(session, set_id, range(rs.grid.n_speeds)))
        kept = HistoryStore(2**30).ensure(
            session, store, rs, set_id, row.id, profile, range(rs.grid.n_speeds)
        )
    return set_id, profile, stored, kept


def warm_in_process(url: str, ids: list[str], work: Path) -> None:
    import numpy as np

    from app.physics.dae import dae_curve, stencil_nodes
    from app.store.sets import load_response_set

    set_id, profile, stored, kept = _mapped_set_and_histories(url, ids[0], work / "cache-warm")
    with session_scope(url) as session:
        whole = load_response_set(session=session, set_id=set_id)
    rng = np.random.default_rng(5)
    speeds = rng.uniform(*BAND_KMH, 1000)
    ways = {
        "decoded whole": lambda v: dae_curve(whole, profile, v),
        "mapped block files": lambda v: dae_curve(stored, profile, v),
        "stored profile's histories": lambda v: dae_curve(stored, profile, v, histories=kept),
    }
    for ask in ways.values():
        ask(float(speeds[0]))  # the set's query helpers, once
    times: dict[str, list[float]] = {name: [] for name in ways}
    d_c: dict[str, list[float]] = {"mapped block files": [], "stored profile's histories": []}
    d_dae: dict[str, list[float]] = {name: [] for name in d_c}
    order = list(ways)
    for v in speeds:
        rng.shuffle(order)  # in a fixed order the one measured second ran ~10 % slower, either way
        for name in order:
            t = time.perf_counter()
            ways[name](float(v))
            times[name].append(time.perf_counter() - t)
        b = ways["decoded whole"](float(v))
        for name in d_c:
            a = ways[name](float(v))
            d_c[name].append(abs(a.optimal_damping_kns_m - b.optimal_damping_kns_m))
            d_dae[name].append(abs(a.dae_optimal - b.dae_optimal))
    assert len(stencil_nodes(whole, 75.0)) == 4
    print("\nwarm in-process query (dae_curve, 1000 speeds over the band, the three in random order):")
    for name, values in times.items():
        print(
            f"  {name}: median {1e3 * percentile(values, 50):.2f} ms, "
            f"p99 {1e3 * percentile(values, 99):.2f} ms"
        )
    for name in d_c:
        print(
            f"  {name} against the set decoded whole: max |c_hat difference| {max(d_c[name]):.2e} "
            f"kNs/m, max |DAE difference| {max(d_dae[name]):.2e}"
        )


# run by another checkout's Python (``--against``): its own code's query on the set decoded
# whole, at the speeds given, one median per round
AGAINST = """
import json, sys, time
import numpy as np
from sqlalchemy import text
from app.service.catalog import current_profile
from app.store.db import session_scope
from app.store.rows import profile_physics
from app.physics.dae import dae_curve
from app.store.sets import load_response_set
url, bridge, speeds = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
with session_scope(url) as session:
    set_id = session.execute(
        text("SELECT id FROM response_sets WHERE bridge_id = :b AND complete"), {"b": bridge}
    ).scalar_one()
    rs = load_response_set(session=session, set_id=set_id)
    profile = profile_physics(current_profile(session=session, bridge_id=bridge))
dae_curve(rs, profile, speeds[0])
for line in sys.stdin:  # one round per line read: the caller alternates with its own rounds
    times = []
    for v in speeds:
        t = time.perf_counter()
        dae_curve(rs, profile, v)
        times.append(time.perf_counter() - t)
    print(float(np.median(times)), flush=True)
"""


def warm_against(url: str, ids: list[str], work: Path, checkout: Path, rounds: int = 6) -> None:
    """The warm query of ``checkout`` (another revision's work tree, its set decoded whole) and this
    one's on mapped block files, in alternating rounds of the same 500 speeds in one run."""
    import numpy as np

    from app.physics.dae import dae_curve

    speeds = [float(v) for v in np.random.default_rng(6).uniform(*BAND_KMH, 500)]
    _, profile, stored, kept = _mapped_set_and_histories(url, ids[0], work / "cache-against")
    dae_curve(stored, profile, speeds[0])
    dae_curve(stored, profile, speeds[0], histories=kept)
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    other = subprocess.Popen(
        [sys.executable, "-c", AGAINST, url, ids[0], json.dumps(speeds)],
        cwd=checkout,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert other.stdin is not None and other.stdout is not None
    theirs, ours, ours_kept = [], [], []
    for _ in range(rounds):
        other.stdin.write("go\n")
        other.stdin.flush()
        theirs.append(float(other.stdout.readline()))
        for series, given in ((ours, None), (ours_kept, kept)):
            times = []
            for v in speeds:
                t = time.perf_counter()
                dae_curve(stored, profile, v, histories=given)
                times.append(time.perf_counter() - t)
            series.append(float(np.median(times)))
    other.stdin.close()
    other.wait()
    print(
        f"\nwarm in-process query, {checkout} (decoded whole) against this checkout (mapped files; "
        f"the stored profile's histories), {rounds} alternating rounds of 500 speeds, median of each round:"
    )
    for name, values in (
        (str(checkout), theirs),
        ("this checkout, mapped block files", ours),
        ("this checkout, the stored profile's histories", ours_kept),
    ):
        rounds_ms = ", ".join(f"{1e3 * t:.2f}" for t in values)
        print(f"  {name}: {rounds_ms} ms; median {1e3 * np.median(values):.2f} ms")


def simulate_traffic(url: str, n_bridges: int, rate: int, seconds: int, cache_gib: list[float]) -> None:
    """The network run's traffic on paper (Zipf s = 1.1 over the bridges, speeds uniform over the
    band, every request reading its speed stencil of 4 nodes): how many of the requests after the
    first 30 s need a block no process has read, with an unbounded cache and with LRU caches of
    these sizes in block files.  No server: what the cache can do at best."""
    from collections import OrderedDict

    import numpy as np

    from app.physics.response_codec import response_set_from_header
    from app.store.blockstore import planned_file_bytes

    with get_engine(url).connect() as connection:
        header = connection.execute(
            text("SELECT header FROM response_sets WHERE complete LIMIT 1")
        ).scalar_one()
    rs = response_set_from_header(json.loads(header))
    file_bytes, g = planned_file_bytes(rs.layout, rs.grid), rs.grid
    rng = np.random.default_rng(1)
    p = 1.0 / np.arange(1, n_bridges + 1) ** 1.1
    n = rate * seconds
    bridges = rng.choice(n_bridges, size=n, p=p / p.sum())
    # the first node of each speed's cubic stencil (as app.physics.dae.speed_weights picks it)
    t = np.log(rng.uniform(*BAND_KMH, n) / g.speed_min_kmh) / np.log(g.speed_max_kmh / g.speed_min_kmh)
    first = np.clip(np.floor(t * (g.n_speeds - 1)).astype(int) - 1, 0, g.n_speeds - 4)
    after = np.arange(n) >= 30 * rate
    size_mib = file_bytes / 2**20
    print(f"\ntraffic on paper ({n_bridges} bridges, {rate}/s for {seconds} s, {size_mib:.2f} MiB files):")
    for gib in [float("inf"), *cache_gib]:
        capacity = math.inf if gib == float("inf") else int(gib * 2**30 // file_bytes)
        lru: OrderedDict[tuple[int, int], None] = OrderedDict()
        cold = np.zeros(n, dtype=bool)
        for k in range(n):
            for j in range(4):
                key = (int(bridges[k]), int(first[k]) + j)
                if key in lru:
                    lru.move_to_end(key)
                else:
                    cold[k] = True
                    lru[key] = None
                    if len(lru) > capacity:
                        lru.popitem(last=False)
        label = "unbounded" if capacity == math.inf else f"{gib:g} GiB ({capacity} files)"
        print(
            f"  cache {label}: {100 * cold[after].mean():.1f} % of requests after 30 s need a new block; "
            f"{len(lru) if capacity == math.inf else capacity} blocks held"
        )


def cold_profile(url: str, ids: list[str], n_sets: int = 20) -> None:
    """What one cold block costs, step by step, with the store's own functions, the cache
    directory in memory (/dev/shm) and on the disk of the system's temporary directory."""
    memory = trusted_directory(default_candidates("x", 2**30)[0].parent).path  # in memory, if it has a GiB

    dirs = [Path(tempfile.mkdtemp(prefix="bfd-network-", dir=d)) for d in (memory, None)]
    try:
        for where, directory in zip(("in memory", "on disk"), dirs, strict=True):
            _cold_profile(url, ids, directory, where, n_sets)
    finally:
        for d in dirs:
            shutil.rmtree(d, ignore_errors=True)


def _cold_profile(url: str, ids: list[str], work: Path, where: str, n_sets: int) -> None:
    """(Wall time, this process alone; the database server's share of the fetch included.)"""
    import numpy as np

    from app.physics.response_codec import decode_split_block
    from app.store.blockstore import (
        BlockStore,
        _file_sha256,
        _stored_blocks,
        map_block_file,
        write_block_file,
    )
    from app.store.sets import intact

    steps: dict[str, list[float]] = {
        k: []
        for k in (
            "set header",
            "fetch",
            "sha-256",
            "decode",
            "write file",
            "map",
            "file sha-256 (2nd process)",
        )
    }
    ensure1: list[float] = []
    ensure4: list[float] = []
    rng = np.random.default_rng(11)
    for k, bridge in enumerate(ids[-n_sets:]):
        store = BlockStore(work / f"cache-profile-{k}", 8 * 2**30, lambda: session_scope(url))
        with session_scope(url) as session:
            set_id = session.execute(
                text("SELECT id FROM response_sets WHERE bridge_id = :b AND complete"), {"b": bridge}
            ).scalar_one()
            t = time.perf_counter()
            header = store._header(session, set_id)
            steps["set header"].append(time.perf_counter() - t)
            n = header.rs.grid.n_speeds
            i = int(rng.integers(n))
            t = time.perf_counter()
            ((_, data, digest),) = _stored_blocks(session, set_id, [i])
            steps["fetch"].append(time.perf_counter() - t)
            t = time.perf_counter()
            assert intact(data, digest)
            steps["sha-256"].append(time.perf_counter() - t)
            t = time.perf_counter()
            block = decode_split_block(data, header.rs.layout.n_coarse, check_payload=False)
            steps["decode"].append(time.perf_counter() - t)
            path = work / f"profile-{k}.blk"
            t = time.perf_counter()
            _, file_digest = write_block_file(path, set_id, digest, block)
            steps["write file"].append(time.perf_counter() - t)
            t = time.perf_counter()
            map_block_file(path, set_id, i, digest, file_digest, checked_before=lambda _: True)
            steps["map"].append(time.perf_counter() - t)
            t = time.perf_counter()
            fd = os.open(path, os.O_RDONLY)
            try:
                _file_sha256(fd)
            finally:
                os.close(fd)
            steps["file sha-256 (2nd process)"].append(time.perf_counter() - t)
            # the store's whole path, other nodes of the same set (its header known)
            others = [j for j in range(n) if j != i]
            t = time.perf_counter()
            store.ensure(session, set_id, [others[0]])
            ensure1.append(time.perf_counter() - t)
            t = time.perf_counter()
            store.ensure(session, set_id, others[1:5])
            ensure4.append(time.perf_counter() - t)
    print(
        f"\ncold block, step by step, cache directory {where} ({work}; {n_sets} sets, one block "
        "each; medians):"
    )
    for name, values in steps.items():
        print(f"  {name}: {1e3 * percentile(values, 50):.1f} ms (max {1e3 * max(values):.1f})")
    total = sum(percentile(v, 50) for name, v in steps.items() if name != "file sha-256 (2nd process)")
    print(f"  sum of the medians but the 2nd process's file check: {1e3 * total:.1f} ms")
    print(
        f"  BlockStore.ensure, header known: 1 block {1e3 * percentile(ensure1, 50):.1f} ms, "
        f"4 blocks {1e3 * percentile(ensure4, 50):.1f} ms (max {1e3 * max(ensure4):.1f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bridges", type=int, default=200)
    parser.add_argument("--seconds", type=int, default=120)
    parser.add_argument("--rate", type=int, default=200, help="requests/s offered")
    parser.add_argument("--cache-bytes", type=int, default=12 * 2**30)
    parser.add_argument("--small-cache-bytes", type=int, default=2 * 2**30, help="0: skip that run")
    parser.add_argument("--rebuild", action="store_true", help="make the database again")
    parser.add_argument(
        "--against", type=Path, help="another revision's work tree (git worktree add): its warm query too"
    )
    parser.add_argument(
        "--only",
        choices=["network", "cold", "warm", "small", "profile", "simulate", "made"],
        action="append",
        help="default: all",
    )
    args = parser.parse_args()
    need_wrk()
    only = set(args.only or ["network", "cold", "warm", "small", "profile", "simulate", "made"])
    url = database_url()
    ids = build(url, args.bridges, args.rebuild)
    blocks, band_bytes = stored_bytes(url)
    per_block = band_bytes / blocks
    default_nodes = precompute_grid(
        speed_kmh=DEFAULT_SPEED_RANGE_KMH, damping_kns_m=(5, 45), approach_m=50
    ).n_speeds
    print(
        f"{len(ids)} bridges; stored bytes per set: {band_bytes / 2**20:.1f} MiB for the 60-90 km/h band "
        f"({blocks} nodes), {default_nodes * per_block / 2**20:.1f} MiB for the default 60-120 km/h grid "
        f"({default_nodes} nodes of the same {per_block / 2**20:.2f} MiB: the slowest speed sizes a block)"
    )
    # where the service would put its cache directory (in memory, if /dev/shm has room)
    root = trusted_directory(default_candidates("x", args.cache_bytes)[0].parent).path

    work = Path(tempfile.mkdtemp(prefix="bfd-network-", dir=root))
    try:
        if "network" in only:
            histories(url, ids, False, work)
            network_run(url, ids, args.cache_bytes, work, args.rate, args.seconds)
        if "small" in only and args.small_cache_bytes:
            histories(url, ids, False, work)
            network_run(url, ids, args.small_cache_bytes, work, args.rate, args.seconds)
        if "cold" in only:
            histories(url, ids, False, work)
            cold_and_hot(url, ids, args.cache_bytes, work)
        if "made" in only:
            histories(url, ids, True, work)
            network_run(url, ids, args.cache_bytes, work, args.rate, args.seconds)
            cold_and_hot(url, ids, args.cache_bytes, work)
        if "warm" in only:
            warm_in_process(url, ids, work)
            if args.against:
                warm_against(url, ids, work, args.against)
        if "profile" in only:
            cold_profile(url, ids)
        if "simulate" in only:
            simulate_traffic(url, len(ids), args.rate, args.seconds, [args.cache_bytes / 2**30, 2.0])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(json.dumps({"machine": os.uname().machine, "cores": os.cpu_count()}))


if __name__ == "__main__":
    main()
