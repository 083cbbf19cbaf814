"""Response sets and precompute jobs: requesting, claiming, storing blocks, finishing, loading.

Job state lives in the database, so any worker can take over a job whose worker died: a running
job whose heartbeat is older than the lease is claimable again, and it resumes from the blocks
already stored (a block is written once per set and speed node; its bytes are deterministic).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections.abc import Collection
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, NoReturn

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import (
    Finished,
    Invalid,
    JobQueueFull,
    NotFound,
    NotPrecomputed,
    TooManyQueued,
)
from app.physics.beam import Bridge as BeamBridge
from app.physics.response_codec import (
    check_block_fits,
    decode_block,
    response_set_from_header,
    set_header,
)
from app.physics.responses import (
    ResponseError,
    ResponseGrid,
    ResponseSet,
    block_nbytes,
    block_peak_bytes,
    block_products,
    empty_response_set,
)
from app.physics.vehicle import VehicleModel
from app.service.catalog import get_bridge, get_vehicle
from app.settings import Settings
from app.store.rows import beam, vehicle_model
from app.store.sets import intact
from app.store.tables import BridgeRow, Job, ResponseBlockRecord, ResponseSetRecord, utcnow

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BlockTask:
    """What a worker needs to compute one block: plain data, so it pickles to Dask workers."""

    set_id: str
    speed_index: int
    bridge: dict[str, Any]
    vehicle_preset: str
    vehicle_parameters: dict[str, Any]
    grid: dict[str, Any]


# A stored block's bytes beyond its int16 payload (app.physics.response_codec): the 43-byte prefix
# and about 210 bytes of header JSON (249 in all for the small test grid).
_BLOCK_HEADER_BYTES = 256
# `block_products` per second on one core, and a block's fixed cost: a default-grid block took
# 0.87 s on one core here (1.7e9 products/s), and the 61 blocks 109.4 s on one Dask worker
# (benchmarks/precompute_e2e.py, quoted in workers/runner.py: 1.8 s each); seven grids and bridges
# ran at 0.6e9 .. 1.9e9 products/s.  This rate gives the default set 96 s.
_PRODUCTS_PER_S = 1.0e9
_BLOCK_FIXED_S = 0.1


@dataclass(frozen=True)
class SetEstimate:
    """What a response set costs, from its layout alone (before anything is computed)."""

    n_blocks: int
    block_bytes: int  # decoded, as the API holds it (float32)
    block_stored_bytes: int  # encoded as the workers store it (int16)
    block_peak_bytes: int  # memory of computing one block
    block_cpu_s: float  # one block on one core

    @property
    def set_bytes(self) -> int:
        return self.n_blocks * self.block_bytes

    @property
    def set_stored_bytes(self) -> int:
        return self.n_blocks * self.block_stored_bytes

    @property
    def cpu_s(self) -> float:
        return self.n_blocks * self.block_cpu_s


def estimate_set(vehicle: VehicleModel, bridge: BeamBridge, rs: ResponseSet) -> SetEstimate:
    """The cost of computing, storing and holding ``rs`` (checked against real blocks in the tests)."""
    lay, grid = rs.layout, rs.grid
    n_d = grid.n_dampings
    # int16 codec: a float32 scale per (damping, column), int16 moments, float32 entry states
    payload = n_d * (4 * lay.n_columns + 2 * lay.n_rows * lay.n_columns + 4 * lay.n_ramps * lay.n_state)
    return SetEstimate(
        n_blocks=grid.n_speeds,
        block_bytes=block_nbytes(lay, grid),
        block_stored_bytes=_BLOCK_HEADER_BYTES + payload,
        block_peak_bytes=block_peak_bytes(vehicle, bridge, lay, grid),
        block_cpu_s=_BLOCK_FIXED_S + block_products(vehicle, bridge, lay, grid) / _PRODUCTS_PER_S,
    )


@dataclass(frozen=True)
class PrecomputeBudget:
    """The most one precompute request may cost (beyond it the request is refused, 422), and the
    jobs that may wait to run, per key and in all (`check_queue`)."""

    max_set_bytes: int
    max_block_bytes: int
    max_cpu_s: float
    # the host's block cache (app.store.blockstore): it must hold the blocks of a few queries at once
    cache_bytes: int
    max_queued_per_key: int | None = None
    max_queued: int | None = None

    @classmethod
    def from_settings(cls, settings: Settings) -> PrecomputeBudget:
        return cls(
            max_set_bytes=settings.precompute_max_set_bytes,
            max_block_bytes=settings.precompute_max_block_bytes,
            max_cpu_s=settings.precompute_max_cpu_s,
            cache_bytes=settings.cache_bytes,
            max_queued_per_key=settings.job_queue_per_key,
            max_queued=settings.job_queue,
        )


# blocks the host's cache must hold for a set to be precomputed: two queries' 4-node stencils
CACHE_BLOCKS_MIN = 8


def _mib(n_bytes: float) -> str:
    return f"{n_bytes / 2**20:.0f} MiB" if n_bytes < 2**30 else f"{n_bytes / 2**30:.1f} GiB"


def check_budget(estimate: SetEstimate, budget: PrecomputeBudget) -> None:
    """Invalid (422) naming the request's fields that make the set too costly.  Every block spans
    the approach and the deck at the time step of the slowest speed, so speed_kmh.min and
    approach_m size a block; the speed nodes (n_speeds, by default from the speed_kmh range) count
    them.  The damping range does not change the size (always the grid's n_dampings nodes)."""
    e, n = estimate, estimate.n_blocks
    smaller_block = "raise speed_kmh.min (slower speeds need more time steps) or shorten approach_m"
    fewer = f"lower n_speeds (here {n}) or narrow speed_kmh, {smaller_block}"
    if e.block_peak_bytes > budget.max_block_bytes:
        raise Invalid(
            "body",
            f"computing one block of this set needs about {_mib(e.block_peak_bytes)} of memory, "
            f"above the budget of {_mib(budget.max_block_bytes)} (BFD_PRECOMPUTE_MAX_BLOCK_BYTES): "
            + smaller_block,
        )
    if e.set_bytes > budget.max_set_bytes:
        raise Invalid(
            "body",
            f"the set would hold {_mib(e.set_bytes)} ({n} speed nodes of {_mib(e.block_bytes)}), "
            f"above the budget of {_mib(budget.max_set_bytes)} (BFD_PRECOMPUTE_MAX_SET_BYTES): {fewer}",
        )
    if CACHE_BLOCKS_MIN * e.block_bytes > budget.cache_bytes:
        raise Invalid(
            "body",
            f"a block of this set would hold {_mib(e.block_bytes)}; the API's block cache of "
            f"{_mib(budget.cache_bytes)} (BFD_CACHE_BYTES) must hold {CACHE_BLOCKS_MIN} (two "
            f"queries' speed stencils): {smaller_block}",
        )
    if e.cpu_s > budget.max_cpu_s:
        raise Invalid(
            "body",
            f"the set would take about {e.cpu_s:.0f} s of compute ({n} blocks of "
            f"{e.block_cpu_s:.1f} s on one core), above the budget of {budget.max_cpu_s:.0f} s "
            f"(BFD_PRECOMPUTE_MAX_CPU_S): {fewer}",
        )


def request_key(bridge_id: str, vehicle_id: str, grid: ResponseGrid) -> str:
    payload = json.dumps([bridge_id, vehicle_id, grid.as_dict()], sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def request_speeds(bridge: BridgeRow, speed_kmh: tuple[float, float] | None) -> tuple[float, float]:
    """The speeds a precompute request covers: those asked, else the bridge's speed band, else
    the default 60-120 km/h."""
    if speed_kmh is not None:
        return speed_kmh
    band = bridge.speed_band_kmh
    return (band["min"], band["max"]) if band else DEFAULT_SPEED_RANGE_KMH


def precompute_grid(
    *,
    speed_kmh: tuple[float, float],
    damping_kns_m: tuple[float, float],
    approach_m: float,
    n_speeds: int | None = None,
) -> ResponseGrid:
    """The grid of a precompute request; ``n_speeds`` defaults to nodes as dense as the default
    grid's (1.16 % apart), so a narrower band is a smaller set."""
    if n_speeds is None:
        defaults = ResponseGrid()
        ratio = (defaults.speed_max_kmh / defaults.speed_min_kmh) ** (1 / (defaults.n_speeds - 1))
        n_speeds = max(2, math.ceil(math.log(speed_kmh[1] / speed_kmh[0]) / math.log(ratio) - 1e-9) + 1)
    try:
        return ResponseGrid(
            speed_min_kmh=speed_kmh[0],
            speed_max_kmh=speed_kmh[1],
            n_speeds=n_speeds,
            damping_min_kns_m=damping_kns_m[0],
            damping_max_kns_m=damping_kns_m[1],
            approach_m=approach_m,
        )
    except ResponseError as exc:
        raise Invalid("body", str(exc)) from None


def request_precompute(
    *,
    session: Session,
    bridge_id: str,
    vehicle_id: str,
    grid: ResponseGrid,
    budget: PrecomputeBudget | None = None,
    api_key_id: str | None = None,
) -> Job:
    """The job for this response set: the queued or running one if there is one (also when two
    requests race: a partial unique index admits one), the finished one if the set is complete,
    else a new queued job with an empty set, recorded as queued by ``api_key_id``.  A new set
    costing more than ``budget``, or a job beyond its queue bounds, is refused (`check_budget`,
    `check_queue`) before anything is queued."""
    bridge = get_bridge(session=session, bridge_id=bridge_id)
    vehicle = get_vehicle(session=session, vehicle_id=vehicle_id)
    key = request_key(bridge_id, vehicle_id, grid)
    existing = _job_for_key(session, key)
    if existing is not None:
        return existing
    record = new_set(vehicle_model(vehicle), bridge, vehicle_id, grid, budget)
    if budget is not None:
        check_queue(session=session, api_key_id=api_key_id, new_jobs=1, budget=budget)
    return queue_job(session=session, key=key, record=record, api_key_id=api_key_id)


def new_set(
    model: VehicleModel,
    bridge: BridgeRow,
    vehicle_id: str,
    grid: ResponseGrid,
    budget: PrecomputeBudget | None,
) -> ResponseSetRecord:
    """The empty set a new job fills (not added to any session), once its cost is within ``budget``."""
    try:
        deck = beam(bridge)
        rs = empty_response_set(model, deck, grid)
    except (ResponseError, ValueError) as exc:
        raise Invalid("body", str(exc)) from None
    if budget is not None:
        check_budget(estimate_set(model, deck, rs), budget)
    return ResponseSetRecord(
        bridge_id=bridge.id,
        vehicle_id=vehicle_id,
        grid=grid.as_dict(),
        header=json.dumps(set_header(rs)),
        model_fingerprint=rs.model_fingerprint,
        n_blocks=grid.n_speeds,
    )


def queue_job(*, session: Session, key: str, record: ResponseSetRecord, api_key_id: str | None) -> Job:
    """A queued job filling ``record``; if another request queued one for the same key meanwhile
    (the partial unique index refuses the second), that one instead."""
    try:
        with session.begin_nested():
            session.add(record)
            session.flush()
            job = Job(request_key=key, set_id=record.id, api_key_id=api_key_id)
            session.add(job)
            session.flush()
    except IntegrityError:
        raced = _job_for_key(session, key)
        if raced is None:
            raise
        return raced
    return job


def queue_jobs(
    *, session: Session, new: list[tuple[str, ResponseSetRecord]], api_key_id: str | None
) -> dict[str, Job]:
    """`queue_job` for many keys at once, by key: one insert of the sets and one of the jobs (a
    campaign queued job by job, each with its own lookups and two flushes, took ~10 ms a job);
    if another request queued one of the keys meanwhile, the keys are queued one by one instead."""
    try:
        with session.begin_nested():
            session.add_all([record for _, record in new])
            session.flush()
            jobs = {key: Job(request_key=key, set_id=record.id, api_key_id=api_key_id) for key, record in new}
            session.add_all(jobs.values())
            session.flush()
        return jobs
    except IntegrityError:
        return {
            key: queue_job(session=session, key=key, record=_fresh(record), api_key_id=api_key_id)
            for key, record in new
        }


def _fresh(record: ResponseSetRecord) -> ResponseSetRecord:
    """A new, unsaved copy of a set that a rolled-back insert had flushed."""
    return ResponseSetRecord(
        bridge_id=record.bridge_id,
        vehicle_id=record.vehicle_id,
        grid=record.grid,
        header=record.header,
        model_fingerprint=record.model_fingerprint,
        n_blocks=record.n_blocks,
    )


def jobs_for_keys(session: Session, keys: Collection[str]) -> dict[str, Job]:
    """`_job_for_key` for many keys in a few queries: the queued or running job of each key, else
    its newest done job whose set is complete."""
    out: dict[str, Job] = {}
    keys = list(dict.fromkeys(keys))
    for start in range(0, len(keys), 500):  # bounded IN lists
        chunk = keys[start : start + 500]
        done = session.scalars(
            select(Job)
            .join(ResponseSetRecord, ResponseSetRecord.id == Job.set_id)
            .where(Job.request_key.in_(chunk), Job.state == "done", ResponseSetRecord.complete)
            .order_by(Job.finished_at)
        )
        out.update({job.request_key: job for job in done})  # the newest last
        active = session.scalars(
            select(Job).where(Job.request_key.in_(chunk), Job.state.in_(("queued", "running")))
        )
        out.update({job.request_key: job for job in active})
    return out


def check_queue(*, session: Session, api_key_id: str | None, new_jobs: int, budget: PrecomputeBudget) -> None:
    """Refuse ``new_jobs`` more queued jobs beyond the budget's bounds: `Invalid` when they could
    never fit, `TooManyQueued` (429) when the key's own queued jobs and these would pass its
    bound, `JobQueueFull` (503) when all keys' would.  ``api_key_id`` None is the environment's
    admin key (and the command line).  Two requests at once may together pass a bound by the
    smaller's jobs: it bounds the queue's growth, it is not a lock."""
    for bound, setting in (
        (budget.max_queued_per_key, "BFD_JOB_QUEUE_PER_KEY"),
        (budget.max_queued, "BFD_JOB_QUEUE"),
    ):
        if bound is not None and new_jobs > bound:
            raise Invalid(
                "body", f"{new_jobs} new jobs, more than may be queued at once ({bound}, {setting}): split it"
            )
    queued = Job.state == "queued"
    if budget.max_queued_per_key is not None:
        own = Job.api_key_id.is_(None) if api_key_id is None else Job.api_key_id == api_key_id
        n = session.scalar(select(func.count(Job.id)).where(queued, own)) or 0
        if n + new_jobs > budget.max_queued_per_key:
            raise TooManyQueued(
                f"this key has {n} jobs queued; {new_jobs} more would pass its bound of "
                f"{budget.max_queued_per_key} (BFD_JOB_QUEUE_PER_KEY): cancel some "
                "(DELETE /v1/jobs/{id} or /v1/campaigns/{id}) or wait for them to run",
                headers={"Retry-After": str(QUEUE_RETRY_AFTER_S)},
            )
    if budget.max_queued is not None:
        n = session.scalar(select(func.count(Job.id)).where(queued)) or 0
        if n + new_jobs > budget.max_queued:
            raise JobQueueFull(
                f"{n} jobs are queued; {new_jobs} more would pass the bound of {budget.max_queued} "
                "(BFD_JOB_QUEUE) for all keys together: try again once some have run",
                headers={"Retry-After": str(QUEUE_RETRY_AFTER_S)},
            )


# a job takes a minute or two (the default set ~100 s on one core): the queue drains no faster
QUEUE_RETRY_AFTER_S = 60


def _job_for_key(session: Session, key: str) -> Job | None:
    active = session.scalars(
        select(Job).where(Job.request_key == key, Job.state.in_(("queued", "running")))
    ).first()
    if active is not None:
        return active
    return session.scalars(
        select(Job)
        .join(ResponseSetRecord, ResponseSetRecord.id == Job.set_id)
        .where(Job.request_key == key, Job.state == "done", ResponseSetRecord.complete)
        .order_by(Job.finished_at.desc())
    ).first()


def get_job(*, session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id!r} not found")
    return job


def claim_job(*, session: Session, worker: str, lease_s: float) -> Job | None:
    """Take the oldest queued job, or a running one whose worker stopped reporting.

    The candidate is selected (``FOR UPDATE SKIP LOCKED`` on PostgreSQL, so concurrent workers
    skip each other's row) and then taken by a conditional UPDATE that only succeeds if nobody
    changed its state and heartbeat meanwhile (the guard on SQLite, which has no row locks).
    """
    stale = utcnow() - timedelta(seconds=lease_s)
    candidate = session.scalars(
        select(Job)
        .where(or_(Job.state == "queued", (Job.state == "running") & (Job.heartbeat_at < stale)))
        .order_by(Job.created_at)
        .limit(1)
        .with_for_update(skip_locked=True)
    ).first()
    if candidate is None:
        return None
    now = utcnow()
    beat = candidate.heartbeat_at
    same_beat = Job.heartbeat_at.is_(None) if beat is None else Job.heartbeat_at == beat
    taken = session.execute(
        update(Job)
        .where(Job.id == candidate.id, Job.state == candidate.state, same_beat)
        .values(
            state="running",
            worker=worker,
            attempts=Job.attempts + 1,
            started_at=now,
            heartbeat_at=now,
            error=None,
        )
        .execution_options(synchronize_session=False)
    )
    if taken.rowcount != 1:  # type: ignore[attr-defined]
        return None
    session.refresh(candidate)
    return candidate


def block_tasks(*, session: Session, job: Job) -> list[BlockTask]:
    """The blocks of the job's set that are not stored yet, or not intact: a resumed job computes
    a damaged stored block again rather than finishing a set that no query could use."""
    record = session.get(ResponseSetRecord, job.set_id)
    assert record is not None
    bridge = get_bridge(session=session, bridge_id=record.bridge_id)
    vehicle = get_vehicle(session=session, vehicle_id=record.vehicle_id)
    done, damaged = set(), []
    rows = session.execute(
        select(
            ResponseBlockRecord.id,
            ResponseBlockRecord.speed_index,
            ResponseBlockRecord.data,
            ResponseBlockRecord.sha256,
        )
        .where(ResponseBlockRecord.set_id == record.id)
        .execution_options(yield_per=4)  # a few blocks in memory at a time, not the whole set
    )
    for row_id, speed_index, data, sha256 in rows:
        if intact(data, sha256):
            done.add(speed_index)
        else:
            damaged.append(row_id)
            log.error(
                "job %s: stored block %d of set %s is damaged; computing it again",
                job.id,
                speed_index,
                record.id,
            )
    if damaged:
        session.execute(delete(ResponseBlockRecord).where(ResponseBlockRecord.id.in_(damaged)))
    bridge_data = dataclasses.asdict(beam(bridge))  # plain data, so it pickles to Dask workers
    return [
        BlockTask(record.id, i, bridge_data, vehicle.preset, dict(vehicle.parameters), dict(record.grid))
        for i in range(record.n_blocks)
        if i not in done
    ]


class JobCancelled(Exception):
    """The job was cancelled (`cancel_job`): its worker stops and stores nothing more."""


def store_block(*, session: Session, job_id: str, set_id: str, speed_index: int, data: bytes) -> float:
    """Write a block once (a second write of the same node is ignored), beat the job's heartbeat
    and return its progress (stored blocks / all blocks).  A job that is done or failed keeps its
    progress and heartbeat: a slow worker whose job was taken over and finished by another may
    still be storing, and a finished set that was withdrawn would otherwise show as done at 67 %.
    A cancelled job's block is not stored: `JobCancelled`, and the worker stops."""
    if session.scalar(select(Job.state).where(Job.id == job_id)) == "cancelled":
        raise JobCancelled(job_id)
    record = session.get(ResponseSetRecord, set_id)
    assert record is not None
    block = decode_block(data)  # never store what cannot be read back
    rs = response_set_from_header(json.loads(record.header))
    check_block_fits(rs, block)
    exists = session.scalar(
        select(ResponseBlockRecord.id).where(
            ResponseBlockRecord.set_id == set_id, ResponseBlockRecord.speed_index == speed_index
        )
    )
    if exists is None:
        try:
            with session.begin_nested():
                session.add(
                    ResponseBlockRecord(
                        set_id=set_id,
                        speed_index=speed_index,
                        data=data,
                        sha256=hashlib.sha256(data).hexdigest(),
                    )
                )
        except IntegrityError:
            pass  # another worker stored it first: the bytes are the same
    n = (
        session.scalar(select(func.count(ResponseBlockRecord.id)).where(ResponseBlockRecord.set_id == set_id))
        or 0
    )
    progress = n / record.n_blocks
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state.in_(("queued", "running")))
        .values(progress=progress, heartbeat_at=utcnow())
    )
    return progress


