"""The precompute worker on Dask, on SQLite and PostgreSQL: a job runs to a complete set whose blocks
are byte-identical to a direct computation; a job interrupted after some blocks resumes with only
the missing ones; a failing block is retried, then fails the job with its error."""

import hashlib
import json
import threading
import time
from datetime import UTC, timedelta
from typing import Any

import numpy as np
import pytest
from sqlalchemy import func, select, update

from app.formats.inputs import BridgeIn
from app.physics.beam import Bridge
from app.physics.presets import build_vehicle
from app.physics.response_codec import encode_block
from app.physics.responses import ResponseGrid, compute_block
from app.service.catalog import create_bridge
from app.service.precompute import (
    BlockTask,
    beat_jobs,
    block_tasks,
    cancel_job,
    claim_job,
    covering_ranges,
    get_job,
    request_precompute,
)
from app.settings import Settings
from app.store.db import session_scope
from app.store.sets import load_response_set
from app.store.tables import Job, ResponseBlockRecord, ResponseSetRecord, utcnow
from tests.support.seeding import in_process_dask
from workers.runner import run
from workers.tasks import compute_block_bytes

GRID = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)
PAPER = BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0)


# Dask pickles a task's function: a closure's state would be copied, a module's is shared (the
# cluster runs in this process)
CALLS: list[int] = []


def counting(task: BlockTask) -> bytes:
    CALLS.append(task.speed_index)
    return compute_block_bytes(task)


STOP = threading.Event()


def stopping(task: BlockTask) -> bytes:
    """As if the worker got SIGTERM while computing its first block."""
    STOP.set()
    return compute_block_bytes(task)


STALL = threading.Event()


def stalled(task: BlockTask) -> bytes:
    """A cluster that stops making progress once the worker is told to stop."""
    STOP.set()
    STALL.wait(60)
    return compute_block_bytes(task)


# the database `broken` watches (module state, as CALLS: the cluster runs in this process)
BROKEN_DB: dict[str, str] = {}


def broken(task: BlockTask) -> bytes:
    """Block 2 fails every time, but only once blocks 0 and 1 are stored: so some blocks certainly
    finished before the failure (it would otherwise come long before them, failing at once)."""
    CALLS.append(task.speed_index)
    if task.speed_index == 2:
        deadline = time.monotonic() + 60
        while len(_stored(BROKEN_DB["url"], BROKEN_DB["job_id"])[3]) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        raise RuntimeError("solver blew up")
    return compute_block_bytes(task)


# the blocks in flight by set (module state, as CALLS), and the most sets seen in flight at once
IN_FLIGHT: dict[str, int] = {}
MOST_SETS: list[int] = [0]
MOST_RUNNING: list[int] = [0]  # the most jobs the database showed running at once
FLIGHT_DB: dict[str, str] = {}
FLIGHT_LOCK = threading.Lock()
# a second job's first block reaches the cluster within a claim and a read of the job (~0.1 s);
# with one job at a time every block waits this out, so it is the 1-job case's cost
RENDEZVOUS_S = 5.0


def together(task: BlockTask) -> bytes:
    """Holds each block until blocks of two sets are in flight (or RENDEZVOUS_S pass): only a worker that
    runs two jobs at once gets past at once, and MOST_SETS says whether it did."""
    with FLIGHT_LOCK:
        IN_FLIGHT[task.set_id] = IN_FLIGHT.get(task.set_id, 0) + 1
    with session_scope(FLIGHT_DB["url"]) as session:  # a worker holds no more jobs than it runs
        running = session.scalar(select(func.count(Job.id)).where(Job.state == "running")) or 0
    with FLIGHT_LOCK:
        MOST_RUNNING[0] = max(MOST_RUNNING[0], running)
    deadline = time.monotonic() + RENDEZVOUS_S
    try:
        while time.monotonic() < deadline:
            with FLIGHT_LOCK:
                MOST_SETS[0] = max(MOST_SETS[0], len(IN_FLIGHT))
                if len(IN_FLIGHT) >= 2:
                    break
            time.sleep(0.01)
        return compute_block_bytes(task)
    finally:
        with FLIGHT_LOCK:
            IN_FLIGHT[task.set_id] -= 1
            if not IN_FLIGHT[task.set_id]:
                del IN_FLIGHT[task.set_id]


