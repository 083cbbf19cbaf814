"""HTTP figures with a real server on loopback: `.venv/bin/python benchmarks/api_load.py`.

Needs `wrk` (Debian: `apt-get install wrk`).  Builds a database (SQLite by default, or
`--database-url`) with the paper's bridge, a class-B profile and the default response set, taken from
benchmarks/.cache/default-set.bfdrs (written by benchmarks/dae_engine.py) through the same
store_block path the worker uses.  Then starts `bfd serve --workers N`, warms every worker process
up, and measures:

* optimal-damping at random speeds over 60-120 km/h on the stored profile: one connection for
  10 s (the latency with no load), then wrk with 16 connections that together offer about 300
  requests/s for 60 s (latency percentiles, requests/s, errors), then the same connections
  without pause for 20 s (the capacity);
* verify with the default 9 dampings: 10 requests one after another (median, max).

Another revision side by side, on the same machine: ``git worktree add /tmp/old <commit>``, then
``cd /tmp/old && PYTHONPATH=/tmp/old /work/main/.venv/bin/python /work/main/benchmarks/api_load.py``
runs this script against that revision's code (its server too), for the same figures.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import CACHE, need_default_set, need_wrk

# isort: split

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from app.local import SEED_BRIDGE
from app.physics.response_codec import decode_set, encode_block
from app.physics.responses import ResponseGrid
from app.physics.synthesis import synthesize_profile
from app.service.catalog import add_profile, create_bridge, ensure_presets
from app.service.precompute import finish_job, request_precompute, store_block
from app.store.db import session_scope
from app.store.migrate import upgrade
from tests.support.servers import free_port

ADMIN = "benchmark-admin-key-0123456789"
LUA = """
delay = function()
  return %(delay_ms)d
end
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
wrk.headers["X-API-Key"] = "%(key)s"
math.randomseed(%(seed)d)
request = function()
  local v = 60 + math.random() * 60
  local body = string.format('{"vehicle_id":"harris2007-5axle","speed_kmh":%%.3f}', v)
  return wrk.format(nil, "%(path)s", nil, body)