def finish_job(*, session: Session, job_id: str) -> str:
    """Mark the job done and its set complete, once every block is stored; returns the job's
    state.  A job already done is left as it is: when a slow worker's job was taken over, both
    workers finish it, and the second finish must not re-date the set (queries use the newest
    complete set) nor bring back a set the API withdrew since.  A cancelled job stays cancelled
    and its set incomplete, so no query uses it.  The conditional UPDATE makes one of two
    finishers at once (or a finisher and a cancel) the one."""
    job = get_job(session=session, job_id=job_id)
    if job.state in ("done", "cancelled"):
        return job.state
    record = session.get(ResponseSetRecord, job.set_id)
    assert record is not None
    n = (
        session.scalar(
            select(func.count(ResponseBlockRecord.id)).where(ResponseBlockRecord.set_id == record.id)
        )
        or 0
    )
    if n != record.n_blocks:
        raise RuntimeError(f"job {job_id}: {n} of {record.n_blocks} blocks stored; not finishing")
    now = utcnow()
    finished = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state.in_(("queued", "running", "failed")))
        .values(state="done", progress=1.0, error=None, finished_at=now, heartbeat_at=now)
        .execution_options(synchronize_session=False)
    )
    session.expire(job)
    if finished.rowcount != 1:  # type: ignore[attr-defined]
        return job.state  # another worker finished it, or it was cancelled, since our look
    record.complete, record.completed_at = True, now
    return "done"


