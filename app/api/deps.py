"""Dependencies: the settings, one session per request (commit on success, rollback on error), and
what a route requires of its caller.  The key checks themselves run earlier, in the gate
(app.api.gate), from the headers alone; these dependencies declare a route's needs (the gate reads
them off the route) and hand the handler the caller the gate admitted."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated
from urllib.parse import parse_qs

from fastapi import Depends, HTTPException, Request
from fastapi.security import APIKeyHeader
from sqlalchemy.orm import Session

from app.service.keys import Principal
from app.settings import Settings
from app.store.db import session_for


async def get_app_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(get_app_settings)]


def get_session(settings: SettingsDep) -> Iterator[Session]:
    with session_for(settings) as session:
        yield session


# scope="function": commit (or roll back) before the response is sent, so a 201 means stored
SessionDep = Annotated[Session, Depends(get_session, scope="function")]


# async, all of them: a sync dependency would cost a thread hop per request
# in the OpenAPI document only (auto_error off): the gate has checked the key before routing
_key_header = APIKeyHeader(name="X-API-Key", auto_error=False)


def _admitted(request: Request) -> Principal:
    principal = getattr(request.state, "principal", None)
    if principal is None:  # only if the gate is not in front of this app
        raise HTTPException(status_code=401, detail="missing X-API-Key header")
    assert isinstance(principal, Principal)
    return principal


async def require_client(
    request: Request, _: Annotated[str | None, Depends(_key_header)] = None
) -> Principal:
    return _admitted(request)


async def require_admin(request: Request, _: Annotated[str | None, Depends(_key_header)] = None) -> Principal:
    principal = _admitted(request)
    if principal.role != "admin":
        raise HTTPException(status_code=403, detail="this endpoint needs an admin key")
    return principal


async def allow_large_body() -> None:
    """Declares that a route takes bodies up to BFD_MAX_BODY_BYTES (profile uploads); every
    other route is held to BFD_MAX_JSON_BODY_BYTES."""


class Weighs:
    """Declares what a request to a route takes from its key's rate bucket, in plain-query units
    (a verify costs as much CPU as hundreds of queries)."""

    def __init__(self, tokens: float) -> None:
        self.tokens = tokens

    async def __call__(self) -> None:
        return None


class WeighsRows:
    """Declares that a request takes a token per ``rows_per_token`` rows it asks for in the query
    parameter ``param`` (at least one), read by the gate from the query string: ``default`` when
    it is absent, ``most`` when it is not a number the route accepts (the route then refuses it)."""

    def __init__(self, param: str, rows_per_token: float, *, default: int, most: int) -> None:
        self.param, self.rows_per_token, self.default, self.most = param, rows_per_token, default, most

    def tokens(self, query_string: bytes) -> float:
        sent = parse_qs(query_string.decode("latin-1"), keep_blank_values=True).get(self.param, [])
        return max(1.0, max(map(self._rows, sent), default=self.default) / self.rows_per_token)

    def _rows(self, sent: str) -> int:
        # ASCII digits only, and short: int("²") and int("9" * 5000) raise
        if sent.isascii() and sent.isdigit() and len(sent) <= len(str(self.most)):
            return int(sent) if 1 <= int(sent) <= self.most else self.most
        return self.most

    async def __call__(self) -> None:
        return None


ClientKey = Annotated[Principal, Depends(require_client)]
AdminKey = Annotated[Principal, Depends(require_admin)]
LargeBody = Depends(allow_large_body)
