"""The gate in front of routing: every request is authenticated, rate-limited and held to its
route's body limit from its headers alone, before a byte of its body is read.  (FastAPI reads and
parses a JSON body before any dependency runs, so a key check in a dependency comes too late: a
client with no key could make the server parse 32 MiB of nested JSON.)

What a route needs is read off its own dependencies (`require_client`, `require_admin`,
`allow_large_body`, `Weighs`, `WeighsRows`), so the route declares it once and the gate enforces it
first."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import anyio.to_thread
from fastapi import APIRouter, FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.deps import Weighs, WeighsRows, allow_large_body, require_admin, require_client
from app.api.limits import RateLimiter, retry_after_header
from app.keyhash import hash_key
from app.service.keys import Principal, authenticate
from app.settings import Settings
from app.store.db import session_for

# a key's principal is remembered this long, so a hot client costs no query per request; a revoked
# key is refused at once by the process that revoked it and within this time by every other one
KEY_CACHE_S = 10.0
# refusals held back at once per process (each an idle coroutine and an open connection)
MAX_HELD = 512
# a request's body costs a token of its key's budget per this many bytes (as declared), besides
# its route's cost: parsing JSON costs CPU in proportion to its size
BODY_BYTES_PER_TOKEN = 16 * 1024


class Refusal(NamedTuple):
    status: int
    detail: str
    headers: dict[str, str]
    hold_s: float = 0.0  # how long to hold the answer back (see Gate.held)


@dataclass(frozen=True)
class RoutePolicy:
    access: Literal["public", "client", "admin"]
    max_body_bytes: int
    cost: float  # tokens taken from the key's bucket, besides those for the body's size
    body_timeout_s: float
    rows: WeighsRows | None = None  # instead of ``cost``: by the rows the query string asks for

    def tokens(self, scope: Scope) -> float:
        return self.cost if self.rows is None else self.rows.tokens(scope.get("query_string", b""))


class KeyCache:
    """Principals of recently seen keys by key hash, each until the earlier of ``ttl_s`` from its
    lookup and the key's expiry; bounded, least recently seen first out."""

    def __init__(self, ttl_s: float, clock: Callable[[], float] = time.monotonic, max_items: int = 10_000):
        self.ttl_s = ttl_s
        self.clock = clock
        self.max_items = max_items
        self._items: OrderedDict[str, tuple[Principal, float]] = OrderedDict()
        self._revoked: dict[str, float] = {}  # key id -> until when it must not be remembered
        self._lock = threading.Lock()

    def get(self, digest: str) -> Principal | None:
        with self._lock:
            hit = self._items.get(digest)
            if hit is None:
                return None
            if hit[1] <= self.clock():
                del self._items[digest]
                return None
            self._items.move_to_end(digest)
            return hit[0]

    def put(self, digest: str, principal: Principal) -> None:
        now = self.clock()
        if principal.key_id is not None and self._revoked.get(principal.key_id, 0.0) > now:
            return  # a lookup that began before its revocation was stored: not remembered
        until = now + self.ttl_s
        if principal.expires_at is not None:
            until = min(until, now + (principal.expires_at.timestamp() - time.time()))
        with self._lock:
            self._items[digest] = (principal, until)
            self._items.move_to_end(digest)
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)

    def forget_key(self, key_id: str) -> None:
        with self._lock:
            self._revoked[key_id] = self.clock() + self.ttl_s
            if len(self._revoked) > self.max_items:
                self._revoked.clear()
            for digest in [d for d, (p, _) in self._items.items() if p.key_id == key_id]:
                del self._items[digest]

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


def _calls(dependant: Dependant) -> Iterator[Any]:
    for dep in dependant.dependencies:
        yield dep.call
        yield from _calls(dep)


def route_policy(route: APIRoute, settings: Settings) -> RoutePolicy:
    calls = list(_calls(route.dependant))
    access: Literal["public", "client", "admin"] = (
        "admin" if require_admin in calls else "client" if require_client in calls else "public"
    )
    large = allow_large_body in calls
    cost = next((c.tokens for c in calls if isinstance(c, Weighs)), 1.0)
    rows = next((c for c in calls if isinstance(c, WeighsRows)), None)
    if large:  # uploads of up to 32 MiB, over slower links
        return RoutePolicy(access, settings.max_body_bytes, cost, 10 * settings.body_timeout_s, rows)
    return RoutePolicy(access, settings.max_json_body_bytes, cost, settings.body_timeout_s, rows)