# what a second worker got when it tried to take the job over mid-block
THIEF: dict[str, Any] = {}


def slow_with_thief(task: BlockTask) -> bytes:
    """A block that takes longer than the lease, with another worker trying to take its job over
    once the lease has run out since the claim."""
    if task.speed_index == 0:
        time.sleep(THIEF["after_s"])
        with session_scope(THIEF["url"]) as session:
            job = claim_job(session=session, worker="thief", lease_s=THIEF["lease_s"])
            THIEF["took"] = None if job is None else job.id
    return compute_block_bytes(task)


@pytest.fixture(scope="module")
def client():
    """Dask in-process: the tasks are the same functions the process workers run."""
    with in_process_dask() as c:
        yield c


def _job(url):
    with session_scope(url) as session:
        bridge_id = create_bridge(session=session, data=PAPER).id
        return request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=GRID
        ).id


def _settings(url, **kw):
    return Settings(database_url=url, worker_poll_s=0.05, **kw)


def _expected_blocks():
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    return [encode_block(compute_block(truck, bridge, GRID, i)) for i in range(GRID.n_speeds)]


@pytest.fixture(scope="module")
def expected():
    return _expected_blocks()


def _stored(url, job_id):
    with session_scope(url) as session:
        job = get_job(session=session, job_id=job_id)
        rows = session.scalars(
            select(ResponseBlockRecord)
            .where(ResponseBlockRecord.set_id == job.set_id)
            .order_by(ResponseBlockRecord.speed_index)
        ).all()
        return job.state, job.progress, job.error, [r.data for r in rows], job.set_id


def test_job_runs_to_a_complete_set(db_url, client, expected):
    job_id = _job(db_url)
    assert run(_settings(db_url), client=client, until_idle=True) == 1
    state, progress, error, blocks, set_id = _stored(db_url, job_id)
    assert (state, progress, error) == ("done", 1.0, None)
    assert blocks == expected  # deterministic: byte for byte what a direct computation gives
    with session_scope(db_url) as session:
        rs = load_response_set(session=session, set_id=set_id)
        assert rs.complete and session.get(ResponseSetRecord, set_id).complete


def test_interrupted_job_resumes_with_the_missing_blocks(db_url, client, expected):
    job_id = _job(db_url)
    with session_scope(db_url) as session:  # a worker claimed it, stored block 1, then died
        job = claim_job(session=session, worker="dead", lease_s=60)
        assert job is not None
        session.add(
            ResponseBlockRecord(
                set_id=job.set_id,
                speed_index=1,
                data=expected[1],
                sha256=hashlib.sha256(expected[1]).hexdigest(),
            )
        )
    with session_scope(db_url) as session:
        session.execute(update(Job).values(heartbeat_at=utcnow() - timedelta(seconds=600)))
    CALLS.clear()
    assert run(_settings(db_url, job_lease_s=60), client=client, until_idle=True, compute=counting) == 1
    state, _, _, blocks, _ = _stored(db_url, job_id)
    assert state == "done" and sorted(CALLS) == [0, 2]
    assert blocks == expected


def test_a_stopping_worker_gives_its_job_back_and_it_resumes(db_url, client, expected):
    job_id = _job(db_url)
    STOP.clear()
    assert run(_settings(db_url), client=client, stop=STOP, until_idle=True, compute=stopping) == 1
    state, progress, _, blocks, _ = _stored(db_url, job_id)
    # the block in hand was stored, the rest cancelled, the job queued again at once (no lease wait)
    assert state == "queued" and 1 <= len(blocks) < GRID.n_speeds and 0 < progress < 1
    with session_scope(db_url) as session:
        assert get_job(session=session, job_id=job_id).worker is None
    CALLS.clear()
    assert run(_settings(db_url), client=client, until_idle=True, compute=counting) == 1
    state, _, _, blocks_after, _ = _stored(db_url, job_id)
    assert state == "done" and blocks_after == expected
    assert len(CALLS) == GRID.n_speeds - len(blocks)  # only the missing blocks


