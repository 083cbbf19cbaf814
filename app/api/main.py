"""The FastAPI application: routers, error bodies, the response-set cache, health."""

from __future__ import annotations

import gc
import multiprocessing
import os
import re
import signal
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse, Response
from sqlalchemy import text
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

from app.api import bridges, catalog_routes, compute
from app.api.admission import ClientGone
from app.api.cache import LruCache, ResponseSetCache, TtlCache
from app.api.compute import LOOKUP_TTL_S, lanes
from app.api.gate import KEY_CACHE_S, Gate, KeyCache
from app.api.limits import RateLimiter
from app.api.pool import offload_pool
from app.api.schemas import ErrorOut, HealthOut
from app.db import get_engine
from app.errors import ServiceError
from app.physics.response_codec import ResponseFormatError
from app.settings import Settings, get_settings

DESCRIPTION = """Bridge-Friendly Damping: the drive-axle damping a heavy truck should set before a
short-span bridge so that the bridge is loaded as little as possible.  Authenticate with the
`X-API-Key` header.  Errors are JSON `{"detail": "..."}`: 422 names the field, 404 an unknown id,
409 says which precompute would cover the request."""


def _field(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc]
    return ".".join(parts) if parts else "body"


def _validation_message(exc: RequestValidationError) -> str:
    err = exc.errors()[0]
    if err["type"] == "json_invalid":  # its loc is (body, character position), not a field
        reason = (err.get("ctx") or {}).get("error", "")
        return f"body: not valid JSON at character {err['loc'][-1]}" + (f": {reason}" if reason else "")
    got = err.get("input")
    shown = "" if got is None or isinstance(got, dict | list) else f" (got {str(got)[:60]})"
    return f"{_field(tuple(err['loc']))}: {err['msg']}{shown}"


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in {
        401: "missing or unknown X-API-Key",
        403: "a client key on an admin endpoint",
        404: "unknown id",
        413: "request body over the endpoint's limit (BFD_MAX_JSON_BODY_BYTES; profile uploads: "
        "BFD_MAX_BODY_BYTES)",
        415: "a profile upload in an unknown format",
        422: "invalid input: `detail` names the field and the reason",
        429: "over the key's rate limit, or the key has as many requests waiting as it may: see Retry-After",
        503: "the database is unreachable, or the compute queue is full or its wait over the deadline "
        "(see Retry-After), or a stored response set failed its checks",
    }.items()
}


def _allowed_methods(app: FastAPI, path: str) -> str:
    patterns: list[tuple[re.Pattern[str], str]] | None = getattr(app.state, "allow_patterns", None)
    if patterns is None:
        patterns = [
            (re.compile(re.sub(r"\{[^}]+\}", "[^/]+", template)), ", ".join(m.upper() for m in ops))
            for template, ops in app.openapi()["paths"].items()
        ]
        app.state.allow_patterns = patterns
    return next((methods for pattern, methods in patterns if pattern.fullmatch(path)), "")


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


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    pool = offload_pool(settings.verify_processes)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        pool.warm()  # its processes import numpy and the physics while the server starts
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
    )
    app.state.settings = settings
    app.state.cache = ResponseSetCache(settings.cache_bytes)
    app.state.profiles = LruCache(256)
    app.state.lookups = TtlCache(LOOKUP_TTL_S)
    app.state.lanes = lanes(settings)
    app.state.pool = pool
    app.state.parse_pool = offload_pool(1, max_tasks_per_child=1)  # uploads: a fresh process each
    app.state.keys = KeyCache(KEY_CACHE_S)
    app.state.rate = RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst)
    # outermost last: proxy headers give the gate the real client, CORS answers preflights and
    # labels the gate's refusals too
    app.add_middleware(Gate, api=app, routers=[m.router for m in (bridges, compute, catalog_routes)])
    if settings.cors_origin_list:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origin_list,
            allow_methods=["GET", "POST", "PUT", "DELETE"],
            allow_headers=["X-API-Key", "Content-Type"],
        )
    if settings.trusted_proxy_list:
        app.add_middleware(ProxyHeadersMiddleware, trusted_hosts=settings.trusted_proxy_list)
    for module in (bridges, compute, catalog_routes):
        app.include_router(module.router)

    @app.exception_handler(ServiceError)
    async def service_error(_: Request, exc: ServiceError) -> JSONResponse:
        return JSONResponse(
            {"detail": exc.message, **exc.detail}, status_code=exc.status, headers=exc.headers
        )

    @app.exception_handler(ClientGone)
    async def client_gone(_: Request, exc: ClientGone) -> Response:
        return Response(status_code=499)  # nginx's "client closed request": nobody reads it

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
            # bytes that are not text: invalid input like any other, named as the body
            return JSONResponse({"detail": "body: not readable as JSON or text (UTF-8)"}, status_code=422)
        if exc.status_code == 405:
            # Starlette names only the first matching route's methods; name all of the path's
            allowed = _allowed_methods(app, request.url.path)
            return JSONResponse({"detail": "Method Not Allowed"}, status_code=405, headers={"Allow": allowed})
        return await http_exception_handler(request, exc)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()[:20]]
        return JSONResponse({"detail": _validation_message(exc), "errors": errors}, status_code=422)

    @app.exception_handler(OperationalError)
    async def database_down(_: Request, exc: OperationalError) -> JSONResponse:
        return JSONResponse(
            {"detail": "the database is not reachable; try again shortly"},
            status_code=503,
            headers={"Retry-After": "2"},
        )

    @app.exception_handler(ResponseFormatError)
    async def corrupted(_: Request, exc: ResponseFormatError) -> JSONResponse:
        return JSONResponse({"detail": f"the stored response set cannot be used: {exc}"}, status_code=503)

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
