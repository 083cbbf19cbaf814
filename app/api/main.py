"""The FastAPI application: its state (caches, compute lanes, pools, keys, rate buckets), the gate
in front, the routers, health."""

from __future__ import annotations

import asyncio
import gc
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import OperationalError
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

from app.api import bridge_records, bridges, campaigns, compute, fleet, jobs, keys, store, vehicles
from app.api.compute import lanes
from app.api.console import console_app
from app.api.docs import install_docs
from app.api.errors import ERROR_RESPONSES, install_error_handlers
from app.api.gate import KEY_CACHE_S, Gate, KeyCache
from app.api.limits import RateLimiter
from app.api.pool import offload_pool
from app.api.schemas import HealthOut
from app.physics.dae import warm_up
from app.service.queries import Caches
from app.settings import Settings, get_settings
from app.store.cache import LruCache
from app.store.db import get_engine

# the longest a starting API process waits for its read process's imports (app.api.pool)
READ_READY_S = 60.0

ROUTERS = (bridges, bridge_records, compute, fleet, vehicles, jobs, campaigns, keys, store)
DESCRIPTION = """Bridge-Friendly Damping: the drive-axle damping a heavy truck should set before a
short-span bridge so that the bridge is loaded as little as possible.  Authenticate with the
`X-API-Key` header.  Errors are JSON `{"detail": "..."}`: 422 names the field, 404 an unknown id,
409 says which precompute would cover the request.  People: the [admin console](/console/) shows
bridges, profiles, precompute progress and the DAE curve in a browser."""


_frozen: list[bool] = []  # whether this process has frozen its startup objects


def create_supervised_app() -> FastAPI:
    """The app in one of the worker processes of `bfd serve --workers N`.  A worker outlives a
    supervisor killed with SIGKILL and keeps the port, so a restarted `bfd serve` could not bind
    it (measured: benchmarks/faults.py); each worker therefore stops itself once its parent is
    gone."""
    # the supervisor's pid as multiprocessing recorded it: this process may start after the
    # supervisor died (getppid() would then already name the reaper)
    spawner = multiprocessing.parent_process()
    parent = spawner.pid if spawner is not None and spawner.pid is not None else os.getppid()
    main_thread = threading.main_thread().ident
    assert main_thread is not None

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        # to the main thread, where uvicorn's handler starts its graceful shutdown (a signal the
        # kernel delivers to this thread instead may not wake the event loop)
        signal.pthread_kill(main_thread, signal.SIGTERM)

    threading.Thread(target=watch, name="bfd-parent-watch", daemon=True).start()
    return create_app()


# what a pool process imports before its first task: the modules its offloaded functions live in
# (verify's sweep; the read process's pages and outlines), and no more: each is a start's CPU
VERIFY_PRELOAD = ("app.physics.verify",)
READ_PRELOAD = ("app.api.reads",)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    nice = settings.pool_niceness
    pool = offload_pool(settings.verify_processes, preload=VERIFY_PRELOAD, niceness=nice)
    # pages of bridges, outlines: app.api.admission
    read_pool = offload_pool(1, kind="read", preload=READ_PRELOAD, niceness=nice)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        pool.warm()  # its processes import numpy and the physics while the server starts
        read_pool.warm()
        warm_up()  # the query's compiled loops, before the first query waits for them
        # a client's first page waited ~8 s for the read process's imports (low priority, on a
        # loaded machine): served once it has them, or after READ_READY_S whatever happens
        await asyncio.to_thread(read_pool.wait_ready, READ_READY_S)
        # everything imported so far lives as long as the process: out of the collector's sight,
        # so parsing a request's JSON no longer makes it walk them (a 1 MiB body of nested lists
        # took 0.74 s, nearly all of it garbage collection; 28 ms after the freeze).  Once per
        # process: apps made later (tests make hundreds) would be frozen too, and never freed
        if not _frozen:
            gc.collect()
            gc.freeze()
            _frozen.append(True)
        yield

    app = FastAPI(
        title="BFD - Bridge-Friendly Damping",
        version="0.1.0",
        description=DESCRIPTION,
        responses=ERROR_RESPONSES,
        lifespan=lifespan,
        docs_url=None,  # app.api.docs serves them, with no CDN
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.caches = Caches.for_settings(settings)
    app.state.lanes = lanes(settings)
    app.state.pool = pool
    app.state.read_pool = read_pool
    # uploads: a fresh process each
    app.state.parse_pool = offload_pool(1, max_tasks_per_child=1, niceness=nice)
    app.state.keys = KeyCache(KEY_CACHE_S)
    app.state.rate = RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst)
    app.state.outlines = LruCache(bridge_records.OUTLINES_KEPT)
    # outermost last: proxy headers give the gate the real client, CORS answers preflights and
    # labels the gate's refusals too
    app.add_middleware(Gate, api=app, routers=[m.router for m in ROUTERS])
    if settings.cors_origin_list:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origin_list,
            allow_methods=["GET", "POST", "PUT", "DELETE"],
            allow_headers=["X-API-Key", "Content-Type"],
        )
    if settings.trusted_proxy_list:
        app.add_middleware(ProxyHeadersMiddleware, trusted_hosts=settings.trusted_proxy_list)
    for module in ROUTERS:
        app.include_router(module.router)

    install_error_handlers(app)
    app.mount("/console", console_app(), name="console")
    install_docs(app)

    @app.get(
        "/healthz",
        tags=["health"],
        summary="Liveness and database reachability (no key needed)",
        response_model=HealthOut,
        responses={503: {"model": HealthOut, "description": "the database is unreachable"}},
    )
    def healthz() -> JSONResponse:
        try:
            with get_engine(settings.database_url, settings.database_timeout_s).connect() as connection:
                connection.execute(text("SELECT 1"))
        except OperationalError:
            return JSONResponse({"status": "degraded", "database": "unreachable"}, status_code=503)
        return JSONResponse({"status": "ok", "database": "ok"})

    return app