def test_a_stopping_worker_whose_cluster_stalls_gives_its_job_back_within_the_grace_time(
    db_url, client, monkeypatch
):
    import workers.runner as runner

    monkeypatch.setattr(runner, "STOP_GRACE_S", 1.0)
    job_id = _job(db_url)
    STOP.clear()
    STALL.clear()
    try:
        t = time.monotonic()
        assert run(_settings(db_url), client=client, stop=STOP, until_idle=True, compute=stalled) == 1
        # not the 60 s the stalled blocks would take: ~2 s here (the grace time, 1 s, and the
        # run), so a 5x slower, loaded machine stays below
        assert time.monotonic() - t < 20
        state, _, _, blocks, _ = _stored(db_url, job_id)
        assert state == "queued" and not blocks  # nothing finished, nothing lost: queued again
        with session_scope(db_url) as session:
            assert get_job(session=session, job_id=job_id).worker is None
    finally:
        STALL.set()  # let the cluster's threads go


def test_a_failing_block_is_retried_then_fails_the_job(db_url, client, expected):
    job_id = _job(db_url)
    CALLS.clear()
    BROKEN_DB.update(url=db_url, job_id=job_id)
    run(_settings(db_url, block_retries=2), client=client, until_idle=True, compute=broken)
    state, _, error, blocks, _ = _stored(db_url, job_id)
    assert state == "failed"
    # clients see which block failed and how often it was tried, not the exception's text
    assert "block 3 of 3 failed after 3 attempts" in error and "solver blew up" not in error
    assert sorted(CALLS) == [0, 1, 2, 2, 2]  # the first try and two retries of block 2, the others once
    assert blocks == expected[:2]  # what finished before the failure is kept, byte for byte


def test_block_tasks_skip_stored_blocks(db_url, expected):
    job_id = _job(db_url)
    with session_scope(db_url) as session:
        job = get_job(session=session, job_id=job_id)
        session.add(
            ResponseBlockRecord(
                set_id=job.set_id,
                speed_index=0,
                data=expected[0],
                sha256=hashlib.sha256(expected[0]).hexdigest(),
            )
        )
    with session_scope(db_url) as session:
        job = get_job(session=session, job_id=job_id)
        tasks = block_tasks(session=session, job=job)
        assert [t.speed_index for t in tasks] == [1, 2]
        assert json.dumps(tasks[0].grid, sort_keys=True) == json.dumps(GRID.as_dict(), sort_keys=True)
        n = session.scalar(select(func.count(ResponseBlockRecord.id)))
        assert n == 1


@pytest.mark.parametrize("worker_jobs", [2, 1])
def test_a_worker_runs_several_jobs_at_once(db_url, worker_jobs, expected):
    """BFD_WORKER_JOBS=2: blocks of two jobs are on the cluster together (with 1, never), and
    both sets come out byte-identical to a direct computation."""
    jobs = [_job(db_url), _job(db_url)]
    MOST_SETS[0] = MOST_RUNNING[0] = 0
    FLIGHT_DB["url"] = db_url
    with in_process_dask(threads=4) as four:
        settings = _settings(db_url, worker_jobs=worker_jobs)
        assert run(settings, client=four, until_idle=True, compute=together) == 2
    assert MOST_SETS[0] == worker_jobs
    assert MOST_RUNNING[0] == worker_jobs  # with 1, the second job stays queued meanwhile
    for job_id in jobs:
        state, progress, error, blocks, _ = _stored(db_url, job_id)
        assert (state, progress, error, blocks) == ("done", 1.0, None, expected)


