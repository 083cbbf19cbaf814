"""Faults, each injected for real: `kill -9` of a worker in the middle of a job, the API
killed and restarted under load, the database cut off (PostgreSQL, behind a TCP proxy the test
controls) and a stored response set corrupted.  Nothing acknowledged is lost; errors are seen only
while something is down; a corrupted set is refused, withdrawn and never used."""

import logging
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from app.api.main import create_app
from app.formats.inputs import BridgeIn
from app.physics.beam import Bridge
from app.physics.presets import build_vehicle
from app.physics.response_codec import encode_block
from app.physics.responses import ResponseGrid, compute_block
from app.physics.synthesis import synthesize_profile
from app.service.catalog import create_bridge
from app.service.precompute import request_precompute
from app.settings import Settings
from app.store.db import session_scope
from app.store.tables import BridgeRow, Job, ProfileRow, ResponseBlockRecord, ResponseSetRecord
from tests.support.databases import drop_postgres_database, fresh_postgres_database, migrated
from tests.support.seeding import live_grid, seed_small_set, seeded_profile_body
from tests.support.servers import LIVE_ADMIN, LiveServer, wait_until

ADMIN = {"X-API-Key": LIVE_ADMIN}
TRUCK = "harris2007-5axle"
ASK = {"vehicle_id": TRUCK, "speed_kmh": 81.0}


# ---- kill -9 of the worker -------------------------------------------------------------------

# big enough blocks (the default approach and dampings) that the kill lands mid-job
KILL_GRID = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=85.0, n_speeds=6)


def _stored_blocks(url, set_id):
    with session_scope(url) as session:
        return {
            r.speed_index: r.data
            for r in session.scalars(select(ResponseBlockRecord).where(ResponseBlockRecord.set_id == set_id))
        }


def _worker(url, tmp_path, name):
    env = {
        **os.environ,
        "BFD_DATABASE_URL": url,
        "BFD_DASK_WORKERS": "1",
        "BFD_JOB_LEASE_S": "2",
        "BFD_WORKER_POLL_S": "0.1",
    }
    log = open(tmp_path / f"{name}.log", "wb")  # kept open for the process's life
    # its own process group: kill -9 takes the Dask processes with it, as a crashed host would
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", "worker"], env=env, stdout=log, stderr=log, start_new_session=True
    )


def test_worker_killed_mid_job_resumes_to_a_byte_identical_set(db_url, tmp_path):
    with session_scope(db_url) as session:
        bridge_id = create_bridge(
            session=session,
            data=BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0),
        ).id
        job = request_precompute(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, grid=KILL_GRID)
        job_id, set_id = job.id, job.set_id
    first = _worker(db_url, tmp_path, "first")
    try:
        deadline = time.monotonic() + 120
        while len(_stored_blocks(db_url, set_id)) < 2:
            assert time.monotonic() < deadline and first.poll() is None, (tmp_path / "first.log").read_text()
            time.sleep(0.02)
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(timeout=10)
    before = _stored_blocks(db_url, set_id)
    assert 2 <= len(before) < KILL_GRID.n_speeds, "the kill must land in the middle of the job"

    second = _worker(db_url, tmp_path, "second")
    try:
        while True:
            with session_scope(db_url) as session:
                state = session.get(Job, job_id).state
                attempts = session.get(Job, job_id).attempts
            if state in ("done", "failed"):
                break
            assert time.monotonic() < deadline and second.poll() is None, (
                tmp_path / "second.log"
            ).read_text()
            time.sleep(0.1)
    finally:
        os.killpg(second.pid, signal.SIGTERM)
        try:
            second.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(second.pid, signal.SIGKILL)
    assert (state, attempts) == ("done", 2)
    # the restarted worker computed the missing blocks only, and stored none twice
    log = (tmp_path / "second.log").read_text()
    planned = re.search(rf"job {job_id}: (\d+) blocks to compute", log)
    assert planned and int(planned[1]) == KILL_GRID.n_speeds - len(before), log
    assert not any(f"block {i} stored" in log for i in before), log
    with session_scope(db_url) as session:
        rows = session.scalar(
            select(func.count(ResponseBlockRecord.id)).where(ResponseBlockRecord.set_id == set_id)
        )
    assert rows == KILL_GRID.n_speeds
    after = _stored_blocks(db_url, set_id)
    assert all(after[i] == data for i, data in before.items())
    # the same bytes as an uninterrupted computation in this process
    truck, bridge = build_vehicle(TRUCK), Bridge()
    expected = [encode_block(compute_block(truck, bridge, KILL_GRID, i)) for i in range(KILL_GRID.n_speeds)]
    assert [after[i] for i in range(KILL_GRID.n_speeds)] == expected


