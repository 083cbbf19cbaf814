"""Job claims and block stores that race, on SQLite and PostgreSQL.

Claimers are held behind a barrier right after their candidate SELECT, so every one of them has
looked before any of them takes: the interleaving the guards exist for happens on every run, not
by luck.  On PostgreSQL the claim's ``FOR UPDATE SKIP LOCKED`` makes the others skip the row; on
SQLite (no row locks) the conditional UPDATE lets one of them through.  A worker whose lease was
taken over while it was alive but slow stores and finishes after the new worker: nothing is
stored twice, the set stays as it was, and a late finish does not re-date it."""

import json
import threading
from contextlib import contextmanager
from datetime import timedelta
from functools import cache

import pytest
from sqlalchemy import event, func, select, text, update

from app.formats.inputs import BridgeIn
from app.physics.response_codec import decode_block, encode_block
from app.physics.responses import ResponseGrid
from app.service.catalog import create_bridge
from app.service.precompute import (
    BlockTask,
    block_tasks,
    claim_job,
    finish_job,
    request_precompute,
    store_block,
)
from app.store.db import session_scope
from app.store.sets import load_response_set, withdraw_set
from app.store.tables import Job, ResponseBlockRecord, ResponseSetRecord, utcnow
from tests.support.queries import set_for_speed
from tests.support.servers import wait_until
from workers.tasks import compute_block_bytes

PAPER = BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0)
GRID = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)
WIDER = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=83.0, n_speeds=3, n_dampings=3, approach_m=10.0)
TRUCK = "harris2007-5axle"
LEASE_S = 60.0


def _queue(url: str, grid: ResponseGrid = GRID, bridge_id: str | None = None) -> tuple[str, str, str]:
    """(bridge id, job id, set id) of a new queued job."""
    with session_scope(url) as session:
        if bridge_id is None:
            bridge_id = create_bridge(session=session, data=PAPER).id
        job = request_precompute(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, grid=grid)
        return bridge_id, job.id, job.set_id


def _claim(url: str, worker: str) -> str | None:
    with session_scope(url) as session:
        job = claim_job(session=session, worker=worker, lease_s=LEASE_S)
        return None if job is None else job.id


def _age_heartbeat(url: str, job_id: str) -> None:
    """The job's worker has not reported for twice the lease (dead, or alive but slow)."""
    with session_scope(url) as session:
        session.execute(
            update(Job).where(Job.id == job_id).values(heartbeat_at=utcnow() - timedelta(seconds=2 * LEASE_S))
        )


def _job(url: str, job_id: str) -> Job:
    with session_scope(url) as session:
        job = session.get(Job, job_id)
        assert job is not None
        return job


def _rows(url: str, set_id: str) -> list[tuple[int, bytes]]:
    with session_scope(url) as session:
        return [
            (r.speed_index, r.data)
            for r in session.scalars(
                select(ResponseBlockRecord)
                .where(ResponseBlockRecord.set_id == set_id)
                .order_by(ResponseBlockRecord.speed_index, ResponseBlockRecord.id)
            )
        ]


@cache
def _block_bytes(speed_index: int, bridge: str, grid: str) -> bytes:
    task = BlockTask("any", speed_index, json.loads(bridge), TRUCK, {}, json.loads(grid))
    return compute_block_bytes(task)  # the set id is not in the bytes: one computation per node


def _blocks(url: str, job_id: str) -> dict[int, bytes]:
    """The job's missing blocks as a worker computes them."""
    with session_scope(url) as session:
        job = session.get(Job, job_id)
        assert job is not None
        tasks = block_tasks(session=session, job=job)
    return {
        t.speed_index: _block_bytes(
            t.speed_index, json.dumps(t.bridge, sort_keys=True), json.dumps(t.grid, sort_keys=True)
        )
        for t in tasks
    }


def _store(url: str, job_id: str, set_id: str, speed_index: int, data: bytes) -> float:
    with session_scope(url) as session:
        return store_block(session=session, job_id=job_id, set_id=set_id, speed_index=speed_index, data=data)


def _finish(url: str, job_id: str) -> None:
    with session_scope(url) as session:
        finish_job(session=session, job_id=job_id)


