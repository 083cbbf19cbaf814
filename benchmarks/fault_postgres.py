"""Fault 3 of benchmarks/faults.py (`--postgres`): the PostgreSQL server stopped for about 5 s.

STOPS the machine's PostgreSQL server (`pg_ctlcluster --skip-systemctl-redirect VERSION main stop -m
fast`, then `start`, always restarted in a `finally`): never run it while anything else uses that
server.  A fresh PostgreSQL database (BFD_TEST_POSTGRES_URL, default
postgresql+psycopg://postgres@127.0.0.1:5432/test) with the small CI set behind one `bfd serve` with
BFD_DATABASE_TIMEOUT_S=2; clients ask GET /v1/bridges, optimal-damping and /healthz without pause
while the server is stopped.  Measures the answers during the outage (status codes, the slowest,
whether every 503 says why), any 500, and the time from the database's start to the first 200 of
GET /v1/bridges.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _faults_common import ADMIN, TRUCK, Call, Outcome, run_clients

# isort: split

import os
import random
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import httpx

from tests.support.databases import PG_URL, drop_postgres_database, fresh_postgres_database, migrated
from tests.support.seeding import seed_small_set
from tests.support.servers import LiveServer, healthy_within

OUTAGE_S = 5.0


def pg_cluster(action: str, *extra: str) -> subprocess.CompletedProcess:
    """``pg_ctlcluster --skip-systemctl-redirect $(ls /etc/postgresql) main ACTION``."""
    versions = sorted(os.listdir("/etc/postgresql"))
    if len(versions) != 1:
        raise RuntimeError(f"expected one PostgreSQL version in /etc/postgresql, found {versions}")
    command = ["pg_ctlcluster", "--skip-systemctl-redirect", versions[0], "main", action, *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


def pg_address(url: str) -> tuple[str, int]:
    from sqlalchemy.engine import make_url

    u = make_url(url)
    return u.host or "127.0.0.1", u.port or 5432


def pg_ready(url: str) -> bool:
    host, port = pg_address(url)
    return subprocess.run(["pg_isready", "-q", "-h", host, "-p", str(port)], timeout=30).returncode == 0


def check_local_cluster(url: str) -> None:
    """Refuse to stop a server that is not the one the test URL names (a local cluster "main" on
    the URL's port)."""
    host, port = pg_address(url)
    versions = sorted(os.listdir("/etc/postgresql"))
    listing = subprocess.run(["pg_lsclusters", "-h"], capture_output=True, text=True, timeout=30).stdout
    ports = {
        int(f[2]) for f in (line.split() for line in listing.splitlines()) if f[:2] == [versions[0], "main"]
    }
    if host not in ("127.0.0.1", "localhost", "::1") or ports != {port}:
        raise RuntimeError(f"{host}:{port} is not the local cluster {versions} main (port {ports})")


def ensure_pg_up(url: str, timeout_s: float = 60.0) -> bool:
    """PostgreSQL accepting connections again, starting it if need be."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pg_ready(url):
            return True
        result = pg_cluster("start")
        if result.returncode and "already running" not in result.stderr:
            print(f"  pg_ctlcluster start: {result.returncode} {result.stderr.strip()}", flush=True)
        time.sleep(1)
    return pg_ready(url)


def said_why(kind: str, r: httpx.Response) -> bool:
    """A 503 that says the database is away (and when to come back), as tests/test_faults.py expects."""
    try:
        body = r.json()
    except ValueError:
        return False
    if kind == "healthz":
        return body == {"status": "degraded", "database": "unreachable"}
    return "database is not reachable" in str(body.get("detail")) and bool(r.headers.get("Retry-After"))


def run(tmp: Path) -> Outcome:
    """Run the fault with its logs in ``tmp``; the summary row."""
    out = Outcome(f"PostgreSQL server stopped for {OUTAGE_S:.0f} s")
    print(f"\n## 3. the PostgreSQL server stopped for {OUTAGE_S:.0f} s under load", flush=True)
    check_local_cluster(PG_URL)
    url = fresh_postgres_database()
    server: LiveServer | None = None
    stop: threading.Event | None = None
    threads: list[threading.Thread] = []
    calls: list[Call] = []
    marks: dict[str, float] = {}
    stopped = False
    try:
        bridge_id = seed_small_set(migrated(url))
        server = LiveServer(url, tmp / "pg-server.log", BFD_DATABASE_TIMEOUT_S="2", BFD_RATE_LIMIT_PER_S="0")
        server.start(wait=False)
        if not healthy_within(server.base, 60, interval_s=0.02):
            raise RuntimeError(f"server did not start: {server.log()[-3000:]}")
        key = httpx.post(f"{server.base}/v1/api-keys", headers=ADMIN, json={"name": "faults"}, timeout=30)
        client = {"X-API-Key": key.json()["key"]}
        targets = {
            "bridges": ("GET", f"{server.base}/v1/bridges"),
            "optimal": ("POST", f"{server.base}/v1/bridges/{bridge_id}/optimal-damping"),
            "healthz": ("GET", f"{server.base}/healthz"),
        }

        def ask(kind: str, seed: int) -> Callable[[threading.Event], None]:
            method, target = targets[kind]

            def loop(stop: threading.Event) -> None:
                rng = random.Random(seed)
                with httpx.Client(headers=client, timeout=30) as http:
                    while not stop.is_set():
                        body = (
                            {"vehicle_id": TRUCK, "speed_kmh": rng.uniform(80, 82)}
                            if method == "POST"
                            else None
                        )
                        t0 = time.monotonic()
                        try:
                            r = http.request(method, target, json=body)
                        except httpx.HTTPError as exc:
                            calls.append(Call(t0, time.monotonic(), kind, type(exc).__name__))
                            time.sleep(0.1)
                            continue
                        clear = r.status_code != 503 or said_why(kind, r)
                        calls.append(Call(t0, time.monotonic(), kind, r.status_code, clear))
                        time.sleep(0.02)

            return loop

        kinds = ("bridges", "bridges", "optimal", "optimal", "healthz")
        stop, threads = run_clients([ask(kind, k) for k, kind in enumerate(kinds)])
        time.sleep(3)
        try:
            marks["stop"] = time.monotonic()
            stopped = True
            result = pg_cluster("stop", "-m", "fast")
            marks["stopped"] = time.monotonic()
            out.must(
                result.returncode == 0, f"pg_ctlcluster stop: {result.returncode} {result.stderr.strip()}"
            )
            print(
                f"PostgreSQL stopped (`stop -m fast` took {marks['stopped'] - marks['stop']:.2f} s)",
                flush=True,
            )
            time.sleep(OUTAGE_S)
        finally:  # whatever happened above: the server is started again
            marks["start"] = time.monotonic()
            result = pg_cluster("start")
            marks["started"] = time.monotonic()
            if result.returncode:
                print(f"  pg_ctlcluster start: {result.returncode} {result.stderr.strip()}", flush=True)
        print(f"PostgreSQL started (`start` took {marks['started'] - marks['start']:.2f} s)", flush=True)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(
            c.kind == "bridges" and c.status == 200 and c.t0 >= marks["stopped"] for c in list(calls)
        ):
            time.sleep(0.05)
        time.sleep(2)
    finally:
        if stop is not None:
            stop.set()
            for t in threads:
                t.join(timeout=60)
        up = ensure_pg_up(url) if stopped else pg_ready(url)
        print(f"PostgreSQL up at the end: {'yes' if up else 'NO'}", flush=True)
        out.must(up, "PostgreSQL is not up at the end")
        try:
            if server is not None:
                server.stop()
        finally:
            try:
                drop_postgres_database(url)
            except Exception as exc:
                print(f"  could not drop the test database: {exc}", flush=True)

    # the outage: from `stop` issued to the first GET /v1/bridges 200 after the database's start
    back = [c.t1 for c in calls if c.kind == "bridges" and c.status == 200 and c.t0 >= marks["stopped"]]
    end = min(back) if back else float("inf")
    until = max(end, marks["started"])
    during = [c for c in calls if marks["stop"] <= c.t1 and c.t0 <= until]
    by_kind = {k: dict(Counter(str(c.status) for c in during if c.kind == k)) for k in targets}
    slowest = max((c.t1 - c.t0 for c in during), default=float("nan"))
    errors500 = [c for c in calls if isinstance(c.status, int) and c.status >= 500 and c.status != 503]
    transport = [c for c in calls if isinstance(c.status, str)]
    unclear = [c for c in calls if c.status == 503 and not c.clear]
    other = [c for c in calls if isinstance(c.status, int) and c.status not in (200, 503) and c.status < 500]
    outside = [c for c in calls if c.status != 200 and not (marks["stop"] <= c.t1 and c.t0 <= until)]
    n503 = sum(c.status == 503 for c in during)
    print(
        f"requests tried {len(calls)}; during the outage (stop to the first 200 after the start) "
        f"{len(during)}: {by_kind}\n"
        f"slowest answer during the outage {slowest:.2f} s; 5xx other than 503: {len(errors500)}; "
        f"transport errors {len(transport)}; 503s without a clear body {len(unclear)}; "
        f"errors outside the outage {len(outside)}",
        flush=True,
    )
    if back:
        print(
            f"first GET /v1/bridges 200 again {end - marks['start']:.2f} s after `start` was issued "
            f"(the command itself took {marks['started'] - marks['start']:.2f} s: the server accepts "
            "connections before it returns)",
            flush=True,
        )
    out.must(n503 > 0, "no 503 during the outage: was the database really stopped?")
    out.must(slowest <= 4.0, f"slowest answer during the outage {slowest:.2f} s (a hang, not a quick 503)")
    out.must(
        not errors500, f"{len(errors500)} answers 5xx other than 503: {Counter(c.status for c in errors500)}"
    )
    out.must(not transport, f"{len(transport)} transport errors (the API itself must stay up)")
    out.must(not unclear, f"{len(unclear)} 503s without the database message")
    out.must(not other, f"unexpected statuses {Counter(c.status for c in other)}")
    out.must(not outside, f"{len(outside)} errors outside the outage (before the stop or after recovery)")
    out.must(bool(back), "GET /v1/bridges did not answer 200 within 30 s of the database's start")
    out.injected = f"1 x `pg_ctlcluster stop -m fast`, {OUTAGE_S:.0f} s, `start`"
    out.survived = f"1/1: 200 again {end - marks['start']:.2f} s after `start` was issued" if back else "0/1"
    out.requests = f"{len(calls)} ({len(during)} during the outage)"
    out.errors = (
        f"{n503} x 503 during the outage (slowest answer {slowest:.2f} s), {len(errors500)} x 500 "
        f"(or other 5xx), {len(transport)} transport errors, "
        f"{len(outside)} outside the outage"
    )
    out.data_lost = "none (reads only)"
    return out