# ---- the API killed and restarted under load --------------------------------------------------


def test_api_restarted_under_load_loses_nothing(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    server = LiveServer(db_url, tmp_path / "server.log", BFD_RATE_LIMIT_PER_S="0").start()
    opt = f"{server.base}/v1/bridges/{bridge_id}/optimal-damping"
    rough = synthesize_profile(22.0, roughness="C", seed=9, x0_m=-11.0)
    sent = {**ASK, "profile": {"x0_m": -11.0, "dx_m": rough.dx_m, "elevation_m": rough.elevation_m.tolist()}}
    try:
        baseline = httpx.post(opt, headers=ADMIN, json=sent, timeout=10).json()["damping_kns_m"]
    except BaseException:
        server.stop()
        raise
    outcomes: list[tuple[float, float, str, object]] = []  # (start, end, kind, status or error)
    acknowledged: list[int] = []
    stop = threading.Event()

    def query(seed):
        rng = random.Random(seed)
        with httpx.Client(timeout=10) as http:
            while not stop.is_set():
                t0 = time.monotonic()
                try:
                    r = http.post(opt, headers=ADMIN, json={**ASK, "speed_kmh": rng.uniform(80, 82)})
                    outcomes.append((t0, time.monotonic(), "query", r.status_code))
                except httpx.TransportError as exc:
                    outcomes.append((t0, time.monotonic(), "query", type(exc).__name__))
                    time.sleep(0.02)

    def upload():
        profile = {"x0_m": -11.0, "dx_m": 0.1, "elevation_m": [0.0] * 221}
        with httpx.Client(timeout=10) as http:
            while not stop.is_set():
                t0 = time.monotonic()
                try:
                    r = http.put(f"{server.base}/v1/bridges/{bridge_id}/profile", headers=ADMIN, json=profile)
                    outcomes.append((t0, time.monotonic(), "upload", r.status_code))
                    if r.status_code == 200:
                        acknowledged.append(r.json()["version"])
                except httpx.TransportError as exc:
                    outcomes.append((t0, time.monotonic(), "upload", type(exc).__name__))
                time.sleep(0.05)

    threads = [threading.Thread(target=query, args=(k,)) for k in range(3)] + [
        threading.Thread(target=upload)
    ]
    for t in threads:
        t.start()
    try:
        # under load before the kill: queries answered and uploads acknowledged
        wait_until(lambda: len(outcomes) > 50 and len(acknowledged) > 5, what="load before the kill")
        killed_at = time.monotonic()
        server.stop(signal.SIGKILL)
        server.start(wait=False)
        server.wait_healthy()
        back_at = time.monotonic()
        wait_until(
            lambda: {o[2] for o in outcomes if o[0] > back_at and o[3] == 200} == {"query", "upload"},
            what="queries and uploads served after the restart",
        )
        after = httpx.post(opt, headers=ADMIN, json=sent, timeout=10)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)
        server.stop()
    failures = [o for o in outcomes if o[3] != 200]
    assert len(outcomes) > 50 and len(acknowledged) > 5
    assert all(isinstance(o[3], str) for o in failures), failures  # transport errors only, no 5xx
    # ... and only while the server was down (a request in flight at the kill ends at the kill)
    assert all(killed_at - 0.05 <= o[1] and o[0] <= back_at + 0.05 for o in failures), failures
    assert any(o[0] > back_at and o[3] == 200 for o in outcomes)
    with session_scope(db_url) as session:
        stored = set(session.scalars(select(ProfileRow.version).where(ProfileRow.bridge_id == bridge_id)))
    assert set(acknowledged) <= stored  # every acknowledged upload is there
    assert LIVE_ADMIN not in server.log()
    assert after.status_code == 200 and after.json()["damping_kns_m"] == baseline


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry))
    return found


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_worker_processes_stop_when_their_supervisor_is_killed(tmp_path):
    url = f"sqlite:///{tmp_path / 'bfd.sqlite3'}"
    server = LiveServer(url, tmp_path / "server.log", workers=2).start()
    master = server.process.pid
    workers = _children(master)  # the uvicorn workers and multiprocessing's resource tracker
    try:
        assert len(workers) >= 2
        server.process.send_signal(signal.SIGKILL)
        server.process.wait(timeout=10)
        deadline = time.monotonic() + 60  # a bound for a slow, loaded machine: they go in ~1 s
        while any(_alive(p) for p in workers):
            assert time.monotonic() < deadline, "worker processes outlived their supervisor"
            time.sleep(0.1)
        # so a restart gets the port back
        server.process = None
        server.start()
        assert httpx.get(f"{server.base}/healthz", timeout=5).status_code == 200
    finally:
        server.stop()
        for p in workers:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


