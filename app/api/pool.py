"""CPU-heavy work that would hold the GIL runs in a pool of low-priority processes beside the API
process: full simulations (verify) and the parsing of large profile uploads.  In a thread of the
API process, a verify's Python time-step loop, or json.loads of a 32 MiB body (0.4 s in one C call
that never lets go of the GIL), would stall the event loop and the queries' thread; in a process of
its own at a lower scheduling priority it takes only the CPU that queries leave
(benchmarks/abuse.py measures a key's query latency while another key floods verify)."""

from __future__ import annotations

import asyncio
import importlib
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from app.blas import one_blas_thread
from app.errors import ServiceError

log = logging.getLogger(__name__)
T = TypeVar("T")


def _start_worker(parent: int, niceness: int) -> None:
    """In each pool process: a lower priority, one BLAS thread, and an end when the API process
    ends, however it ends (uvicorn re-raises SIGTERM after its shutdown, so the executor's exit
    handler never runs: seen, pool processes left running after their server had gone)."""
    one_blas_thread()
    os.nice(niceness)

    # the parent's pid comes from the parent: a pool process still starting up when its parent
    # died would read the reaper's pid from getppid() and wait for it for ever (seen)
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, name="bfd-parent-watch", daemon=True).start()


def _ready(modules: tuple[str, ...]) -> int:
    for name in modules:
        importlib.import_module(name)
    return os.getpid()


class OffloadFailed(ServiceError):
    """A pool process died twice under one request (killed, out of memory): 503, retry later."""


class OffloadPool:
    """Started on first use (most test apps never need it); its processes end with this one.
    ``max_tasks_per_child`` 1 gives each task a fresh process (a 32 MiB upload's parse leaves a
    process at 1.2 GB resident)."""

    def __init__(
        self,
        processes: int,
        max_tasks_per_child: int | None = None,
        preload: tuple[str, ...] = (),
        niceness: int = 10,
    ) -> None:
        self.processes = processes
        self.niceness = niceness
        self.preload = preload
        self.max_tasks_per_child = max_tasks_per_child
        self._executor: ProcessPoolExecutor | None = None
        self._readying: list[Future[int]] = []
        self._lock = threading.Lock()

    def _pool(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._executor is None:
                # spawn: never fork a process that runs threads (the event loop's, the queries')
                self._executor = ProcessPoolExecutor(
                    self.processes,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_start_worker,
                    initargs=(os.getpid(), self.niceness),
                    max_tasks_per_child=self.max_tasks_per_child,
                )
                if self.max_tasks_per_child is None:
                    self._readying = [
                        self._executor.submit(_ready, self.preload) for _ in range(self.processes)
                    ]
            return self._executor

    def warm(self) -> None:
        self._pool()

    def wait_ready(self, timeout_s: float) -> None:
        """Until the processes `warm` started have imported what their tasks need (at most
        ``timeout_s``): a read's first task in a process still importing waited ~8 s for it."""
        wait(self._readying, timeout=timeout_s)

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        executor = self._pool()
        try:
            return await asyncio.wrap_future(executor.submit(fn, *args))
        except BrokenProcessPool:
            # a pool process died (killed, out of memory): a new pool, and this request once more
            log.error("an offload process died; starting a new pool")
            with self._lock:
                if self._executor is executor:
                    self._executor = None
            executor.shutdown(wait=False, cancel_futures=True)
            try:
                return await asyncio.wrap_future(self._pool().submit(fn, *args))
            except BrokenProcessPool:
                raise OffloadFailed(
                    "the process running this request died twice; retry shortly",
                    headers={"Retry-After": "5"},
                ) from None


_pools: dict[tuple[str, int, int | None, int], OffloadPool] = {}


def offload_pool(
    processes: int,
    max_tasks_per_child: int | None = None,
    kind: str = "work",
    preload: tuple[str, ...] = (),
    niceness: int = 10,
) -> OffloadPool:
    """One pool of each kind per API process (apps made in one process, as in the tests, share it);
    ``kind`` keeps pools of the same shape apart (verify's and the reads' are each 1 process).
    ``preload`` names the modules a process imports as it starts, before its first task (the
    modules its tasks come from: the wiring names them, so this module imports none of them)."""
    key = (kind, processes, max_tasks_per_child, niceness)
    return _pools.setdefault(key, OffloadPool(processes, max_tasks_per_child, preload, niceness))
