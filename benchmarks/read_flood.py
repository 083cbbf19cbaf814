"""Reads that cost what they weigh, against a real server on loopback:
`.venv/bin/python benchmarks/read_flood.py [--other /tmp/before] [--seconds 12] [--postgres]`.

Builds a database (a fresh SQLite file; with ``--postgres`` a fresh PostgreSQL database) with the
paper's bridge and a small finished response set (tests.support.seeding), 10,000 more bridges
with a short profile each, and one bridge with `LONG_VERSIONS` profile versions of 1,000,000
samples.  Starts `bfd serve` (the
default per-key rate limit: 200/s, burst 400) and measures a well-behaved key's optimal-damping on
its stored profile (one connection, ~90 requests/s, random speeds within the set) unloaded and
while another key floods, without pause over 16 connections (so that it always spends its whole
budget), each of:

* list: `GET /v1/bridges?limit=500&offset=<random>`;
* name: `GET /v1/bridges?limit=500&name=<a river's name>` (each held by 1,000 of the bridges);
* search: the same with `limit=10` (the search's own work, the least rows);
* outline: `GET /v1/bridges/{id}/profiles/<random long version>/outline?points=<random 16-10,000>`
  (too many versions and stretch lengths for the cache to hold them all);
* bridge: `GET /v1/bridges/{id}` (a cheap read, for comparison);

printing the victim's p50/p99 and the flooder's answers a second by status.  The goal: the
victim's p99 under each flood at most 3x its unloaded p99.

``--other DIR`` runs a second server from another checkout over the same database (e.g. ``git
worktree add /tmp/before <commit>``), and each phase is measured on both, one after the other, so
both revisions see the same busy machine.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import percentile

# isort: split

import argparse
import contextlib
import http.client
import json
import multiprocessing
import random
import shutil
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

import app
from app.physics.profile import RoadProfile
from app.physics.synthesis import synthesize_profile
from app.service.catalog import add_profile
from app.store.db import session_scope
from app.store.rows import profile_samples
from app.store.tables import BridgeRow, ProfileRow
from tests.support.databases import drop_postgres_database, fresh_postgres_database, migrated
from tests.support.seeding import live_grid, seed_small_set
from tests.support.servers import LIVE_ADMIN, LiveServer

TRUCK = "harris2007-5axle"
RIVERS = ("Vecht", "Aa", "Maas", "Waal", "IJssel", "Dommel", "Berkel", "Regge", "Linge", "Dinkel")
VICTIM_PAUSE_S = 0.01
KINDS = ["list", "name", "search", "outline", "bridge"]
LONG_VERSIONS = 16  # x 11 stretch lengths: more outlines than an API process keeps


def build_database(url: str, n_bridges: int, n_samples: int) -> tuple[str, str]:
    """The victim's bridge (with its set) and the bridge with the long profile: their ids."""
    victim = seed_small_set(migrated(url))
    rng = np.random.default_rng(7)
    with session_scope(url) as session:
        rows = [
            BridgeRow(
                name=f"N{k % 997} over the {RIVERS[k % len(RIVERS)]} {k}",
                span_m=float(8 + k % 20),
                first_frequency_hz=8.0 + (k % 7),
                mass_per_length_kg_m=15000.0 + k % 5000,
                damping_ratio=0.015,
                n_modes=6,
            )
            for k in range(n_bridges)
        ]
        session.add_all(rows)
        session.flush()
        short = profile_samples(synthesize_profile(30.0, roughness="B", seed=3, x0_m=-10.0))
        session.add_all(
            ProfileRow(
                bridge_id=r.id,
                version=1,
                x0_m=-10.0,
                dx_m=0.1,
                n_samples=len(short) // 8,
                elevation=short,
                source="benchmark",
            )
            for r in rows
        )
    long_one = rows[0].id
    for _ in range(LONG_VERSIONS):  # versions 2.. (its short profile is version 1)
        with session_scope(url) as session:
            elevation = np.cumsum(rng.normal(0.0, 2e-5, n_samples))
            long_profile = RoadProfile(-50.0, 0.005, elevation - elevation.mean())
            add_profile(session=session, bridge_id=long_one, profile=long_profile, source="benchmark")
    return victim, long_one