def _retry_after_s(start: Message) -> float:
    sent = dict(start.get("headers", [])).get(b"retry-after", b"0")
    return float(sent) if sent.isdigit() else 0.0


class BodyTimeout(HTTPException):
    def __init__(self, timeout_s: float) -> None:
        super().__init__(408, f"the request body did not arrive within {timeout_s:g} s")


class BodyTooLarge(HTTPException):
    """An HTTPException, so the body parsers let it through (FastAPI turns other errors raised
    while reading a body into a 400) and the app renders it like any other error."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(413, _too_large(max_bytes))


def _too_large(max_bytes: int) -> str:
    return f"request body over this endpoint's limit of {max_bytes} bytes"


async def _answer(send: Send, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    # the body was not read: ask the client to close rather than send the rest into this
    # connection (uvicorn closes it after a response that left a body unread)
    raw.append((b"connection", b"close"))
    raw += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


class Gate:
    """Pure ASGI middleware.  Order of refusals: 401 (no or unknown key), 429 (over the key's
    budget, or for unknown keys the address's), 403 (a client key on an admin route), 413 (a body
    over the route's limit: at once from Content-Length, or as soon as a chunked body passes it)."""

    def __init__(self, app: ASGIApp, api: FastAPI, routers: list[APIRouter]) -> None:
        self.app = app
        self.api = api
        # the routers' own routes (their paths carry their prefixes), read at each request, so
        # the gate sees routes added after it was built
        self.routers = routers
        self._policies: dict[int, RoutePolicy] = {}
        self.held = 0  # refusals being held back now
        self.in_flight: dict[str, int] = {}  # key hash -> requests in progress

    @property
    def settings(self) -> Settings:
        settings: Settings = self.api.state.settings
        return settings

    def _policy(self, scope: Scope) -> RoutePolicy:
        for route in (r for router in self.routers for r in router.routes):
            if isinstance(route, APIRoute) and route.matches(scope)[0] is Match.FULL:
                policy = self._policies.get(id(route))
                if policy is None:
                    policy = self._policies[id(route)] = route_policy(route, self.settings)
                return policy
        # docs, the schema, unknown paths, wrong methods: nothing behind them reads a body
        return RoutePolicy("public", self.settings.max_json_body_bytes, 1.0, self.settings.body_timeout_s)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        policy = self._policy(scope)
        if policy.access == "public":
            # per client address, as key lookups are: a flood of the schema (92 KB written each
            # time) or of /healthz (a database round trip) from 16 connections, with no key, took
            # a client's query from p99 8 to 35 ms
            refusal = self._throttle(self.api.state.rate, f"address:{_address(scope)}", 1.0)
            if refusal is not None:
                await self._hold(refusal.hold_s)
                await _answer(send, refusal.status, refusal.detail, refusal.headers)
                return
            await self._limited(scope, receive, send, policy)
            return
        refusal = await self._admit(scope, policy)
        if refusal is not None:
            await self._hold(refusal.hold_s)
            await _answer(send, refusal.status, refusal.detail, refusal.headers)
            return
        # requests of one key in progress at once, so one key cannot hold hundreds of slow or
        # never-finished bodies in memory
        bucket = scope["state"]["bucket"]
        self.in_flight[bucket] = self.in_flight.get(bucket, 0) + 1
        try:
            await self._limited(scope, receive, send, policy)
        finally:
            self.in_flight[bucket] -= 1
            if self.in_flight[bucket] == 0:
                del self.in_flight[bucket]

    async def _hold(self, hold_s: float) -> None:
        """A client over its budget gets its 429 only after a while (at most
        BFD_RATE_LIMIT_HOLD_S, never past its Retry-After): a client that retries at once, on many
        connections, would otherwise cost the process thousands of refusals a second (measured:
        ~4000/s from 8 connections flooding verify, which tripled another key's p99).  Waiting
        costs no CPU; past `MAX_HELD` answers held at once the rest are answered at once."""
        if hold_s <= 0 or self.held >= MAX_HELD:
            return
        self.held += 1
        try:
            await asyncio.sleep(hold_s)
        finally:
            self.held -= 1

    async def _admit(self, scope: Scope, policy: RoutePolicy) -> Refusal | None:
        state = self.api.state
        sent = [v for k, v in scope["headers"] if k == b"x-api-key"]
        if len(sent) > 1:  # which one a proxy or a log would see is anyone's guess
            return Refusal(400, f"send one X-API-Key header, not {len(sent)}", {})
        key = sent[0].decode("latin-1") if sent else None
        challenge = {"WWW-Authenticate": "X-API-Key"}
        if not key:
            return Refusal(401, "missing X-API-Key header", challenge)
        digest = hash_key(key)
        principal = state.keys.get(digest)
        if principal is None:
            # a key not remembered costs a query: such lookups are limited per client address,
            # so guessing keys is throttled like using one
            refusal = self._throttle(state.rate, f"address:{_address(scope)}", 1.0)
            if refusal is not None:
                return refusal
            settings = self.settings

            def lookup() -> Principal | None:
                with session_for(settings) as session:
                    return authenticate(session=session, key=key, admin_key=settings.admin_api_key)

            try:
                principal = await anyio.to_thread.run_sync(lookup)
            except OperationalError:
                return Refusal(503, "the database is not reachable; try again shortly", {"Retry-After": "2"})
            if principal is None:
                return Refusal(401, "unknown, revoked or expired API key", challenge)
            state.keys.put(digest, principal)
        declared = dict(scope["headers"]).get(b"content-length", b"0")
        # (a body over the route's limit is refused unread: it costs what the limit would)
        body_bytes = min(int(declared), policy.max_body_bytes) if declared.isdigit() else 0
        body_tokens = float(body_bytes // BODY_BYTES_PER_TOKEN)  # a small body costs nothing more
        cost = policy.tokens(scope) + body_tokens
        refusal = self._throttle(state.rate, digest, cost)
        if refusal is not None:
            return refusal
        # what was taken, for app.api.limits.charge once the body says what the request weighs
        charged = min(cost, state.rate.burst)
        held = self.in_flight.get(digest, 0)
        if held >= self.settings.max_in_flight_per_key:
            return Refusal(
                429,
                f"this key has {held} requests in progress in this process, the most it may "
                "(BFD_MAX_IN_FLIGHT_PER_KEY); retry when one has finished",
                {"Retry-After": "1"},
                self.settings.rate_limit_hold_s,
            )
        if policy.access == "admin" and principal.role != "admin":
            return Refusal(403, "this endpoint needs an admin key", {})
        scope.setdefault("state", {})
        scope["state"]["principal"] = principal
        scope["state"]["bucket"] = digest
        scope["state"]["charged"] = charged
        scope["state"]["body_tokens"] = body_tokens
        return None

    def _throttle(self, rate: RateLimiter, bucket: str, cost: float) -> Refusal | None:
        wait = rate.retry_after_s(bucket, cost)
        if wait <= 0:
            return None
        return Refusal(
            429,
            f"rate limit of {self.settings.rate_limit_per_s:g} requests/s exceeded; retry in {wait:.2f} s",
            {"Retry-After": retry_after_header(wait)},
            min(wait, self.settings.rate_limit_hold_s),
        )

    async def _limited(self, scope: Scope, receive: Receive, send: Send, policy: RoutePolicy) -> None:
        max_bytes, timeout_s = policy.max_body_bytes, policy.body_timeout_s
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > max_bytes):
            await _answer(send, 413, _too_large(max_bytes))
            return
        seen = 0
        started = False
        body_done = False
        deadline = asyncio.get_running_loop().time() + timeout_s

        async def counting_receive() -> Message:
            nonlocal seen, body_done
            if body_done:  # after the body: the disconnect, whenever it comes
                return await receive()
            try:
                async with asyncio.timeout_at(deadline):
                    message = await receive()
            except TimeoutError:
                raise BodyTimeout(timeout_s) from None
            seen += len(message.get("body", b""))
            if seen > max_bytes:
                raise BodyTooLarge(max_bytes)
            body_done = message["type"] != "http.request" or not message.get("more_body", False)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                if message["status"] == 429:
                    # a route's own refusal (a request that weighs more than its key has left, or
                    # a key with as many requests waiting as it may), held back as the gate's: a
                    # flooder retrying at once made ~1200 of them a second and cost others' p99
                    await self._hold(min(self.settings.rate_limit_hold_s, _retry_after_s(message)))
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except BodyTooLarge:
            if started:
                raise
            await _answer(send, 413, _too_large(max_bytes))
        except BodyTimeout as exc:
            if started:
                raise
            await _answer(send, 408, str(exc.detail))


def _address(scope: Scope) -> str:
    """The client's address, for the budgets of requests that carry no known key."""
    return str(scope["client"][0]) if scope.get("client") else "?"
