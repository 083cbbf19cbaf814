"""Floods against a live server: clients without a key sending 30 MiB bodies in a loop, and a key
flooding verify, must not stop /healthz or another key's queries."""

import statistics
import threading
import time

import httpx
import pytest

from tests.support.databases import migrated
from tests.support.floods import flooding
from tests.support.seeding import seed_small_set
from tests.support.servers import LIVE_ADMIN, LiveServer, wait_until


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("floods")
    url = migrated(f"sqlite:///{tmp / 'bfd.sqlite3'}")
    bridge_id = seed_small_set(url)
    live = LiveServer(url, tmp / "server.log").start()
    try:
        yield live, bridge_id
    finally:
        live.stop()


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


def _ms(times: list[float], percent: int) -> float:
    return 1000 * statistics.quantiles(times, n=100)[percent - 1]


def _timed(client: httpx.Client, n: int, request) -> list[float]:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        r = request(client)
        times.append(time.perf_counter() - t)
        assert r.status_code == 200, r.text
        time.sleep(0.01)
    return times


# The bound on the probes' 90th percentile, /healthz and the queries alike.  Measured on 2 cores
# with the flood in its own process: p90 6-18 ms with both cores also busy with two other
# processes, 24-43 ms with the load average at 10-15; a 5x slower machine so loaded stays below.
# What it guards against stops the event loop for each body: with the body read and parsed in the
# event loop before the key check (deliberately broken, for a check of this test) the p90 was
# 4.9 s for /healthz and 4.1 s for the queries.  Not the p50: most probes still fell between two
# parses (/healthz p50 6 ms).  Not the p99 or the max: one stall of the machine (another process,
# the test process's own garbage collection) is not the server's.
P90_BOUND_MS = 1000


def test_clients_without_a_key_sending_30_mib_bodies_stop_nothing(server):
    """The senders run in a process of their own, as real clients would.  As threads of the test's
    process they competed with its probes for its GIL: making their 30 MiB bodies stalled the
    process for up to 1.6 s on a loaded machine while a separate process probing the server at the
    same moments saw at most 24 ms, and the test once measured p99 1228 ms that was its own."""
    live, bridge_id = server
    key = httpx.post(
        f"{live.base}/v1/api-keys", headers={"X-API-Key": LIVE_ADMIN}, json={"name": "fleet"}
    ).json()["key"]
    body = {"vehicle_id": "harris2007-5axle", "speed_kmh": 81.0}
    query = f"/v1/bridges/{bridge_id}/optimal-damping"
    with httpx.Client(base_url=live.base, headers={"X-API-Key": key}, timeout=30) as client:
        assert client.post(query, json=body).status_code == 200  # loaded once
        _timed(client, 20, lambda c: c.get("/healthz"))
        before = _rss_kib(live.process.pid)
        with flooding(live.port, query, senders=4) as flood:
            wait_until(lambda: flood.sent >= 4, what="the flood")
            health = _timed(client, 100, lambda c: c.get("/healthz"))
            queries = _timed(client, 100, lambda c: c.post(query, json=body))
            during = _rss_kib(live.process.pid)
            sent = flood.sent
    assert sent >= 20, "the flood never got going"
    figures = {
        name: {p: round(_ms(times, p), 1) for p in (50, 90, 99)}
        for name, times in (("healthz", health), ("query", queries))
    }
    assert all(f[90] < P90_BOUND_MS for f in figures.values()), figures
    # no body was kept: 4 x 30 MiB in flight would show as 120 MiB or more
    assert during - before < 40 * 1024, (before, during)
    assert "Traceback" not in live.log()


def test_one_verify_per_key_at_a_time_and_other_keys_still_served(server):
    live, bridge_id = server

    def new_key(name):
        r = httpx.post(f"{live.base}/v1/api-keys", headers={"X-API-Key": LIVE_ADMIN}, json={"name": name})
        return r.json()["key"]

    flooder, other = new_key("flooder"), new_key("other")
    url = f"{live.base}/v1/bridges/{bridge_id}/verify"
    body = {"vehicle_id": "harris2007-5axle", "speed_kmh": 81.0}
    barrier = threading.Barrier(7, timeout=30)
    results: dict[str, list] = {"flooder": [], "other": []}

    def send(who, key):
        with httpx.Client(timeout=120) as http:
            barrier.wait()
            r = http.post(url, headers={"X-API-Key": key}, json=body)
            results[who].append((r.status_code, r.headers.get("retry-after"), r.json()))

    threads = [threading.Thread(target=send, args=("flooder", flooder)) for _ in range(6)]
    threads.append(threading.Thread(target=send, args=("other", other)))
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=180)
    codes = sorted(c for c, _, _ in results["flooder"])
    # one runs, the rest arrive while it is in progress (six verifies are 300 of the key's 400
    # tokens, so none is refused for its rate); those refused say when to come back and why
    assert codes.count(200) >= 1 and codes.count(429) >= 3, codes
    assert set(codes) <= {200, 429}
    refused = [(h, b) for c, h, b in results["flooder"] if c == 429]
    assert all(h is not None and int(h) >= 1 for h, _ in refused)
    assert all("in progress or waiting" in b["detail"] for _, b in refused)
    # the other key was not refused for the flooder's requests, and got a real answer
    [(code, _, answer)] = results["other"]
    assert code == 200 and len(answer["results"]) == 9
