"""Concurrency, on a live server: clients query while the bridge's profile is replaced
and a wider precompute of the same bridge and vehicle completes; every answer is recomputed
offline from the profile version and the set it names, so an answer mixing two versions or a
half-finished set would not match.  Admins racing to start one precompute get one job.

Nothing here sleeps for a set time: the live test polls for what it needs to have seen, and the
lookups' lifetime (`LOOKUP_TTL_S`) is checked in-process on a clock the test moves."""

import random
import threading
import time

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.api.main import create_app
from app.physics.dae import dae_curve
from app.physics.responses import ResponseGrid
from app.physics.synthesis import synthesize_profile
from app.service.catalog import add_profile
from app.service.precompute import request_precompute
from app.service.queries import LOOKUP_TTL_S
from app.settings import Settings
from app.store.cache import TtlCache
from app.store.db import session_scope
from app.store.rows import profile_physics
from app.store.sets import load_response_set
from app.store.tables import Job, ProfileRow
from tests.support.seeding import run_jobs, seed_small_set
from tests.support.servers import LIVE_ADMIN, LiveServer, wait_until
from workers.runner import run

ADMIN = {"X-API-Key": LIVE_ADMIN}
TRUCK = "harris2007-5axle"
WIDER = {"vehicle_id": TRUCK, "speed_kmh": {"min": 79, "max": 83}, "approach_m": 10, "n_speeds": 5}


def test_answers_come_from_one_profile_version_and_one_complete_set(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    server = LiveServer(db_url, tmp_path / "server.log", BFD_RATE_LIMIT_PER_S="0").start()
    opt = f"{server.base}/v1/bridges/{bridge_id}/optimal-damping"
    answers: list[tuple[float, float, dict, int]] = []  # (sent at, speed, body, client)
    errors: list[str] = []
    stop = threading.Event()

    uncovered: list[float] = []  # when a speed only the new set covers was refused (409)

    def query(seed, low, high):
        rng = random.Random(seed)
        with httpx.Client(timeout=20) as http:
            while not stop.is_set():
                speed = round(rng.uniform(low, high), 3)
                t0 = time.monotonic()
                r = http.post(opt, headers=ADMIN, json={"vehicle_id": TRUCK, "speed_kmh": speed})
                if r.status_code == 200:
                    answers.append((t0, speed, r.json(), seed))
                elif r.status_code == 409 and low > 82.0:
                    uncovered.append(t0)
                else:
                    errors.append(f"{r.status_code} {r.text[:200]}")

    def every_client_answered(after: float) -> bool:
        assert not errors, errors[:5]
        return {a[3] for a in answers if a[0] > after} >= set(range(len(ranges)))

    # three clients within both sets' speeds, one at speeds only the new, wider set covers: a
    # half-finished set would answer them (or fail them with a 422) before it is complete
    ranges = [(80.2, 81.8)] * 3 + [(82.2, 82.8)]
    threads = [threading.Thread(target=query, args=(k, *r)) for k, r in enumerate(ranges)]
    for t in threads:
        t.start()
    try:
        # the old version and set answered every in-range client; the new set's speeds are refused
        wait_until(
            lambda: {a[3] for a in answers} >= {0, 1, 2} and uncovered, what="answers before the upload"
        )
        new = synthesize_profile(22.0, roughness="C", seed=77, x0_m=-11.0)
        put = httpx.put(
            f"{server.base}/v1/bridges/{bridge_id}/profile",
            headers=ADMIN,
            json={"x0_m": new.x0_m, "dx_m": new.dx_m, "elevation_m": new.elevation_m.tolist()},
        )
        assert put.status_code == 200 and put.json()["version"] == 2
        job = httpx.post(f"{server.base}/v1/bridges/{bridge_id}/precompute", headers=ADMIN, json=WIDER).json()
        # the worker stores block after block while the queries go on
        run_jobs(db_url, threads=1)
        completed_at = time.monotonic()
        # every client, the one beyond the old set's speeds too, has an answer it sent past the
        # lifetime in which a process may still answer from the older set (plus a margin)
        fresh_after = completed_at + LOOKUP_TTL_S + 0.5
        wait_until(lambda: every_client_answered(fresh_after), what="answers past the lookup lifetime")
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)
        server.stop()
    assert not errors, errors[:5]
    with session_scope(db_url) as session:
        new_set = session.get(Job, job["job_id"]).set_id
        profiles = {
            r.version: profile_physics(r)
            for r in session.scalars(select(ProfileRow).where(ProfileRow.bridge_id == bridge_id))
        }
        sets = {
            s: load_response_set(session=session, set_id=s)
            for s in {a[2]["response_set_id"] for a in answers}
        }
    used = {(a[2]["profile_version"], a[2]["response_set_id"]) for a in answers}
    assert {v for v, _ in used} == {1, 2} and new_set in {s for _, s in used} and len(sets) == 2, used
    # a request is handled after it is sent, so one sent past the lifetime was answered afresh
    late = [a for a in answers if a[0] > fresh_after]
    assert late and all(a[2]["response_set_id"] == new_set and a[2]["profile_version"] == 2 for a in late)
    # outside the old set: refused until the new set was complete, answered from it after
    assert uncovered and max(uncovered) < fresh_after
    beyond = [a for a in answers if a[1] > 82.0]
    assert any(a[0] > fresh_after for a in beyond)
    assert all(a[2]["response_set_id"] == new_set for a in beyond)
    # every answer is what its profile version and its set give (to float32 rounding: the block
    # store keeps the fine rows int16 with their scale in the query's vector), and not what the
    # other version gives
    for _, speed, body, _ in answers:
        rs = sets[body["response_set_id"]]
        expected = dae_curve(rs, profiles[body["profile_version"]], speed)
        other = dae_curve(rs, profiles[3 - body["profile_version"]], speed)
        assert np.abs(other.dae - expected.dae).max() > 1e-3  # the tolerance below tells them apart
        assert body["damping_kns_m"] == pytest.approx(expected.optimal_damping_kns_m, abs=0.01), body
        assert body["dae"] == pytest.approx(expected.dae_optimal, rel=1e-6)
        np.testing.assert_allclose(body["curve"]["dae"], expected.dae, rtol=1e-6, atol=0)