def cancel_job(*, session: Session, job_id: str) -> Job:
    """Cancel a job that has not finished: a queued one is never claimed, a running one's worker
    stops at its next block or heartbeat (`store_block`, `cancelled_jobs`) and its set stays
    incomplete, so no query uses it; a new request for the same set then queues a new job.  A
    job cancelled already is left so; a done or failed one is `Finished` (409)."""
    job = get_job(session=session, job_id=job_id)
    if job.state in ("queued", "running"):
        session.execute(
            update(Job)
            .where(Job.id == job_id, Job.state.in_(("queued", "running")))
            .values(state="cancelled", finished_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        session.refresh(job)  # a finish between our look and the UPDATE wins: done
    if job.state in ("done", "failed"):
        raise Finished(f"job {job_id} is {job.state}; only a queued or running job can be cancelled")
    return job


def cancelled_jobs(*, session: Session, job_ids: Collection[str]) -> set[str]:
    """Those of ``job_ids`` that were cancelled (a worker holding them stops)."""
    if not job_ids:
        return set()
    return set(session.scalars(select(Job.id).where(Job.id.in_(list(job_ids)), Job.state == "cancelled")))


def beat_jobs(*, session: Session, worker: str, job_ids: Collection[str]) -> int:
    """Beat the heartbeat of the running jobs that ``worker`` still holds, so that a job whose
    blocks wait on a busy cluster behind another job's is not taken over as if its worker had died.
    A job another worker took over (its ``worker`` changed) or that ended is left alone.  Returns
    the number of jobs beaten."""
    if not job_ids:
        return 0
    beaten = session.execute(
        update(Job)
        .where(Job.id.in_(list(job_ids)), Job.state == "running", Job.worker == worker)
        .values(heartbeat_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    return int(beaten.rowcount)  # type: ignore[attr-defined]


def release_job(*, session: Session, job_id: str) -> None:
    """Give a running job back to the queue (its worker is stopping): the next claim resumes it
    at once with the blocks still missing, without waiting out the lease."""
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state == "running")
        .values(state="queued", worker=None, heartbeat_at=utcnow())
    )


def fail_job(*, session: Session, job_id: str, speed_index: int | None, reason: str) -> None:
    """Mark the job failed.  Its error is shown to client keys, so it says only which block failed
    and ``reason`` (the caller's words, never an exception's text, which can hold database URLs
    and worker addresses: that detail belongs in the worker's log), and the job id to quote."""
    job = get_job(session=session, job_id=job_id)
    record = session.get(ResponseSetRecord, job.set_id)
    assert record is not None
    where = "a block" if speed_index is None else f"block {speed_index + 1} of {record.n_blocks}"
    error = f"{where} {reason}; quote job {job_id} to an administrator (the details are in the worker's log)"
    now = utcnow()
    # a job cancelled, or finished by the worker that took it over, meanwhile stays so
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state.in_(("queued", "running")))
        .values(state="failed", error=error, finished_at=now, heartbeat_at=now)
        .execution_options(synchronize_session=False)
    )
    session.expire(job)