@contextmanager
def held_after(url: str, starts: str, parties: int):
    """Each thread's first statement that starts with ``starts`` waits, once it has run, until
    ``parties`` threads have run theirs: then they all go on together."""
    barrier = threading.Barrier(parties, timeout=20)
    seen = threading.local()
    with session_scope(url) as session:
        engine = session.get_bind()

    def after(conn, cursor, statement, parameters, context, executemany):
        if statement.lstrip().startswith(starts) and not getattr(seen, "held", False):
            seen.held = True
            barrier.wait()

    event.listen(engine, "after_cursor_execute", after)
    try:
        yield barrier
    finally:
        event.remove(engine, "after_cursor_execute", after)


def _together(*calls) -> tuple[list, list[BaseException]]:
    """Run the calls in threads at once; their results (in order) and whatever they raised."""
    results: list = [None] * len(calls)
    errors: list[BaseException] = []

    def run(k, call):
        try:
            results[k] = call()
        except BaseException as exc:  # collected: an error in a thread must fail the test
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(k, c)) for k, c in enumerate(calls)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "a racing thread hung"
    return results, errors


# the claim's candidate query (the refresh of the winner selects by id, after its UPDATE)
CANDIDATE = "SELECT jobs.id, jobs.request_key"


@pytest.mark.parametrize("n", [2, 6])
def test_claimers_racing_for_a_queued_job_one_wins(db_url, n):
    _, job_id, _ = _queue(db_url)
    names = [f"w{k}" for k in range(n)]
    with held_after(db_url, CANDIDATE, n):
        results, errors = _together(*[lambda name=name: _claim(db_url, name) for name in names])
    assert not errors, errors
    winners = [name for name, got in zip(names, results, strict=True) if got is not None]
    assert len(winners) == 1 and results.count(job_id) == 1, results
    job = _job(db_url, job_id)
    assert (job.state, job.worker, job.attempts) == ("running", winners[0], 1)


@pytest.mark.parametrize("n", [2, 6])
def test_claimers_racing_to_take_over_a_stale_job_one_wins(db_url, n):
    _, job_id, _ = _queue(db_url)
    assert _claim(db_url, "dead") == job_id
    _age_heartbeat(db_url, job_id)
    names = [f"w{k}" for k in range(n)]
    with held_after(db_url, CANDIDATE, n):
        results, errors = _together(*[lambda name=name: _claim(db_url, name) for name in names])
    assert not errors, errors
    winners = [name for name, got in zip(names, results, strict=True) if got is not None]
    assert len(winners) == 1, results
    job = _job(db_url, job_id)
    assert (job.state, job.worker, job.attempts) == ("running", winners[0], 2)


def test_a_beat_between_a_claimers_look_and_its_take_decides_who_has_the_job(db_url):
    """The slow worker beats after the claimer has seen its stale heartbeat.  SQLite: the beat
    lands first and the claimer's conditional UPDATE finds the heartbeat changed, so the job stays
    with its worker.  PostgreSQL: the claimer holds the row (FOR UPDATE), the beat waits for it,
    and the takeover stands.  Either way one worker owns the job, with one more attempt at most."""
    _, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "slow") == job_id
    block0 = _blocks(db_url, job_id)[0]
    _age_heartbeat(db_url, job_id)
    looked, resume = threading.Event(), threading.Event()
    with session_scope(db_url) as session:
        engine = session.get_bind()

    def after(conn, cursor, statement, parameters, context, executemany):
        if statement.lstrip().startswith(CANDIDATE) and threading.current_thread().name == "claimer":
            looked.set()
            assert resume.wait(30)

    event.listen(engine, "after_cursor_execute", after)
    try:
        got: list = []
        claimer = threading.Thread(target=lambda: got.append(_claim(db_url, "new")), name="claimer")
        claimer.start()
        assert looked.wait(30)
        beat = threading.Thread(target=_store, args=(db_url, job_id, set_id, 0, block0))
        beat.start()
        if db_url.startswith("sqlite"):
            beat.join(timeout=30)  # SQLite: the claimer holds no lock between its look and its take
            assert not beat.is_alive()
        else:
            _wait_for_a_lock_wait(db_url)  # PostgreSQL: the beat waits for the claimer's row lock
        resume.set()
        claimer.join(timeout=30)
        beat.join(timeout=30)
        assert not claimer.is_alive() and not beat.is_alive()
    finally:
        resume.set()
        event.remove(engine, "after_cursor_execute", after)
    job = _job(db_url, job_id)
    if db_url.startswith("sqlite"):
        assert got == [None] and (job.worker, job.attempts) == ("slow", 1)
    else:
        assert got == [job_id] and (job.worker, job.attempts) == ("new", 2)
    assert job.state == "running" and _rows(db_url, set_id) == [(0, block0)]