def test_a_job_whose_blocks_take_longer_than_the_lease_is_not_taken_over(
    db_url, client, expected, monkeypatch
):
    """The worker beats the heartbeat of the jobs it holds each quarter lease, not only when a
    block is stored: a job waiting on a busy cluster for longer than the lease stays its own."""
    import workers.runner as runner

    beats: list[float] = []
    beat = runner._beat
    monkeypatch.setattr(runner, "_beat", lambda *a: (beats.append(time.monotonic()), beat(*a))[1])
    job_id = _job(db_url)
    THIEF.clear()
    THIEF.update(url=db_url, lease_s=2.0, after_s=5.0)
    settings = _settings(db_url, job_lease_s=2.0)
    assert run(settings, client=client, until_idle=True, compute=slow_with_thief) == 1
    gaps = np.diff(beats)
    # most a quarter lease (0.5 s) and a poll (0.05 s) apart: the median, as one stall of a loaded
    # machine delays a beat or two, not most; and none a lease apart, which the thief's claim
    # needs of any machine anyway (a beat every lease, as one per stored block, would give 5 s)
    assert len(beats) >= 8 and np.median(gaps) < 0.5 + 0.05 + 0.2, gaps
    assert gaps.max() < settings.job_lease_s, gaps
    assert THIEF["took"] is None
    state, _, _, blocks, _ = _stored(db_url, job_id)
    assert state == "done" and blocks == expected
    with session_scope(db_url) as session:
        assert get_job(session=session, job_id=job_id).worker != "thief"


def test_beat_jobs_beats_only_the_running_jobs_the_worker_holds(db_url):
    ids = [_job(db_url) for _ in range(4)]
    long_ago = utcnow() - timedelta(seconds=600)
    with session_scope(db_url) as session:
        for worker in ("me", "other", "me"):
            claim_job(session=session, worker=worker, lease_s=60)
        session.get(Job, ids[2]).state = "done"  # mine, but it ended
        session.execute(update(Job).values(heartbeat_at=long_ago))
    with session_scope(db_url) as session:  # ids[3] is still queued; ids[1] is the other's
        assert beat_jobs(session=session, worker="me", job_ids=ids) == 1
    with session_scope(db_url) as session:
        beats = {j: _utc(get_job(session=session, job_id=j).heartbeat_at) for j in ids}
    assert beats[ids[0]] > _utc(long_ago) + timedelta(seconds=500)
    assert beats[ids[1]] == beats[ids[2]] == beats[ids[3]] == _utc(long_ago)


def _utc(moment):
    """SQLite gives the stored UTC moments back without their zone, PostgreSQL with it."""
    return (
        moment.replace(tzinfo=None) if moment.tzinfo is None else moment.astimezone(UTC).replace(tzinfo=None)
    )


def test_a_job_whose_run_raises_is_left_to_its_lease_and_the_others_go_on(
    db_url, client, expected, monkeypatch
):
    """One job's run stops on an error (its database went away between two blocks, say): it is
    not counted, stays running under this worker's name with its heartbeat no longer beaten, and
    the other job is done."""
    import workers.runner as runner

    doomed, other = _job(db_url), _job(db_url)
    real = runner.run_job

    def run_job(job_id, *args):
        if job_id == doomed:
            raise RuntimeError("database gone")
        return real(job_id, *args)

    monkeypatch.setattr(runner, "run_job", run_job)
    settings = _settings(db_url, worker_jobs=2, job_lease_s=0.4)
    assert run(settings, client=client, until_idle=True) == 1
    assert _stored(db_url, other)[0] == "done" and _stored(db_url, other)[3] == expected
    with session_scope(db_url) as session:
        job = get_job(session=session, job_id=doomed)
        assert job.state == "running" and job.worker is not None
        beaten_at = _utc(job.heartbeat_at)
    time.sleep(0.5)
    with session_scope(db_url) as session:  # claimable again once the lease has run out
        assert claim_job(session=session, worker="next", lease_s=0.4).id == doomed
        assert _utc(beaten_at) <= _utc(get_job(session=session, job_id=doomed).started_at)