# the speeds a precompute request may ask for (app.formats.inputs.Speed), and its default range when
# neither the request nor the bridge names one
SPEED_RANGE_KMH = (10.0, 200.0)
DEFAULT_SPEED_RANGE_KMH = (60.0, 120.0)


@dataclass(frozen=True)
class SetListing:
    """A response set of a bridge as its owner sees it: what it covers, how much of it is stored
    (blocks and their bytes in the database) and its newest job."""

    record: ResponseSetRecord
    blocks_stored: int
    stored_bytes: int
    job: Job | None


def bridge_sets(*, session: Session, bridge_id: str) -> list[SetListing]:
    """The bridge's response sets, newest first, in three queries whatever their number."""
    get_bridge(session=session, bridge_id=bridge_id)
    records = list(
        session.scalars(
            select(ResponseSetRecord)
            .where(ResponseSetRecord.bridge_id == bridge_id)
            .order_by(ResponseSetRecord.created_at.desc(), ResponseSetRecord.id)
        )
    )
    ids = [r.id for r in records]
    stored = {
        set_id: (int(n), int(size or 0))
        for set_id, n, size in session.execute(
            select(
                ResponseBlockRecord.set_id,
                func.count(ResponseBlockRecord.id),
                func.sum(func.length(ResponseBlockRecord.data)),
            )
            .where(ResponseBlockRecord.set_id.in_(ids))
            .group_by(ResponseBlockRecord.set_id)
        )
    }
    newest: dict[str, Job] = {}
    for job in session.scalars(select(Job).where(Job.set_id.in_(ids)).order_by(Job.created_at, Job.id)):
        newest[job.set_id] = job  # the last one of each set is its newest
    return [SetListing(r, *stored.get(r.id, (0, 0)), newest.get(r.id)) for r in records]