def _wait_for_a_lock_wait(url: str) -> None:
    query = text(
        "SELECT count(*) FROM pg_stat_activity"
        " WHERE datname = current_database() AND wait_event_type = 'Lock'"
    )

    def waiting() -> bool:
        with session_scope(url) as session:
            return bool(session.scalar(query))

    wait_until(waiting, what="the heartbeat's wait for the claimer's row lock", interval_s=0.01)


# the existence check of store_block, just before its INSERT
EXISTS = "SELECT response_blocks.id \nFROM response_blocks"


def test_two_workers_storing_the_same_block_at_once_store_it_once(db_url):
    _, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "a") == job_id
    blocks = _blocks(db_url, job_id)
    with held_after(db_url, EXISTS, 2):  # both have found no row before either inserts
        progress, errors = _together(
            lambda: _store(db_url, job_id, set_id, 1, blocks[1]),
            lambda: _store(db_url, job_id, set_id, 1, blocks[1]),
        )
    assert not errors, errors
    assert _rows(db_url, set_id) == [(1, blocks[1])] and progress == [1 / 3, 1 / 3]


def test_a_second_store_of_a_node_keeps_the_first(db_url):
    """The duplicate branch: a node already stored is left as it is, whatever the second write holds."""
    _, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "a") == job_id
    blocks = _blocks(db_url, job_id)
    assert _store(db_url, job_id, set_id, 0, blocks[0]) == pytest.approx(1 / 3)
    other = encode_block(decode_block(blocks[0]), codec="float32")  # the same node, other bytes
    assert other != blocks[0]
    assert _store(db_url, job_id, set_id, 0, other) == pytest.approx(1 / 3)
    assert _store(db_url, job_id, set_id, 0, blocks[0]) == pytest.approx(1 / 3)
    assert _rows(db_url, set_id) == [(0, blocks[0])]


def test_a_slow_worker_whose_lease_was_taken_over_corrupts_nothing(db_url):
    """Worker a claims and goes quiet past its lease (alive, but slow); b takes the job over.  Both
    compute every block; they store them in turns and at the same moment, a finishes first, b
    after it: one row per node with the computed bytes, the job done once, the set usable."""
    bridge_id, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "a") == job_id
    blocks = _blocks(db_url, job_id)  # a's tasks: every node
    _age_heartbeat(db_url, job_id)
    assert _claim(db_url, "b") == job_id
    assert _blocks(db_url, job_id) == blocks  # b's tasks: every node too, nothing was stored

    assert _store(db_url, job_id, set_id, 0, blocks[0]) == pytest.approx(1 / 3)  # a
    assert _store(db_url, job_id, set_id, 0, blocks[0]) == pytest.approx(1 / 3)  # b: a duplicate
    with held_after(db_url, EXISTS, 2):
        _, errors = _together(*[lambda: _store(db_url, job_id, set_id, 1, blocks[1]) for _ in "ab"])
    assert not errors, errors
    assert _store(db_url, job_id, set_id, 2, blocks[2]) == 1.0  # a
    _finish(db_url, job_id)  # a, the slow one, finishes the job b owns
    first = _job(db_url, job_id)
    with session_scope(db_url) as session:
        completed_at = session.get(ResponseSetRecord, set_id).completed_at
    assert _store(db_url, job_id, set_id, 2, blocks[2]) == 1.0  # b
    _finish(db_url, job_id)  # b

    assert _rows(db_url, set_id) == sorted(blocks.items())
    job = _job(db_url, job_id)
    assert (job.state, job.progress, job.attempts, job.error) == ("done", 1.0, 2, None)
    assert job.finished_at == first.finished_at  # finished once
    with session_scope(db_url) as session:
        record = session.get(ResponseSetRecord, set_id)
        assert record.complete and record.completed_at == completed_at
        assert set_for_speed(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, speed_kmh=81.0) == set_id
        assert load_response_set(session=session, set_id=set_id).complete


