"""Floods against a real server on loopback:
`.venv/bin/python benchmarks/abuse.py [--workers 2] [--seconds 20]`.

Needs `wrk` and benchmarks/.cache/default-set.bfdrs (benchmarks/dae_engine.py writes it).  Builds a
database with the paper's bridge and the default response set (as benchmarks/api_load.py), starts
`bfd serve --workers N`, and measures a well-behaved key's optimal-damping (wrk, 4 connections
offering ~50 requests/s) and /healthz:

1. unloaded;
2. while another key floods verify over 8 connections without pause (its answers counted by
   status: most must be 429s, from its per-key budget and its one-verify-at-a-time rule);
3. while 4 clients without a key send 30 MiB bodies of nested JSON in a loop.

and the API processes' resident memory (the server and its children) before and after each flood.
The goals: under the verify flood, the other key's p99 within 3x its unloaded value;
under the body flood, /healthz and the query p99 under 200 ms and memory flat.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import need_default_set, need_wrk

# isort: split

import argparse
import os
import re
import shutil
import tempfile
import threading
import time
from pathlib import Path

import httpx
from api_load import ADMIN, LUA, build_database, figures, start_server, wait_healthy
from api_load import wrk as wrk_run

from tests.support.floods import flood_without_key

VERIFY_LUA = """
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
wrk.headers["X-API-Key"] = "%(key)s"
wrk.body = '{"vehicle_id":"harris2007-5axle","speed_kmh":83.4}'
statuses = {}
response = function(status, headers, body)
  statuses[status] = (statuses[status] or 0) + 1
end
done = function(summary, latency, requests)
end
"""
HEALTH_LUA = """
delay = function()
  return %(delay_ms)d
end
wrk.path = "/healthz"
"""


def rss_mib(pid: int) -> float:
    """Resident memory of a process and its descendants (the API workers, the offload pools)."""
    total = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                total += next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo += [int(c) for c in f.read().split()]
        except (OSError, StopIteration):
            pass
    return total / 1024


def ms(value: str) -> float:
    m = re.fullmatch(r"([\d.]+)(us|ms|s)", value)
    if not m:
        return float("nan")
    return float(m.group(1)) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[m.group(2)]


def measure(base: str, query: Path, health: Path, seconds: int) -> tuple[dict, dict]:
    """The well-behaved key's queries and /healthz, side by side."""
    results: dict[str, str] = {}
    t = threading.Thread(target=lambda: results.update(h=wrk_run(base, health, 2, seconds)))
    t.start()
    q = wrk_run(base, query, 4, seconds)
    t.join()
    return figures(q), figures(results["h"])


def line(label: str, q: dict, h: dict) -> str:
    return (
        f"{label}: optimal-damping p50 {q['p50']} p99 {q['p99']} ({q['rate']}/s, non-2xx {q['non2xx']}); "
        f"healthz p50 {h['p50']} p99 {h['p99']} (non-2xx {h['non2xx']})"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--database-url", help="default: a fresh SQLite file")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn worker processes")
    parser.add_argument("--seconds", type=int, default=20, help="per phase")
    args = parser.parse_args()
    need_wrk()
    need_default_set()
    tmp = Path(tempfile.mkdtemp(prefix="bfd-abuse-"))
    url = args.database_url or f"sqlite:///{tmp / 'bfd.sqlite3'}"
    bridge_id = build_database(url)
    # the per-key limits on: they are part of what is measured
    os.environ["BFD_RATE_LIMIT_PER_S"] = "200"
    server, base = start_server(url, args.workers)
    port = int(base.rsplit(":", 1)[1])
    try:
        wait_healthy(base)

        def new_key(name: str) -> str:
            r = httpx.post(f"{base}/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": name})
            return str(r.json()["key"])

        good, flooder = new_key("well-behaved"), new_key("flooder")
        path = f"/v1/bridges/{bridge_id}/optimal-damping"
        query, health, verify = tmp / "query.lua", tmp / "health.lua", tmp / "verify.lua"
        # 4 connections, ~50 requests/s together
        query.write_text(LUA % {"key": good, "path": path, "seed": 1, "delay_ms": 80})
        health.write_text(HEALTH_LUA % {"delay_ms": 50})
        verify.write_text(VERIFY_LUA % {"key": flooder})
        verify_path = f"/v1/bridges/{bridge_id}/verify"
        warm = httpx.Client(base_url=base, headers={"X-API-Key": good}, timeout=120)
        for _ in range(4 * args.workers):  # every process loads the set and starts its pool
            warm.post(path, json={"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4})
            warm.post(verify_path, json={"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4})
        wrk_run(base, query, 4, 5)
        print(f"server and pools warm: {rss_mib(server.pid):.0f} MiB resident")

        q0, h0 = measure(base, query, health, args.seconds)
        print(line("unloaded", q0, h0))

        before = rss_mib(server.pid)
        flood_out: dict[str, str] = {}
        flood = threading.Thread(
            target=lambda: flood_out.update(v=wrk_run(f"{base}{verify_path}", verify, 8, args.seconds + 2))
        )
        flood.start()
        time.sleep(1)
        q1, h1 = measure(base, query, health, args.seconds)
        flood.join()
        v = figures(flood_out["v"])
        after = rss_mib(server.pid)
        ok = int(v["requests"]) - int(v["non2xx"]) if v["requests"] != "?" else "?"
        print(line("another key flooding verify over 8 connections", q1, h1))
        print(
            f"  the flooder: {v['requests']} verify requests, {ok} answered 200, {v['non2xx']} refused; "
            f"memory {before:.0f} -> {after:.0f} MiB"
        )
        print(f"  p99 ratio to unloaded: {ms(q1['p99']) / ms(q0['p99']):.2f} (goal <= 3)")

        before = rss_mib(server.pid)
        stop, sent = threading.Event(), [0]
        flooders = [
            threading.Thread(
                target=flood_without_key, args=(port, path, stop, sent), kwargs={"timeout_s": 10.0}
            )
            for _ in range(4)
        ]
        for t in flooders:
            t.start()
        time.sleep(1)
        peak = [before]

        def sample() -> None:
            while not stop.is_set():
                peak[0] = max(peak[0], rss_mib(server.pid))
                time.sleep(0.2)

        sampler = threading.Thread(target=sample)
        sampler.start()
        q2, h2 = measure(base, query, health, args.seconds)
        stop.set()
        for t in [*flooders, sampler]:
            t.join(timeout=30)
        after = rss_mib(server.pid)
        print(line("4 clients without a key sending 30 MiB bodies in a loop", q2, h2))
        print(
            f"  {sent[0]} bodies attempted; memory {before:.0f} MiB before, peak {peak[0]:.0f}, "
            f"{after:.0f} after"
        )
    finally:
        server.terminate()
        server.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