def covering_ranges(*, session: Session, bridge_id: str, vehicle_id: str) -> list[tuple[str, float, float]]:
    """(set id, lowest, highest speed) of the complete sets, newest first: one query, no row
    objects (the hot path of optimal-damping)."""
    rows = session.execute(
        select(ResponseSetRecord.id, ResponseSetRecord.grid)
        .where(
            ResponseSetRecord.bridge_id == bridge_id,
            ResponseSetRecord.vehicle_id == vehicle_id,
            ResponseSetRecord.complete,
        )
        .order_by(ResponseSetRecord.completed_at.desc())
    )
    return [(str(i), float(g["speed_min_kmh"]), float(g["speed_max_kmh"])) for i, g in rows]


def pick_set(
    ranges: list[tuple[str, float, float]],
    bridge_id: str,
    vehicle_id: str,
    speed_kmh: float,
    speed_uncertainty_kmh: float = 0.0,
) -> str:
    """The newest of ``covering_ranges`` that covers the speed band (speed +/- uncertainty), or
    NotPrecomputed with the request that would cover it."""
    lo, hi = speed_kmh - speed_uncertainty_kmh, speed_kmh + speed_uncertainty_kmh
    for set_id, set_lo, set_hi in ranges:
        if set_lo - 1e-9 <= lo and hi <= set_hi + 1e-9:
            return set_id
    _not_precomputed(bridge_id, vehicle_id, speed_kmh, speed_uncertainty_kmh)


