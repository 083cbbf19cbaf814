"""`bfd worker`: claim precompute jobs from the database and compute their blocks on Dask.

A job is split into one task per missing block (speed node).  Tasks run on a Dask LocalCluster by
default, or on the scheduler at ``BFD_DASK_SCHEDULER``; Dask retries a failing task
``BFD_BLOCK_RETRIES`` times, after which the job fails: its public error says which block failed
and how in a few words, the exception and its traceback go to this worker's log.  Each finished block
is stored at once, so a worker killed mid-job loses at most the blocks in flight: the next worker
to claim the job (after its lease expires) computes only the blocks that are missing.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Collection, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, as_completed
from concurrent.futures import wait as wait_futures
from typing import Any

from sqlalchemy.exc import OperationalError, SQLAlchemyError

from app.blas import one_blas_thread
from app.physics.response_codec import ResponseFormatError
from app.service.precompute import (
    BlockTask,
    JobCancelled,
    beat_jobs,
    block_tasks,
    cancelled_jobs,
    claim_job,
    fail_job,
    finish_job,
    get_job,
    release_job,
    store_block,
)
from app.settings import Settings
from app.store.db import session_for, session_scope

log = logging.getLogger("bfd.worker")
# Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, so glibc hands freed memory back to
# the OS at once; a block allocates and frees the same large arrays thousands of times, and paying
# the page faults every time made the default precompute on one Dask worker take 179.5 s instead
# of 109.4 s (benchmarks/precompute_e2e.py, before and after this setting).  Keep
# the memory instead: a worker's footprint stays at its peak (a few hundred MB).
WORKER_MALLOC = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 2**31,
    "distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": 2**31,
}


def make_client(settings: Settings) -> Any:
    """A Dask client: on the scheduler at ``BFD_DASK_SCHEDULER``, else on a LocalCluster of
    ``BFD_DASK_WORKERS`` single-threaded worker processes."""
    import dask
    from distributed import Client, LocalCluster

    if settings.dask_scheduler:
        return Client(settings.dask_scheduler)
    one_blas_thread()  # inherited by the worker processes
    dask.config.set(WORKER_MALLOC)
    cluster = LocalCluster(
        n_workers=settings.dask_workers, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return Client(cluster)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


# how long a stopping worker waits for the block in hand (a default block takes ~5 s of CPU)
STOP_GRACE_S = 60.0
CLOSE_TIMEOUT_S = 30.0


# what `_completed` yields in place of a future when the wait ends without one
STALLED = "stalled"  # stopping, and no block finished within the grace time
CANCELLED = "cancelled"  # the job was cancelled


def _completed(
    futures: list[Any], stop: threading.Event | None, cancel: threading.Event | None = None
) -> Iterator[Any]:
    """The futures as they finish (as `distributed.as_completed`), then `STALLED` once ``stop``
    has been set for `STOP_GRACE_S` with none finishing, or `CANCELLED` as soon as ``cancel`` is
    set: a wait that a stop or a cancel can end."""
    from distributed import wait

    pending, stopping_since = set(futures), None
    while pending:
        if cancel is not None and cancel.is_set():
            yield CANCELLED
            return
        try:
            done = wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            done = set()
        for future in done:
            pending.discard(future)
            yield future
        if stop is not None and stop.is_set():
            now = time.monotonic()
            if done or stopping_since is None:
                stopping_since = now
            elif now - stopping_since > STOP_GRACE_S:
                yield STALLED
                return


def run_job(
    job_id: str,
    client: Any,
    settings: Settings,
    compute: Callable[[BlockTask], bytes] | None = None,
    stop: threading.Event | None = None,
    cancel: threading.Event | None = None,
) -> str:
    """Compute and store the missing blocks of a claimed job; returns its final state.  Once
    ``stop`` is set it stores the block in hand, cancels the rest and gives the job back to the
    queue ("queued"): a stopping worker finishes in about one block's time and loses nothing.
    If no block finishes within `STOP_GRACE_S` of the stop (a stalled cluster), it gives the job
    back without waiting longer: the blocks stored stay, the rest are computed by the next run.
    A job cancelled meanwhile ("cancelled": its next block finds it so, or ``cancel`` is set by
    the heartbeat that saw it) drops its blocks in flight and stores nothing more."""

    if compute is None:
        from workers.tasks import compute_block_bytes

        compute = compute_block_bytes
    url, timeout = settings.database_url, settings.database_timeout_s
    with session_scope(url, timeout) as session:
        job = get_job(session=session, job_id=job_id)
        if job.state == "cancelled":
            return "cancelled"
        tasks = block_tasks(session=session, job=job)
        attempt = job.attempts
    log.info("job %s: %d blocks to compute", job_id, len(tasks))
    futures = {
        client.submit(
            compute,
            task,
            # per attempt: a key cancelled by a stopping run and resubmitted at once would be
            # taken by the scheduler as the cancelled task (seen: FutureCancelledError)
            key=f"block-{task.set_id}-{task.speed_index}-{attempt}",
            retries=settings.block_retries,
            pure=False,
        ): task
        for task in tasks
    }
    task: BlockTask | None = None
    try:
        for future in _completed(list(futures), stop, cancel):
            if future is CANCELLED:
                raise JobCancelled(job_id)
            if future is STALLED:
                for pending in futures:
                    pending.cancel()
                with session_scope(url, timeout) as session:
                    release_job(session=session, job_id=job_id)
                log.warning(
                    "job %s: stopping; no block finished in %.0f s, back in the queue", job_id, STOP_GRACE_S
                )
                return "queued"
            task = futures[future]
            data = future.result()
            with session_scope(url, timeout) as session:
                progress = store_block(
                    session=session,
                    job_id=job_id,
                    set_id=task.set_id,
                    speed_index=task.speed_index,
                    data=data,
                )
            log.info("job %s: block %d stored, %.0f %%", job_id, task.speed_index, 100 * progress)
            if stop is not None and stop.is_set() and progress < 1.0:
                for pending in futures:
                    pending.cancel()
                with session_scope(url, timeout) as session:
                    release_job(session=session, job_id=job_id)
                log.info("job %s: stopping; back in the queue with %.0f %% stored", job_id, 100 * progress)
                return "queued"
    except JobCancelled:
        for pending in futures:
            pending.cancel()
        log.info("job %s: cancelled; its blocks in flight dropped", job_id)
        return "cancelled"
    except Exception as exc:  # a task that failed after its retries, or a block that did not decode
        for pending in futures:
            pending.cancel()
        node = None if task is None else task.speed_index
        log.error("job %s failed at speed node %s", job_id, "?" if node is None else node, exc_info=True)
        reason = failure_reason(exc, attempts=settings.block_retries + 1)
        with session_scope(url, timeout) as session:
            fail_job(session=session, job_id=job_id, speed_index=node, reason=reason)
        return "failed"
    with session_scope(url, timeout) as session:
        state = finish_job(session=session, job_id=job_id)
    if state != "done":  # cancelled after its last block was stored
        log.info("job %s: %s before it was finished", job_id, state)
        return state
    log.info("job %s done", job_id)
    _fill_histories(settings, job_id)
    return "done"


def _fill_histories(settings: Settings, job_id: str) -> None:
    """The finished set's histories for its bridge's stored profile (app.store.histories), so that the
    first queries of that profile read no block.  Best effort: the job is done whatever happens
    here, and the queries make what is missing."""
    from app.service.queries import Caches, fill_histories
    from app.store.tables import ResponseSetRecord

    try:
        caches = Caches.for_settings(settings)
        with session_for(settings) as session:
            record = session.get(ResponseSetRecord, get_job(session=session, job_id=job_id).set_id)
            if record is not None:
                made = fill_histories(caches, session, record.bridge_id, [record.id])
                log.info("job %s: histories of the stored profile made for %d speed nodes", job_id, made)
    except Exception:
        log.warning("job %s: histories of the stored profile not made", job_id, exc_info=True)


def failure_reason(exc: Exception, attempts: int) -> str:
    """How a block failed, in words fit for any client key: the exception's type decides, its
    text (a database URL, a Dask worker's address) is never shown."""
    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError

    if isinstance(exc, KilledWorker):
        return "failed: the Dask workers computing it died"
    if isinstance(exc, CommClosedError):
        return "failed: the connection to the Dask scheduler was lost"
    if isinstance(exc, SQLAlchemyError):
        return "was computed but could not be stored: database error"
    if isinstance(exc, ResponseFormatError):
        return "failed: the computed block could not be read back"
    return f"failed after {attempts} attempts: computation error"


def claim_next(settings: Settings, name: str) -> str | None:
    try:
        with session_for(settings) as session:
            job = claim_job(session=session, worker=name, lease_s=settings.job_lease_s)
            return job.id if job is not None else None
    except OperationalError as exc:  # database busy or briefly away: try again next poll
        log.warning("could not claim a job: %s", exc.orig)
        return None


def run(
    settings: Settings,
    *,
    client: Any = None,
    stop: threading.Event | None = None,
    until_idle: bool = False,
    compute: Callable[[BlockTask], bytes] | None = None,
) -> int:
    """Claim and run jobs, up to ``BFD_WORKER_JOBS`` at once, until ``stop`` is set (or, with
    ``until_idle``, no job is left).  Returns the number of jobs run.

    Each job runs in a thread of its own and submits its blocks to the one Dask client; the
    scheduler runs the earlier job's blocks first, so jobs finish in the order they were claimed
    and a job's tail (fewer blocks left than Dask workers) is filled by the next job's blocks.
    This thread beats the heartbeat of every job held, every quarter lease: a job whose blocks wait
    behind another's stores none for a while, and must not look abandoned meanwhile."""
    stop = stop or threading.Event()
    own_client = client is None
    client = client or make_client(settings)
    name = worker_name()
    beat_every_s = settings.job_lease_s / 4
    held: dict[Future[str], str] = {}
    cancels: dict[str, threading.Event] = {}
    n = 0
    pool = ThreadPoolExecutor(max_workers=settings.worker_jobs, thread_name_prefix="bfd-job")
    try:
        last_beat = time.monotonic()
        while not stop.is_set():
            while len(held) < settings.worker_jobs and not stop.is_set():
                job_id = claim_next(settings, name)
                if job_id is None:
                    break
                log.info("claimed job %s", job_id)
                cancels[job_id] = threading.Event()
                held[pool.submit(run_job, job_id, client, settings, compute, stop, cancels[job_id])] = job_id
            if not held:
                if until_idle:
                    break
                stop.wait(settings.worker_poll_s)
                continue
            finished, _ = wait_futures(
                list(held), timeout=settings.worker_poll_s, return_when=FIRST_COMPLETED
            )
            for future in finished:
                job_id = held.pop(future)
                cancels.pop(job_id, None)
                n += _ended(future, job_id)
            if time.monotonic() - last_beat >= beat_every_s:
                last_beat = time.monotonic()
                for job_id in _beat(settings, name, held.values()):
                    cancels[job_id].set()
        for future in as_completed(list(held)):  # stopping: each job stores its block in hand
            n += _ended(future, held.pop(future))
    finally:
        pool.shutdown(wait=True)
        if own_client:
            cluster = getattr(client, "cluster", None)
            client.close(timeout=CLOSE_TIMEOUT_S)
            if cluster is not None:
                try:  # a stalled cluster must not keep a stopping worker alive
                    cluster.close(timeout=CLOSE_TIMEOUT_S)
                except TimeoutError:
                    log.warning("the Dask cluster did not close in %.0f s", CLOSE_TIMEOUT_S)
    return n


def _ended(future: Future[str], job_id: str) -> int:
    """1 for a job that ran to an end (done, failed or given back).  A job whose run raised (its
    database went away between two blocks, say) is logged and left as it is: no longer beaten, it
    is claimed again once its lease runs out, and resumes from the blocks it stored."""
    try:
        future.result()
        return 1
    except Exception:
        log.error(
            "job %s: the run stopped on an error; it resumes once its lease runs out", job_id, exc_info=True
        )
        return 0


def _beat(settings: Settings, name: str, job_ids: Collection[str]) -> set[str]:
    """Beat the held jobs' heartbeat; returns those of them that were cancelled (their runs stop
    now, not at their next block, which a busy cluster may hold up for long)."""
    try:
        with session_for(settings) as session:
            beat_jobs(session=session, worker=name, job_ids=list(job_ids))
            return cancelled_jobs(session=session, job_ids=list(job_ids))
    except SQLAlchemyError as exc:  # the next beat, or the next block stored, tries again
        log.warning("could not beat the jobs' heartbeat: %s", exc)
        return set()


def main(settings: Settings) -> None:
    """Entry point of `bfd worker`: runs until SIGINT/SIGTERM."""
    import signal

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    log.info("worker %s polling %s", worker_name(), _safe_url(settings.database_url))
    started = time.perf_counter()
    n = run(settings, stop=stop)
    log.info("worker stopping after %d jobs, %.0f s", n, time.perf_counter() - started)


def _safe_url(url: str) -> str:
    """The database URL without its password, for logs."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)