# ---- PostgreSQL cut off for a moment ----------------------------------------------------------


class Proxy:
    """A TCP proxy to PostgreSQL: ``cut()`` drops every connection and refuses new ones, as a
    stopped server does; ``restore()`` listens again on the same port."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.port = 0
        self._conns: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self.restore()

    def restore(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self.port = listener.getsockname()[1]
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            self._conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while data := a.recv(65536):
                b.sendall(data)
        except OSError:
            pass
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self) -> None:
        assert self._listener is not None
        # shutdown first: a close alone leaves the accept() of the other thread listening
        try:
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        for s in self._conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
                s.close()
            except OSError:
                pass
        self._conns.clear()


@pytest.mark.postgres
def test_database_outage_gives_503_at_once_and_recovers_by_itself(tmp_path):
    from sqlalchemy.engine import make_url

    direct = fresh_postgres_database()
    proxy = Proxy(make_url(direct).port or 5432)
    try:
        bridge_id = seed_small_set(migrated(direct))
        through = (
            make_url(direct).set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
        )
        server = LiveServer(through, tmp_path / "server.log", BFD_DATABASE_TIMEOUT_S="2").start()
        try:
            key = {
                "X-API-Key": httpx.post(f"{server.base}/v1/api-keys", headers=ADMIN, json={}).json()["key"]
            }
            opt = f"{server.base}/v1/bridges/{bridge_id}/optimal-damping"
            assert httpx.post(opt, headers=key, json=ASK, timeout=10).status_code == 200
            proxy.cut()
            seen: dict[tuple[str, int], int] = {}
            for _ in range(12):
                for method, url in (
                    ("GET", f"{server.base}/v1/bridges"),
                    ("POST", opt),
                    ("GET", f"{server.base}/healthz"),
                ):
                    t0 = time.monotonic()
                    r = httpx.request(
                        method, url, headers=key, json=ASK if method == "POST" else None, timeout=30
                    )
                    took = time.monotonic() - t0
                    # an answer, not a hang: the refused connection answers at once and the
                    # database timeout (2 s) bounds any wait, where a hang would be the client's
                    # 30 s; 15 s leaves room for a slow, loaded machine
                    assert took < 15.0, (url, took)
                    what = url.rsplit("/", 1)[-1]
                    seen[what, r.status_code] = seen.get((what, r.status_code), 0) + 1
                    # answered from memory (the set and the key are cached) or a clear 503
                    assert r.status_code in (200, 503), (url, r.status_code, r.text)
                    if r.status_code == 503:
                        body = r.json()
                        if url.endswith("/healthz"):
                            assert body == {"status": "degraded", "database": "unreachable"}
                        else:
                            assert "database is not reachable" in body["detail"] and r.headers["Retry-After"]
                time.sleep(0.25)
            # what needs the database answers 503, every time; optimal-damping may answer from memory
            assert seen.get(("bridges", 503)) == 12 and seen.get(("healthz", 503)) == 12, seen
            assert seen.get(("optimal-damping", 200), 0) + seen.get(("optimal-damping", 503), 0) == 12, seen
            proxy.restore()
            deadline = time.monotonic() + 60  # a bound for a slow, loaded machine, not a window
            with httpx.Client(timeout=10) as client:  # one client for the wait (~30 ms of CPU each)
                while client.get(f"{server.base}/v1/bridges", headers=key).status_code != 200:
                    assert time.monotonic() < deadline, "the API did not recover by itself"
                    time.sleep(0.2)
            assert httpx.post(opt, headers=key, json=ASK, timeout=10).status_code == 200
            assert httpx.get(f"{server.base}/healthz", timeout=10).json()["status"] == "ok"
            assert "Traceback" not in server.log()
        finally:
            server.stop()
    finally:
        proxy.cut()
        drop_postgres_database(direct)


# ---- a corrupted stored response set ----------------------------------------------------------


def test_corrupted_set_is_refused_withdrawn_and_never_used(db_url, caplog, dask_client, tmp_path):
    from workers.runner import run

    bridge_id = seed_small_set(db_url)
    settings = Settings(database_url=db_url, admin_api_key=LIVE_ADMIN, worker_poll_s=0.05)
    opt = f"/v1/bridges/{bridge_id}/optimal-damping"
    # the profile sent: the query reads the blocks (the stored profile's histories were made from
    # the sound blocks when the set finished, and stay sound)
    sent = {**ASK, "profile": seeded_profile_body()}
    with TestClient(create_app(settings)) as api:
        good = api.post(opt, headers=ADMIN, json=sent).json()
    with session_scope(db_url) as session:
        row = session.scalars(
            select(ResponseBlockRecord).where(
                ResponseBlockRecord.set_id == good["response_set_id"], ResponseBlockRecord.speed_index == 1
            )
        ).one()
        data = bytearray(row.data)
        data[len(data) // 2] ^= 0x40  # one flipped bit in the payload
        session.execute(
            update(ResponseBlockRecord).where(ResponseBlockRecord.id == row.id).values(data=bytes(data))
        )

    caplog.set_level(logging.ERROR)
    # a fresh process on another host: nothing cached, the block must come from the database
    elsewhere = settings.model_copy(update={"cache_dir": str(tmp_path / "other-host")})
    with TestClient(create_app(elsewhere)) as api:
        refused = api.post(opt, headers=ADMIN, json=sent)
        assert refused.status_code == 503
        assert (
            good["response_set_id"] in refused.json()["detail"] and "speed node 1" in refused.json()["detail"]
        )
        assert any(good["response_set_id"] in r.getMessage() for r in caplog.records)  # reported
        # withdrawn: never used again, and the answer says what to do
        for body in (sent, ASK):  # whatever the query reads
            again = api.post(opt, headers=ADMIN, json=body)
            assert again.status_code == 409 and again.json()["precompute"]
        with session_scope(db_url) as session:
            record = session.get(ResponseSetRecord, good["response_set_id"])
            assert record.complete is False
        # precomputing again makes a new, sound set with the same answer
        with session_scope(db_url) as session:
            request_precompute(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, grid=live_grid())
        run(settings, client=dask_client, until_idle=True)
        fixed = api.post(opt, headers=ADMIN, json=sent).json()
        assert fixed["response_set_id"] != good["response_set_id"]
        assert fixed["damping_kns_m"] == pytest.approx(good["damping_kns_m"], abs=1e-9)


# ---- a commit that fails ----------------------------------------------------------------------


def test_a_write_whose_commit_fails_is_not_acknowledged(db_url, monkeypatch):
    """201/200 means stored: the commit happens before the response, so a failing commit is a 503
    and the database keeps what it had (the restart test above could only catch this by luck)."""
    from sqlalchemy.exc import OperationalError
    from sqlalchemy.orm import Session

    from tests.support.databases import db_snapshot

    bridge_id = seed_small_set(db_url)
    with TestClient(create_app(Settings(database_url=db_url, admin_api_key=LIVE_ADMIN))) as api:
        assert api.get("/v1/bridges", headers=ADMIN).status_code == 200  # the key's role is remembered
        before = db_snapshot(db_url)

        def failing_commit(self):
            raise OperationalError("COMMIT", {}, Exception("server closed the connection"))

        monkeypatch.setattr(Session, "commit", failing_commit)
        profile = {"x0_m": -11.0, "dx_m": 0.1, "elevation_m": [0.0] * 221}
        r = api.put(f"/v1/bridges/{bridge_id}/profile", headers=ADMIN, json=profile)
        assert r.status_code == 503 and "database" in r.json()["detail"]
        r = api.post("/v1/bridges", headers=ADMIN, json={**{"span_m": 10.0}, **_PAPER_REST})
        assert r.status_code == 503
        monkeypatch.undo()
        assert db_snapshot(db_url) == before


_PAPER_REST = {"first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}


# ---- `bfd up` stopped with SIGTERM ------------------------------------------------------------


def test_bfd_up_stopped_by_sigterm_takes_its_worker_along(tmp_path):
    """uvicorn re-raises SIGTERM after its shutdown, so `bfd up` dies before any `finally`: its
    worker must stop by itself, give its job back to the queue and lose nothing."""
    from tests.support.servers import free_port

    url = f"sqlite:///{tmp_path / 'bfd.sqlite3'}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("BFD_")}
    env.update(BFD_DATABASE_URL=url, BFD_PORT=str(free_port()), BFD_DASK_WORKERS="1")
    log = open(tmp_path / "up.log", "wb")  # kept open for the process's life
    up = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "up"], env=env, cwd=tmp_path, stdout=log, stderr=log
    )
    worker = None
    try:
        deadline = time.monotonic() + 120
        while True:
            assert time.monotonic() < deadline and up.poll() is None, (tmp_path / "up.log").read_text()
            try:
                with session_scope(url) as session:
                    job = session.scalars(select(Job)).first()
                    stored = session.scalar(select(func.count(ResponseBlockRecord.id)))
                    if job is not None and job.state == "running" and stored:
                        break
            except Exception:  # the database is being created
                pass
            time.sleep(0.1)
        worker = next(p for p in _children(up.pid) if "worker" in open(f"/proc/{p}/cmdline").read())
        with session_scope(url) as session:  # what the worker had done just before the signal
            job = session.scalars(select(Job)).one()
            n_blocks = session.get(ResponseSetRecord, job.set_id).n_blocks
            running_before = (job.state, job.worker is not None)
            stored_before = session.scalar(select(func.count(ResponseBlockRecord.id)))
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=30)
        # the block in hand (~5 s of CPU here), then the cluster's close: a bound for a machine
        # many times slower (it took 31 s here with both cores busy), not a window
        stopped_by = time.monotonic() + 180
        while _alive(worker):
            assert time.monotonic() < stopped_by, "the worker outlived `bfd up`"
            time.sleep(0.1)
    finally:
        if up.poll() is None:
            up.kill()
        if worker is not None and _alive(worker):
            os.kill(worker, signal.SIGKILL)
    with session_scope(url) as session:
        job = session.scalars(select(Job)).one()
        stored = session.scalar(select(func.count(ResponseBlockRecord.id)))
        bridges = session.scalar(select(func.count(BridgeRow.id)))
    assert bridges == 1 + 36  # the paper's and the example inventory's (whose bridges queue no job)
    # The seeded job is the default set, 61 blocks of 1-2 s each on the one Dask worker, signalled
    # after its first: it cannot have finished.  The worker stored the block it had in hand (the
    # next to complete after the signal: at least one more than before it), then gave the job back
    # to the queue at once, with no worker, for the next one to resume.
    assert running_before == ("running", True) and stored_before >= 1 and n_blocks == 61
    assert (job.state, job.worker) == ("queued", None)
    assert stored_before + 1 <= stored < n_blocks
    assert job.progress == pytest.approx(stored / n_blocks)
    back = re.findall(r"stopping; back in the queue with (\d+) % stored", (tmp_path / "up.log").read_text())
    assert back == [f"{100 * stored / n_blocks:.0f}"]