class FakeClock:
    def __init__(self, now: float = 1000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_a_lookup_lives_its_lifetime_from_before_its_load():
    clock = FakeClock()
    cache = TtlCache(2.0, clock=clock)
    loads: list[int] = []

    def slow_load():  # the answer is read at the start; the load takes 1.5 s
        loads.append(len(loads))
        clock.now += 1.5
        return len(loads)

    assert cache.get("k", slow_load) == 1
    clock.now = 1000.0 + 1.99  # 0.49 s after the load returned, 1.99 s after it began
    assert cache.get("k", slow_load) == 1 and loads == [0]
    clock.now = 1000.0 + 2.0  # never older than its lifetime: loaded again
    assert cache.get("k", slow_load) == 2 and loads == [0, 1]
    cache.forget("k")
    assert cache.get("k", slow_load) == 3


NEWER_GRID = ResponseGrid(speed_min_kmh=79.0, speed_max_kmh=83.0, n_speeds=3, n_dampings=3, approach_m=10.0)


def test_another_process_uses_a_new_version_and_set_within_the_lookup_lifetime(db_url, dask_client):
    """What the live test checks with real time, on the lookups' clock moved by hand: an API process
    that did not make the change answers from what it looked up until `LOOKUP_TTL_S` is over, and
    from the newest profile version and set at once after."""
    bridge_id = seed_small_set(db_url)
    settings = Settings(database_url=db_url, admin_api_key=LIVE_ADMIN, rate_limit_per_s=0, worker_poll_s=0.05)
    clock = FakeClock()
    with TestClient(create_app(settings)) as api:
        api.app.state.caches.lookups.clock = clock
        opt = f"/v1/bridges/{bridge_id}/optimal-damping"

        def ask(speed):
            r = api.post(opt, headers=ADMIN, json={"vehicle_id": TRUCK, "speed_kmh": speed})
            assert r.status_code == 200, r.text
            return r.json()["response_set_id"], r.json()["profile_version"]

        old_set, _ = ask(81.0)
        # elsewhere: a new profile version is stored and a wider set completes
        with session_scope(db_url) as session:
            new = synthesize_profile(22.0, roughness="C", seed=77, x0_m=-11.0)
            assert add_profile(session=session, bridge_id=bridge_id, profile=new, source="json").version == 2
            job = request_precompute(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, grid=NEWER_GRID)
            new_set = job.set_id
        run(settings, client=dask_client, until_idle=True)
        clock.now += LOOKUP_TTL_S - 0.01
        assert ask(81.0) == (old_set, 1)  # within the lifetime: from its lookups (what they are for)
        clock.now += 0.02
        assert ask(81.0) == (new_set, 2)  # past it: the newest, at once
        assert ask(82.5) == (new_set, 2)


def test_a_server_that_ignores_sigterm_is_killed_and_its_port_freed(tmp_path):
    import signal
    import socket
    import subprocess
    import sys

    server = LiveServer("sqlite:///unused", tmp_path / "server.log")
    stubborn = (
        "import signal, socket, time\n"
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        f"s = socket.socket(); s.bind(('127.0.0.1', {server.port})); s.listen()\n"
        "print('listening', flush=True)\n"
        "time.sleep(600)\n"
    )
    server._log = open(server.log_path, "ab")
    server.process = subprocess.Popen(
        [sys.executable, "-c", stubborn], stdout=server._log, stderr=server._log, start_new_session=True
    )
    process = server.process
    wait_until(lambda: "listening" in server.log(), what="the stubborn server's listen")
    server.stop(timeout_s=0.5)
    assert process.returncode == -signal.SIGKILL and server.process is None
    with socket.socket() as s:
        s.bind(("127.0.0.1", server.port))  # free again


def test_admins_racing_to_start_one_precompute_get_one_job(live):
    server, bridge_id = live
    barrier = threading.Barrier(8, timeout=20)
    job_ids: list[str] = []

    def start():
        with httpx.Client(timeout=20) as http:
            barrier.wait()
            r = http.post(f"{server.base}/v1/bridges/{bridge_id}/precompute", headers=ADMIN, json=WIDER)
            assert r.status_code == 202, r.text
            job_ids.append(r.json()["job_id"])

    threads = [threading.Thread(target=start) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert len(job_ids) == 8 and len(set(job_ids)) == 1
    with session_scope(server.db_url) as session:
        assert session.scalar(select(func.count(Job.id)).where(Job.state == "queued")) == 1


# subprocess.run calls known to lack a timeout, in files another change owns: (file, count)
KNOWN_WITHOUT_TIMEOUT: dict[str, int] = {}


def test_every_subprocess_run_in_the_tests_has_a_timeout():
    """A hung child must fail its test, not the whole run.  (Popen: each is waited for with a
    timeout and killed after it, see LiveServer.stop and test_faults.)"""
    import ast
    from collections import Counter
    from pathlib import Path

    missing: Counter = Counter()
    for path in sorted(Path(__file__).parent.rglob("*.py")):  # tests/support too
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "subprocess"
                and node.func.attr in ("run", "call", "check_call", "check_output")
                and "timeout" not in {k.arg for k in node.keywords}
            ):
                missing[path.name] += 1
    assert all(n <= KNOWN_WITHOUT_TIMEOUT.get(name, 0) for name, n in missing.items()), missing
