"""Fault 2 of benchmarks/faults.py: the API killed (SIGKILL of the uvicorn master) and restarted
under load.

The api_load.py database (default set, class-B profile) behind `bfd serve --workers 2` (no rate
limit); 16 client threads ask optimal-damping at random speeds over 60-120 km/h and one thread
uploads a profile (x from -50 m to 11 m) every 0.2 s, for `--seconds`; every 15 s the uvicorn master
gets SIGKILL and the server is started again.  Its worker processes must stop by themselves
(app.api.main.create_supervised_app; before it they outlived the master, kept the port, and a new
`bfd serve` exited with "[Errno 98] Address already in use"); any still alive after 5 s are
reported, counted as a failure and killed with the process group.  Clients back off 0.1 s after a
transport error.  Measures requests, 200s, errors and whether they all fall in a down window (kill
to healthy), 5xx, acknowledged uploads missing from the database afterwards, downtime per restart.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _faults_common import (
    ADMIN,
    TRUCK,
    Call,
    Outcome,
    group_members,
    kill_group,
    run_clients,
    spawn,
    stop_group,
)

# isort: split

import hashlib
import random
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
from _common import percentile
from api_load import build_database
from sqlalchemy import select

from app.physics.synthesis import synthesize_profile
from app.store.db import session_scope
from app.store.tables import ProfileRow
from tests.support.servers import LiveServer, healthy_within

RESTART_EVERY_S = 15.0
QUERY_THREADS = 16
UPLOAD_EVERY_S = 0.2
# a request is in a down window if it overlaps [kill - margin, healthy + margin] (as tests/test_faults.py)
MARGIN_S = 0.05


def describe(pid: int) -> str:
    """What a process is, from its command line (a uvicorn worker is a multiprocessing spawn)."""
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return "(gone)"
    if "spawn_main" in command:
        return "(uvicorn worker)"
    if "resource_tracker" in command:
        return "(multiprocessing resource tracker)"
    return f"({command[:60]})"


class GroupServer(LiveServer):
    """``bfd serve --workers N`` in a process group of its own, so that its worker processes can be
    found (and killed) if they outlive the master."""

    def __init__(self, db_url: str, log_path: Path, workers: int, **env: str) -> None:
        super().__init__(db_url, log_path, workers=workers, **env)

    def start(self, wait: bool = True) -> "GroupServer":
        command = [sys.executable, "-m", "app.cli", "serve", "--workers", str(self.workers)]
        self.process = spawn(command, self.env, self.log_path)
        if wait and not self.healthy_within(60):
            raise RuntimeError(f"server did not start: {self.log()[-3000:]}")
        return self

    def healthy_within(self, timeout_s: float) -> bool:
        """Whether /healthz answers 200 within the time (LiveServer.wait_healthy would call pytest.fail)."""
        return healthy_within(self.base, timeout_s, interval_s=0.02)

    def kill_master(self) -> tuple[list[str], str, float]:
        """SIGKILL of the uvicorn master alone.  The workers should stop by themselves (they watch
        their parent); returns those still alive 5 s later (then killed with the process group),
        what /healthz answered 0.3 s after the kill, and how long the workers took to go."""
        assert self.process is not None
        pgid = self.process.pid
        killed = time.monotonic()
        self.process.kill()
        self.process.wait(timeout=10)
        time.sleep(0.3)
        answer = "-"
        try:
            answer = str(httpx.get(f"{self.base}/healthz", timeout=1).status_code)
        except httpx.TransportError as exc:
            answer = type(exc).__name__
        while group_members(pgid) and time.monotonic() - killed < 5.0:
            time.sleep(0.05)
        gone_s = time.monotonic() - killed
        orphans = [f"{pid} {describe(pid)}" for pid in group_members(pgid)]
        if orphans:
            kill_group(pgid)
        self.process = None
        return orphans, answer, gone_s

    def stop(self, signal_number: int | None = None, timeout_s: float = 30.0) -> None:
        """SIGTERM to the group (a clean stop), then SIGKILL for whatever is left of it."""
        if self.process is not None:
            stop_group(self.process, timeout_s)
            self.process = None


def run(tmp: Path, seconds: float) -> Outcome:
    """Run the fault for ``seconds`` with its database and logs in ``tmp``; the summary row."""
    out = Outcome("API (`bfd serve --workers 2`) SIGKILL + restart under load")
    print(
        f"\n## 2. the API killed (SIGKILL) and restarted every {RESTART_EVERY_S:.0f} s under load "
        f"for {seconds:.0f} s",
        flush=True,
    )
    url = f"sqlite:///{tmp / 'api.sqlite3'}"
    t = time.perf_counter()
    bridge_id = build_database(url)
    print(f"database with the default set: {time.perf_counter() - t:.1f} s", flush=True)
    server = GroupServer(url, tmp / "api-server.log", workers=2, BFD_RATE_LIMIT_PER_S="0").start()
    key = httpx.post(f"{server.base}/v1/api-keys", headers=ADMIN, json={"name": "faults"}, timeout=30)
    client = {"X-API-Key": key.json()["key"]}
    opt = f"{server.base}/v1/bridges/{bridge_id}/optimal-damping"
    put = f"{server.base}/v1/bridges/{bridge_id}/profile"
    # profiles to upload in turn, each over x = -50 .. 11 m; what is stored must be these float64s
    variants = [synthesize_profile(61.0, roughness="B", seed=100 + k, x0_m=-50.0) for k in range(8)]
    bodies = [{"x0_m": p.x0_m, "dx_m": p.dx_m, "elevation_m": p.elevation_m.tolist()} for p in variants]
    digests = [
        hashlib.sha256(np.ascontiguousarray(p.elevation_m, "<f8").tobytes()).hexdigest() for p in variants
    ]
    calls: list[Call] = []
    acknowledged: list[tuple[int, str]] = []  # (version, sha256 of the elevations sent)

    def query(seed: int) -> Callable[[threading.Event], None]:
        def loop(stop: threading.Event) -> None:
            rng = random.Random(seed)
            with httpx.Client(headers=client, timeout=60) as http:
                while not stop.is_set():
                    t0 = time.monotonic()
                    try:
                        r = http.post(opt, json={"vehicle_id": TRUCK, "speed_kmh": rng.uniform(60, 120)})
                        calls.append(Call(t0, time.monotonic(), "query", r.status_code))
                    except httpx.HTTPError as exc:
                        calls.append(Call(t0, time.monotonic(), "query", type(exc).__name__))
                        time.sleep(0.1)  # a client backs off a little while the server is away

        return loop

    def upload(stop: threading.Event) -> None:
        k = 0
        with httpx.Client(headers=ADMIN, timeout=60) as http:
            while not stop.is_set():
                t0 = time.monotonic()
                try:
                    r = http.put(put, json=bodies[k % len(bodies)])
                    calls.append(Call(t0, time.monotonic(), "upload", r.status_code))
                    if r.status_code == 200:
                        acknowledged.append((r.json()["version"], digests[k % len(bodies)]))
                except httpx.HTTPError as exc:
                    calls.append(Call(t0, time.monotonic(), "upload", type(exc).__name__))
                k += 1
                time.sleep(UPLOAD_EVERY_S)

    restarts: list[dict] = []
    t_begin = time.monotonic()
    stop, threads = run_clients([query(s) for s in range(QUERY_THREADS)] + [upload])
    try:
        k = 1
        while k * RESTART_EVERY_S <= seconds - 10:
            time.sleep(max(0.0, t_begin + k * RESTART_EVERY_S - time.monotonic()))
            t_kill = time.monotonic()
            orphans, answer, gone_s = server.kill_master()
            server.start(wait=False)
            healthy = server.healthy_within(60)
            restarts.append({"kill": t_kill, "up": time.monotonic(), "orphans": orphans, "answer": answer})
            print(
                f"restart #{k} at {t_kill - t_begin:.1f} s: master killed (/healthz 0.3 s later: {answer}); "
                + (
                    f"workers still alive after 5 s, killed with the group: {', '.join(orphans)}"
                    if orphans
                    else f"its workers stopped by themselves within {gone_s:.2f} s"
                )
                + f"; healthy again after {restarts[-1]['up'] - t_kill:.2f} s",
                flush=True,
            )
            if not out.must(healthy, f"restart #{k}: not healthy within 60 s: {server.log()[-2000:]}"):
                break
            k += 1
        time.sleep(max(0.0, t_begin + seconds - time.monotonic()))
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=90)
        server.stop()

    spans = [(r["kill"] - MARGIN_S, r["up"] + MARGIN_S) for r in restarts]

    def down(c: Call) -> bool:
        return any(a <= c.t1 and c.t0 <= b for a, b in spans)

    failures = [c for c in calls if c.status != 200]
    outside = [c for c in failures if not down(c)]
    five = [c for c in calls if isinstance(c.status, int) and c.status >= 500]
    queries = [c for c in calls if c.kind == "query"]
    uploads = [c for c in calls if c.kind == "upload"]
    ok_latency = [c.t1 - c.t0 for c in queries if c.status == 200 and not down(c)]
    survived = 0
    for j, r in enumerate(restarts):
        until = restarts[j + 1]["kill"] if j + 1 < len(restarts) else float("inf")
        served = [c.t1 for c in queries if c.status == 200 and r["up"] <= c.t0 < until]
        if served:
            survived += 1
            print(
                f"restart #{j + 1}: first optimal-damping 200 {min(served) - r['up']:.2f} s after healthy "
                f"(each new process loads the set once)"
            )
    with session_scope(url) as session:
        stored = {
            v: hashlib.sha256(e).hexdigest()
            for v, e in session.execute(
                select(ProfileRow.version, ProfileRow.elevation).where(ProfileRow.bridge_id == bridge_id)
            )
        }
    lost = [v for v, digest in acknowledged if stored.get(v) != digest]
    unanswered = len(stored) - 1 - len(acknowledged)  # stored, but the answer never reached the client
    kinds = Counter(str(c.status) for c in failures)
    downtimes = ", ".join(f"{r['up'] - r['kill']:.2f}" for r in restarts)
    print(
        f"requests tried {len(calls)} ({len(queries)} optimal-damping, {len(uploads)} uploads); "
        f"200: {sum(c.status == 200 for c in calls)}; errors {len(failures)} ({dict(kinds) or 'none'}), "
        f"outside the down windows {len(outside)}; 5xx {len(five)}\n"
        f"optimal-damping outside the down windows: p50 {1000 * percentile(ok_latency, 50):.1f} ms, "
        f"p99 {1000 * percentile(ok_latency, 99):.1f} ms, {len(ok_latency) / seconds:.0f} answers/s over "
        f"the run\n"
        f"uploads acknowledged {len(acknowledged)}, missing or different in the database afterwards "
        f"{len(lost)}; stored without an answer (in flight at a kill) {unanswered}\n"
        f"restarts injected {len(restarts)}, survived {survived}; downtime (kill to healthy) per restart: "
        f"{downtimes} s",
        flush=True,
    )
    for c in outside[:10]:
        print(
            f"  error outside the down windows: {c.kind} {c.status} "
            f"at {c.t0 - t_begin:.2f}-{c.t1 - t_begin:.2f} s"
        )
    out.must(not outside, f"{len(outside)} errors outside the down windows")
    out.must(not five, f"{len(five)} 5xx answers")
    out.must(not lost, f"acknowledged uploads lost: versions {lost[:20]}")
    out.must(bool(restarts), "no restart injected: --seconds must be at least 25")
    out.must(survived == len(restarts), f"{survived} of {len(restarts)} restarts served again")
    orphaned = sum(bool(r["orphans"]) for r in restarts)
    out.must(not orphaned, f"worker processes outlived the master {orphaned} times")
    out.injected = (
        f"{len(restarts)} x SIGKILL of the master + restart (its workers stopped by themselves "
        f"{len(restarts) - orphaned}/{len(restarts)} times)"
    )
    out.survived = f"{survived}/{len(restarts)}; down {downtimes} s"
    out.requests = f"{len(calls)} ({len(queries)} queries, {len(uploads)} uploads)"
    named = ", ".join(f"{k} {v}" for k, v in kinds.items()) or "none"
    out.errors = f"{len(failures)} ({named}): {len(outside)} outside the down windows, {len(five)} 5xx"
    out.data_lost = f"{len(lost)} of {len(acknowledged)} acknowledged uploads"
    return out
