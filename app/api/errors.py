"""Errors as HTTP answers: one table from error type to status, the error bodies of the OpenAPI
document, and the handlers that write them.  Every error body is JSON ``{"detail": "..."}``; a 422
names the field first (``"<field>: <problem>"``)."""

from __future__ import annotations

import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.admission import Busy, ClientGone, TooManyWaiting
from app.api.pool import OffloadFailed
from app.api.schemas import ErrorOut
from app.errors import (
    Conflict,
    Finished,
    Forbidden,
    Invalid,
    JobQueueFull,
    NotFound,
    NotPrecomputed,
    ServiceError,
    TooManyQueued,
    UnsupportedMedia,
)
from app.formats.json_input import too_deep
from app.physics.response_codec import ResponseFormatError
from app.store.sets import SetTooLarge

# the status of each error type (a subclass takes its nearest listed base's)
STATUS: dict[type[Exception], int] = {
    Forbidden: 403,
    NotFound: 404,
    NotPrecomputed: 409,
    Conflict: 409,
    Finished: 409,
    UnsupportedMedia: 415,
    Invalid: 422,
    TooManyWaiting: 429,
    TooManyQueued: 429,
    ClientGone: 499,  # nginx's "client closed request": nobody reads it
    Busy: 503,
    JobQueueFull: 503,
    OffloadFailed: 503,
    SetTooLarge: 503,
    OperationalError: 503,
    ResponseFormatError: 503,
}


def status_of(exc: Exception) -> int:
    """The status of ``exc`` in `STATUS`; a service error of no listed type is a bug (500)."""
    return next((STATUS[t] for t in type(exc).__mro__ if t in STATUS), 500)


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
        429: "over the key's rate limit, or the key has as many requests waiting (or precompute jobs "
        "queued) as it may: see Retry-After",
        503: "the database is unreachable, or the compute or job queue is full or its wait over the "
        "deadline (see Retry-After), or a stored response set failed its checks",
    }.items()
}


def _text(value: Any) -> str:
    """``value`` as text that UTF-8 can write: a lone surrogate of the client's JSON (``"\\udc00"``)
    made the answer itself fail, a 500 with a traceback in the log per request."""
    return str(value).encode("utf-8", "backslashreplace").decode("utf-8")


def _field(loc: tuple[Any, ...]) -> str:
    parts = [_text(p) for p in loc]
    return ".".join(parts) if parts else "body"


def _validation_message(exc: RequestValidationError) -> str:
    err = exc.errors()[0]
    if err["type"] == "json_invalid":  # its loc is (body, character position), not a field
        reason = (err.get("ctx") or {}).get("error", "")
        return f"body: not valid JSON at character {err['loc'][-1]}" + (f": {reason}" if reason else "")
    got = err.get("input")
    shown = "" if got is None or isinstance(got, dict | list) else f" (got {_text(got)[:60]})"
    return f"{_field(tuple(err['loc']))}: {_text(err['msg'])}{shown}"


def _allowed_methods(app: FastAPI, path: str) -> str:
    patterns: list[tuple[re.Pattern[str], str]] | None = getattr(app.state, "allow_patterns", None)
    if patterns is None:
        patterns = [
            (re.compile(re.sub(r"\{[^}]+\}", "[^/]+", template)), ", ".join(m.upper() for m in ops))
            for template, ops in app.openapi()["paths"].items()
        ]
        app.state.allow_patterns = patterns
    return next((methods for pattern, methods in patterns if pattern.fullmatch(path)), "")


def error_body(exc: Exception) -> dict[str, Any] | None:
    """The JSON body a failed call answers for ``exc``, or None for an exception that is not one
    of the service's outcomes (a bug: the caller lets it raise).  The handlers below and the
    items of a batch (app.api.fleet) say the same thing for the same error."""
    if isinstance(exc, ServiceError):
        return {"detail": exc.message, **exc.detail}
    if isinstance(exc, OperationalError):
        return {"detail": "the database is not reachable; try again shortly"}
    if isinstance(exc, ResponseFormatError):
        return {"detail": f"the stored response set cannot be used: {exc}"}
    return None


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def service_error(_: Request, exc: ServiceError) -> JSONResponse:
        return JSONResponse(error_body(exc), status_code=status_of(exc), headers=exc.headers)

    @app.exception_handler(ClientGone)
    async def client_gone(_: Request, exc: ClientGone) -> Response:
        return Response(status_code=status_of(exc))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
            if isinstance(exc.__cause__, RecursionError):  # FastAPI's json.loads, as app.formats.json_input's
                return JSONResponse({"detail": too_deep().message}, status_code=status_of(too_deep()))
            # bytes that are not text: invalid input like any other, named as the body
            return JSONResponse({"detail": "body: not readable as JSON or text (UTF-8)"}, status_code=422)
        if exc.status_code == 405:
            # Starlette names only the first matching route's methods; name all of the path's
            allowed = _allowed_methods(app, request.url.path)
            return JSONResponse({"detail": "Method Not Allowed"}, status_code=405, headers={"Allow": allowed})
        return await http_exception_handler(request, exc)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {
                "loc": [p if isinstance(p, int) else _text(p) for p in e["loc"]],
                "msg": _text(e["msg"]),
                "type": e["type"],
            }
            for e in exc.errors()[:20]
        ]
        return JSONResponse({"detail": _validation_message(exc), "errors": errors}, status_code=422)

    @app.exception_handler(OperationalError)
    async def database_down(_: Request, exc: OperationalError) -> JSONResponse:
        return JSONResponse(error_body(exc), status_code=status_of(exc), headers={"Retry-After": "2"})

    @app.exception_handler(ResponseFormatError)
    async def corrupted(_: Request, exc: ResponseFormatError) -> JSONResponse:
        return JSONResponse(error_body(exc), status_code=status_of(exc))