end
"""


def build_database(url: str) -> str:
    upgrade(url)
    rs = decode_set(CACHE.read_bytes())
    with session_scope(url) as session:
        ensure_presets(session=session)
        bridge = create_bridge(session=session, data=SEED_BRIDGE)
        add_profile(
            session=session,
            bridge_id=bridge.id,
            profile=synthesize_profile(61.0, roughness="B", seed=2026, x0_m=-50.0),
            source="benchmark",
        )
        job = request_precompute(
            session=session, bridge_id=bridge.id, vehicle_id="harris2007-5axle", grid=ResponseGrid()
        )
        for block in rs.blocks:
            assert block is not None
            store_block(
                session=session,
                job_id=job.id,
                set_id=job.set_id,
                speed_index=block.speed_index,
                data=encode_block(block),
            )
        finish_job(session=session, job_id=job.id)
        return bridge.id


def wrk(base: str, script: Path, connections: int, seconds: int) -> str:
    command = [
        "wrk",
        f"-t{min(2, connections)}",
        f"-c{connections}",
        f"-d{seconds}s",
        "--latency",
        "-s",
        str(script),
        base,
    ]
    return subprocess.run(command, capture_output=True, text=True).stdout


def wait_healthy(base: str, tries: int = 300) -> None:
    """Until the server at ``base`` answers /healthz (at most ``tries`` tenths of a second)."""
    for _ in range(tries):
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            time.sleep(0.1)


def start_server(url: str, workers: int, log: Any = subprocess.DEVNULL) -> tuple[subprocess.Popen, str]:
    """`bfd serve --workers N` over ``url`` on a free port; its output goes to ``log``."""
    port = free_port()
    env = {**os.environ, "BFD_DATABASE_URL": url, "BFD_PORT": str(port), "BFD_ADMIN_API_KEY": ADMIN}
    # one key stands for a whole fleet here; the capacity run offers more than the per-key limit
    env.setdefault("BFD_RATE_LIMIT_PER_S", "0")
    server = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--workers", str(workers)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    return server, f"http://127.0.0.1:{port}"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--database-url", help="default: a fresh SQLite file")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn worker processes")
    parser.add_argument("--seconds", type=int, default=60)
    parser.add_argument("--connections", type=int, default=16)
    parser.add_argument(
        "--rate", type=int, default=300, help="requests/s offered by all connections together"
    )
    args = parser.parse_args()
    need_wrk()
    need_default_set()
    tmp = Path(tempfile.mkdtemp(prefix="bfd-load-"))
    url = args.database_url or f"sqlite:///{tmp / 'bfd.sqlite3'}"
    t0 = time.perf_counter()
    bridge_id = build_database(url)
    print(f"database with the default set: {time.perf_counter() - t0:.1f} s ({url.split('@')[-1]})")
    server, base = start_server(url, args.workers)
    try:
        wait_healthy(base)
        key = httpx.post(f"{base}/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "load"}).json()[
            "key"
        ]
        path = f"/v1/bridges/{bridge_id}/optimal-damping"
        body = {"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4}
        paced, flat = tmp / "paced.lua", tmp / "flat.lua"
        # each connection pauses between requests so that together they offer about --rate
        # requests/s (wrk's delay hook; the 7 ms taken off is a little more than one latency)
        pause_ms = max(0, round(1000 * args.connections / args.rate) - 7)
        paced.write_text(LUA % {"key": key, "path": path, "seed": 1, "delay_ms": pause_ms})
        flat.write_text(LUA % {"key": key, "path": path, "seed": 2, "delay_ms": 0})
        first = time.perf_counter()
        with httpx.Client(base_url=base, headers={"X-API-Key": key}, timeout=60) as api:
            assert api.post(path, json=body).status_code == 200
            # every worker process loads the set from the database once: warm them all up with
            # the same load over many connections
            wrk(base, flat, args.connections, 5)
            print(f"warm-up (every process loads the set once): {time.perf_counter() - first:.1f} s")
            summary("optimal-damping, 1 connection, no load, 10 s", wrk(base, flat, 1, 10))
            out = wrk(base, paced, args.connections, args.seconds)
            print(out)
            summary(
                f"optimal-damping, {args.connections} clients offering ~{args.rate}/s for {args.seconds} s",
                out,
            )
            out = wrk(base, flat, args.connections, 20)
            summary(f"optimal-damping, {args.connections} clients without pause for 20 s (capacity)", out)
            times = []
            for _ in range(10):
                t = time.perf_counter()
                r = api.post(f"/v1/bridges/{bridge_id}/verify", json=body)
                times.append(time.perf_counter() - t)
                assert r.status_code == 200, r.text
            median, worst = statistics.median(times), max(times)
            print(f"verify, 9 dampings + refinement: median {median:.2f} s, max {worst:.2f} s")
    finally:
        server.terminate()
        server.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)


def figures(out: str) -> dict[str, str]:
    """wrk's --latency output: percentiles, rate, request and error counts."""

    def pct(p: str) -> str:
        m = re.search(rf"^\s+{p}%\s+(\S+)", out, re.M)
        return m.group(1) if m else "?"

    rate = re.search(r"Requests/sec:\s+(\S+)", out)
    errors = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    total = re.search(r"(\d+) requests in", out)
    socket_errors = re.search(r"Socket errors: (.+)", out)
    return {
        "p50": pct("50"),
        "p99": pct("99"),
        "rate": rate.group(1) if rate else "?",
        "requests": total.group(1) if total else "?",
        "non2xx": errors.group(1) if errors else "0",
        "socket_errors": socket_errors.group(1) if socket_errors else "none",
    }


def summary(label: str, out: str) -> None:
    f = figures(out)
    print(
        f"{label}: p50 {f['p50']}, p99 {f['p99']}, {f['rate']} requests/s, "
        f"non-2xx {f['non2xx']}, socket errors: {f['socket_errors']}"
    )


if __name__ == "__main__":
    main()