def new_key(base: str, name: str) -> str:
    host, port = base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=30)
    conn.request(
        "POST",
        "/v1/api-keys",
        json.dumps({"name": name}),
        {"X-API-Key": LIVE_ADMIN, "Content-Type": "application/json"},
    )
    key = json.loads(conn.getresponse().read())["key"]
    conn.close()
    return str(key)


def victim_latencies_ms(base: str, key: str, bridge_id: str, seconds: float) -> list[float]:
    """Optimal-damping queries one after another (a short pause between), their latencies."""
    host, port = base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=30)
    low, high = live_grid().speed_min_kmh, live_grid().speed_max_kmh
    headers = {"X-API-Key": key, "Content-Type": "application/json"}
    path = f"/v1/bridges/{bridge_id}/optimal-damping"
    out: list[float] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        body = json.dumps({"vehicle_id": TRUCK, "speed_kmh": round(random.uniform(low, high), 3)})
        t = time.perf_counter()
        conn.request("POST", path, body, headers)
        r = conn.getresponse()
        r.read()
        out.append((time.perf_counter() - t) * 1e3)
        if r.status != 200:
            raise SystemExit(f"the victim's query answered {r.status}")
        time.sleep(VICTIM_PAUSE_S)
    conn.close()
    return out


def flood_path(kind: str, long_bridge: str) -> str:
    if kind == "list":
        return f"/v1/bridges?limit=500&offset={random.randrange(0, 9500)}"
    if kind in ("name", "search"):
        limit = 500 if kind == "name" else 10
        return f"/v1/bridges?limit={limit}&name={random.choice(RIVERS).lower()}"
    if kind == "outline":
        version = random.randrange(2, 2 + LONG_VERSIONS)
        return f"/v1/bridges/{long_bridge}/profiles/{version}/outline?points={random.randrange(16, 10_001)}"
    return f"/v1/bridges/{long_bridge}"


def flood(
    base: str, key: str, kind: str, long_bridge: str, seconds: float, connections: int, out: Any
) -> None:
    """In a process of its own: ``connections`` threads sending ``kind`` reads without pause;
    the answers by status are put on ``out``."""
    host, port = base.removeprefix("http://").split(":")
    end = time.monotonic() + seconds
    seen: Counter[int] = Counter()
    lock = threading.Lock()

    def one_connection() -> None:
        conn = http.client.HTTPConnection(host, int(port), timeout=60)
        while time.monotonic() < end:
            try:
                conn.request("GET", flood_path(kind, long_bridge), headers={"X-API-Key": key})
                r = conn.getresponse()
                r.read()
                status = r.status
                if r.getheader("connection", "").lower() == "close":
                    conn.close()
            except (OSError, http.client.HTTPException):
                conn.close()
                status = 0
            with lock:
                seen[status] += 1

    threads = [threading.Thread(target=one_connection) for _ in range(connections)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out.put(dict(seen))


def alone_ms(base: str, paths: list[str]) -> float:
    """The median latency of ``paths`` sent one after another, by a key of their own (with a full
    budget): what each read costs the server."""
    key = new_key(base, "meter")
    host, port = base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=60)
    took = []
    for path in paths:
        t = time.perf_counter()
        conn.request("GET", path, headers={"X-API-Key": key})
        r = conn.getresponse()
        r.read()
        took.append((time.perf_counter() - t) * 1e3)
        if r.status != 200:
            raise SystemExit(f"{path} answered {r.status}")
    conn.close()
    return percentile(took, 50)


def weights(server: LiveServer, victim_key: str, ids: tuple[str, str]) -> str:
    """Each read's latency alone against the victim's query's, for the tokens they are charged."""
    victim_bridge, long_bridge = ids
    query = percentile(victim_latencies_ms(server.base, victim_key, victim_bridge, 2.0), 50)
    first_outlines = [  # each version's first outline: drawn from its samples
        f"/v1/bridges/{long_bridge}/profiles/{v}/outline?points=3000" for v in range(2, 2 + LONG_VERSIONS)
    ]
    alone = {
        "list": alone_ms(server.base, [flood_path("list", long_bridge) for _ in range(10)]),
        "name": alone_ms(server.base, [flood_path("name", long_bridge) for _ in range(5)]),
        "search": alone_ms(server.base, [flood_path("search", long_bridge) for _ in range(20)]),
        "outline drawn": alone_ms(server.base, first_outlines),
        "outline again": alone_ms(server.base, first_outlines),
        "bridge": alone_ms(server.base, [flood_path("bridge", long_bridge) for _ in range(20)]),
    }
    return f"alone: query {query:.2f} ms; " + "; ".join(
        f"{k} {v:.1f} ms ({v / query:.1f} queries)" for k, v in alone.items()
    )