# the job a compute function cancels (module state, as CALLS: the cluster runs in this process)
CANCEL: dict[str, Any] = {}
STORED_TWO = threading.Event()
HOLD = threading.Event()


def _cancel(url: str, job_id: str) -> None:
    with session_scope(url) as session:
        cancel_job(session=session, job_id=job_id)


def cancelled_at_the_last_block(task: BlockTask) -> bytes:
    """Blocks 1 and 2 as usual; block 3 cancels the job once they are stored, then finishes."""
    if task.speed_index == 2:
        assert STORED_TWO.wait(60)
        _cancel(CANCEL["url"], CANCEL["job_id"])
    return compute_block_bytes(task)


def cancelled_while_held(task: BlockTask) -> bytes:
    """Every block cancels the job, then waits for the end of the test: none finishes."""
    _cancel(CANCEL["url"], CANCEL["job_id"])
    HOLD.wait(60)
    return compute_block_bytes(task)


def test_a_cancelled_queued_job_is_never_run(db_url, client):
    job_id = _job(db_url)
    _cancel(db_url, job_id)
    CALLS.clear()
    assert run(_settings(db_url), client=client, until_idle=True, compute=counting) == 0
    assert CALLS == []
    assert _stored(db_url, job_id)[0] == "cancelled" and _stored(db_url, job_id)[3] == []


def test_a_running_job_cancelled_stops_at_its_next_block_and_a_new_request_completes(
    db_url, client, expected, monkeypatch
):
    """The worker finds the job cancelled when it stores its next block: it stores nothing more and
    drops the rest; the set stays incomplete, so no query uses it; the same request then queues a
    new job (the old one no longer holds the request's place), which completes."""
    import workers.runner as runner

    job_id = _job(db_url)
    stored = runner.store_block

    def counted(**kwargs):
        progress = stored(**kwargs)
        if progress >= 2 / GRID.n_speeds:
            STORED_TWO.set()
        return progress

    monkeypatch.setattr(runner, "store_block", counted)
    STORED_TWO.clear()
    CANCEL.update(url=db_url, job_id=job_id)
    assert run(_settings(db_url), client=client, until_idle=True, compute=cancelled_at_the_last_block) == 1
    state, _, error, blocks, set_id = _stored(db_url, job_id)
    assert (state, error) == ("cancelled", None) and blocks == expected[:2]
    with session_scope(db_url) as session:
        assert not session.get(ResponseSetRecord, set_id).complete
        bridge_id = session.get(ResponseSetRecord, set_id).bridge_id
        assert covering_ranges(session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle") == []
        again = request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=GRID
        )
        assert again.id != job_id and again.state == "queued"
        again_id = again.id
    assert run(_settings(db_url), client=client, until_idle=True) == 1
    state, _, _, blocks, new_set = _stored(db_url, again_id)
    assert state == "done" and blocks == expected
    with session_scope(db_url) as session:
        assert covering_ranges(session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle") == [
            (new_set, 80.0, 82.0)
        ]
    assert _stored(db_url, job_id)[0] == "cancelled"  # the first job stays as it was


def test_a_running_job_cancelled_while_its_blocks_wait_stops_at_its_heartbeat(db_url, client):
    """No block finishes (the cluster is busy): the heartbeat sees the cancel and the run stops
    without waiting for them."""
    job_id = _job(db_url)
    CANCEL.update(url=db_url, job_id=job_id)
    HOLD.clear()
    try:
        t = time.monotonic()
        assert (
            run(
                _settings(db_url, job_lease_s=1.0),
                client=client,
                until_idle=True,
                compute=cancelled_while_held,
            )
            == 1
        )
        # not the 60 s the held blocks would take: ~1 s here (a beat each quarter lease, 0.25 s),
        # so a 5x slower, loaded machine stays below
        assert time.monotonic() - t < 20
        state, _, _, blocks, _ = _stored(db_url, job_id)
        assert state == "cancelled" and blocks == []
    finally:
        HOLD.set()  # let the cluster's threads go