def _not_precomputed(
    bridge_id: str, vehicle_id: str, speed_kmh: float, speed_uncertainty_kmh: float = 0.0
) -> NoReturn:
    lo, hi = speed_kmh - speed_uncertainty_kmh, speed_kmh + speed_uncertainty_kmh
    if lo < SPEED_RANGE_KMH[0] or hi > SPEED_RANGE_KMH[1]:
        # no set can cover it: asking for a precompute would only come back here
        raise Invalid(
            "speed_uncertainty_kmh",
            f"the band {lo:g}-{hi:g} km/h (speed_kmh +/- speed_uncertainty_kmh) "
            f"reaches outside the {SPEED_RANGE_KMH[0]:g}-{SPEED_RANGE_KMH[1]:g} km/h a response set "
            "may cover; narrow it",
        )
    what = f"{speed_kmh:g} km/h" if speed_uncertainty_kmh == 0 else f"the band {lo:g}-{hi:g} km/h"
    raise NotPrecomputed(
        f"no finished precompute of bridge {bridge_id!r} and vehicle {vehicle_id!r} covers {what}",
        precompute={
            "method": "POST",
            "path": f"/v1/bridges/{bridge_id}/precompute",
            "body": {"vehicle_id": vehicle_id, "speed_kmh": {"min": min(60.0, lo), "max": max(120.0, hi)}},
        },
    )