def phase(
    server: LiveServer,
    keys: dict[str, str],
    ids: tuple[str, str],
    kind: str | None,
    seconds: float,
    connections: int,
) -> str:
    """The victim's latencies, alone or while the flooder sends ``kind`` reads; a line of figures."""
    victim_bridge, long_bridge = ids
    context = multiprocessing.get_context("spawn")
    answers = context.SimpleQueue()
    flooder = None
    if kind is not None:
        flooder = context.Process(
            target=flood,
            args=(server.base, keys["flooder"], kind, long_bridge, seconds + 2, connections, answers),
        )
        flooder.start()
        time.sleep(2)  # its process started and its bucket drained
    lat = victim_latencies_ms(server.base, keys["victim"], victim_bridge, seconds)
    counts: dict[int, int] = {}
    if flooder is not None:
        counts = answers.get()
        flooder.join()
    line = f"victim p50 {percentile(lat, 50):6.2f} ms  p99 {percentile(lat, 99):6.2f} ms ({len(lat)} queries)"
    if kind is not None:
        total = seconds + 2
        ok = sum(v for k, v in counts.items() if 200 <= k < 300)
        by_status = ", ".join(f"{k}: {v / total:.0f}/s" for k, v in sorted(counts.items()))
        line += f"; flooder {ok / total:.1f} answered/s ({by_status})"
    return line


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--database-url", help="default: a fresh SQLite file")
    parser.add_argument("--postgres", action="store_true", help="a fresh PostgreSQL database instead")
    parser.add_argument("--other", type=Path, help="another checkout, measured side by side")
    parser.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    parser.add_argument("--seconds", type=float, default=12.0, help="per phase and revision")
    parser.add_argument("--bridges", type=int, default=10_000)
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--connections", type=int, default=16, help="the flooder's")
    parser.add_argument("--only", choices=KINDS, action="append")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bfd-read-flood-"))
    url = args.database_url or f"sqlite:///{tmp / 'bfd.sqlite3'}"
    if args.postgres:
        url = fresh_postgres_database()
    t0 = time.perf_counter()
    ids = build_database(url, args.bridges, args.samples)
    took = time.perf_counter() - t0
    print(
        f"database: {args.bridges} bridges, {LONG_VERSIONS} profiles of {args.samples} samples: {took:.0f} s"
    )
    here = Path(app.__file__).resolve().parent.parent  # the checkout this process imports
    checkouts = {"this": here, **({"other": args.other.resolve()} if args.other else {})}
    servers: dict[str, LiveServer] = {}
    keys: dict[str, dict[str, str]] = {}
    try:
        for label, root in checkouts.items():
            cache = tmp / f"cache-{label}"
            cache.mkdir(mode=0o700)
            env = {"PYTHONPATH": str(root), "BFD_CACHE_DIR": str(cache), "BFD_RATE_LIMIT_PER_S": "200"}
            server = LiveServer(url, tmp / f"{label}.log", workers=args.workers, **env)
            with contextlib.chdir(root):  # `python -m app.cli` finds the app of the folder it runs in
                servers[label] = server.start(wait=False)
            server.wait_healthy(timeout_s=300)  # a checkout's first start compiles the query's loops
            keys[label] = {name: new_key(server.base, name) for name in ("victim", "flooder")}
            victim_latencies_ms(server.base, keys[label]["victim"], ids[0], 3.0)  # warm
        for label, server in servers.items():
            print(f"{label:5s} {weights(server, keys[label]['victim'], ids)}", flush=True)
        for kind in [None, *(args.only or KINDS)]:
            for label, server in servers.items():
                what = "unloaded" if kind is None else f"{kind} flood"
                figures = phase(server, keys[label], ids, kind, args.seconds, args.connections)
                print(f"{label:5s} {what:14s} {figures}", flush=True)
    finally:
        for server in servers.values():
            server.stop()
        shutil.rmtree(tmp, ignore_errors=True)
        if args.postgres:
            drop_postgres_database(url)


if __name__ == "__main__":
    main()