def test_two_workers_finishing_at_once_complete_the_set_once(db_url):
    _, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "a") == job_id
    for i, data in _blocks(db_url, job_id).items():
        _store(db_url, job_id, set_id, i, data)
    completions: list[str] = []
    with session_scope(db_url) as session:
        engine = session.get_bind()

    def count(conn, cursor, statement, parameters, context, executemany):
        if statement.lstrip().startswith("UPDATE response_sets"):
            completions.append(statement)

    event.listen(engine, "after_cursor_execute", count)
    try:
        with held_after(db_url, CANDIDATE, 2):  # both have seen the job running
            _, errors = _together(lambda: _finish(db_url, job_id), lambda: _finish(db_url, job_id))
    finally:
        event.remove(engine, "after_cursor_execute", count)
    assert not errors, errors
    assert len(completions) == 1, completions
    job = _job(db_url, job_id)
    with session_scope(db_url) as session:
        record = session.get(ResponseSetRecord, set_id)
        assert record.complete and record.completed_at == job.finished_at and job.state == "done"


def test_a_late_finish_does_not_make_an_older_set_the_newest(db_url):
    """b finished the taken-over job; a newer set of the bridge completed after it; then a, the slow
    worker, finishes too.  Queries must keep using the newer set: a set completes once."""
    bridge_id, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "a") == job_id
    blocks = _blocks(db_url, job_id)
    _age_heartbeat(db_url, job_id)
    assert _claim(db_url, "b") == job_id
    for i, data in blocks.items():  # b
        _store(db_url, job_id, set_id, i, data)
    _finish(db_url, job_id)
    _, newer_job, newer_set = _queue(db_url, WIDER, bridge_id)
    with session_scope(db_url) as session:  # the wider set completes later (its blocks skipped here)
        session.execute(
            update(ResponseSetRecord)
            .where(ResponseSetRecord.id == newer_set)
            .values(complete=True, completed_at=utcnow())
        )
        session.execute(update(Job).where(Job.id == newer_job).values(state="done", progress=1.0))
    with session_scope(db_url) as session:
        assert (
            set_for_speed(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, speed_kmh=81.0) == newer_set
        )
    for i, data in blocks.items():  # a, late
        _store(db_url, job_id, set_id, i, data)
    _finish(db_url, job_id)
    with session_scope(db_url) as session:
        assert (
            set_for_speed(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, speed_kmh=81.0) == newer_set
        )


def test_a_late_store_and_finish_leave_a_withdrawn_set_withdrawn(db_url):
    """The API withdrew the finished set (a block failed its checks: deleted, set incomplete); the
    slow worker then stores its blocks and finishes.  The job stays done at 100 %, the set stays
    out of service (a new precompute request makes a new one), and the worker does not crash."""
    bridge_id, job_id, set_id = _queue(db_url)
    assert _claim(db_url, "a") == job_id
    blocks = _blocks(db_url, job_id)
    _age_heartbeat(db_url, job_id)
    assert _claim(db_url, "b") == job_id
    for i, data in blocks.items():
        _store(db_url, job_id, set_id, i, data)
    _finish(db_url, job_id)
    with session_scope(db_url) as session:
        withdraw_set(session=session, set_id=set_id, speed_index=1)
    _store(db_url, job_id, set_id, 0, blocks[0])  # a, late: a node still there
    job = _job(db_url, job_id)
    assert (job.state, job.progress) == ("done", 1.0)
    _finish(db_url, job_id)  # a finishes what b finished: nothing to do, nothing raised
    _store(db_url, job_id, set_id, 1, blocks[1])  # a, later still: the withdrawn node
    _finish(db_url, job_id)
    with session_scope(db_url) as session:
        assert session.get(ResponseSetRecord, set_id).complete is False
        assert session.get(Job, job_id).state == "done"
        again = request_precompute(session=session, bridge_id=bridge_id, vehicle_id=TRUCK, grid=GRID)
        assert again.id != job_id and again.set_id != set_id and again.state == "queued"
    with session_scope(db_url) as session:
        n = session.scalar(
            select(func.count(ResponseBlockRecord.id)).where(ResponseBlockRecord.set_id == set_id)
        )
    assert n == len(blocks)  # the late store put the node back, once
