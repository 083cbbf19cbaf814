"""Admission of work in one API process: a lane per kind of work (queries, full simulations,
reads) with a fixed number of slots, a bounded queue served round-robin between keys (a key
with a hundred requests waiting delays another key's next request by at most one request per
other waiting key), a deadline on the wait, and requests dropped when their client has gone before
their turn comes."""

from __future__ import annotations

import asyncio
import time
from collections import OrderedDict, deque
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import Depends, Request

from app.api.deps import require_client
from app.errors import ServiceError
from app.service.keys import Principal


class Busy(ServiceError):
    """The lane's queue is full, or the request waited past its deadline: 503 with Retry-After."""


class TooManyWaiting(ServiceError):
    """This key already has as many requests waiting in the lane as it may: 429 with Retry-After."""


class ClientGone(Exception):
    """The client disconnected before its request's turn: nothing was computed."""


class Lane:
    def __init__(
        self,
        name: str,
        *,
        slots: int,
        max_waiting: int,
        max_per_key: int,
        deadline_s: float,
        retry_after_s: int = 1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.name = name
        self.slots = slots
        self.max_waiting = max_waiting
        self.max_per_key = max_per_key
        self.deadline_s = deadline_s
        self.retry_after_s = retry_after_s
        self.clock = clock
        self.running = 0
        self._queues: OrderedDict[str, deque[asyncio.Future[None]]] = OrderedDict()
        self._per_key: dict[str, int] = {}  # waiting and running
        self.waiting = 0
        self.dropped = 0  # clients gone before their turn
        self.expired = 0  # waited past the deadline
        self.refused = 0  # queue full, or the key's share of it

    def _headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}

    @asynccontextmanager
    async def turn(
        self, key: str, gone: Callable[[], Awaitable[object]] | None = None
    ) -> AsyncIterator[float]:
        """Hold one of the lane's slots; yields the seconds left of the deadline.  ``gone`` is
        awaited while waiting and returns once the client has disconnected."""
        held = self._per_key.get(key, 0)
        if held >= self.max_per_key:
            self.refused += 1
            raise TooManyWaiting(
                f"this key already has {held} {self.name} request(s) in progress or waiting in this "
                f"process (at most {self.max_per_key}); retry when one has finished",
                headers=self._headers(),
            )
        start = self.clock()
        if self.running < self.slots and self.waiting == 0:
            self.running += 1
        else:
            if self.waiting >= self.max_waiting:
                self.refused += 1
                raise Busy(
                    f"the {self.name} queue is full ({self.max_waiting} waiting); retry shortly",
                    headers=self._headers(),
                )
            await self._wait(key, gone)
        self._per_key[key] = self._per_key.get(key, 0) + 1
        try:
            yield self.deadline_s - (self.clock() - start)
        finally:
            self._per_key[key] -= 1
            if self._per_key[key] == 0:
                del self._per_key[key]
            self._release()

    async def _wait(self, key: str, gone: Callable[[], Awaitable[object]] | None) -> None:
        granted: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._queues.setdefault(key, deque()).append(granted)
        self.waiting += 1
        self._per_key[key] = self._per_key.get(key, 0) + 1  # counted while waiting too
        watcher = asyncio.ensure_future(gone()) if gone is not None else None
        try:
            waits: set[asyncio.Future[object]] = {granted}  # type: ignore[arg-type]
            if watcher is not None:
                waits.add(watcher)
            await asyncio.wait(waits, timeout=self.deadline_s, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            self._abandon(key, granted)
            raise
        finally:
            if watcher is not None:
                watcher.cancel()
            self._per_key[key] -= 1
            if self._per_key[key] == 0:
                del self._per_key[key]
        if granted.done() and not granted.cancelled():
            if watcher is not None and watcher.done() and not watcher.cancelled():
                self.dropped += 1
                self._release()
                raise ClientGone()
            return
        self._abandon(key, granted)
        if watcher is not None and watcher.done() and not watcher.cancelled():
            self.dropped += 1
            raise ClientGone()
        self.expired += 1
        raise Busy(
            f"no {self.name} slot became free within {self.deadline_s:g} s; retry shortly",
            headers=self._headers(),
        )

    def _abandon(self, key: str, granted: asyncio.Future[None]) -> None:
        """Out of the queue; if the slot was granted in the meantime, hand it on."""
        if granted.done() and not granted.cancelled():
            self._release()
            return
        granted.cancel()
        queue = self._queues.get(key)
        if queue is not None and granted in queue:
            queue.remove(granted)
            self.waiting -= 1
            if not queue:
                del self._queues[key]

    def _release(self) -> None:
        """A slot is free: give it to the first waiter of the next key in turn."""
        while self._queues:
            key, queue = next(iter(self._queues.items()))
            granted = queue.popleft()
            self.waiting -= 1
            if queue:
                self._queues.move_to_end(key)  # its next request waits for the other keys'
            else:
                del self._queues[key]
            if not granted.done():
                granted.set_result(None)  # the slot passes to it: running stays the same
                return
        self.running -= 1


def fair_key(principal: Principal) -> str:
    """The key a lane takes turns between: each API key, and the environment's admin key."""
    return principal.key_id or "admin"


def client_gone(request: Request) -> Callable[[], Awaitable[None]]:
    """Returns once the client has disconnected (the body is read by now, or there is none, so
    the next message is the disconnect, or the end of the response)."""

    async def wait() -> None:
        while (await request.receive())["type"] != "http.disconnect":
            pass

    return wait


async def read_turn(
    request: Request, principal: Annotated[Principal, Depends(require_client)]
) -> AsyncIterator[None]:
    """Holds a slot of the read lane while the route runs, its response written (FastAPI's
    function scope).  Reads run in threads of the API process: sixteen at once, each holding the
    GIL for a page of bridges or a long profile, took another key's query from p99 7 to 296 ms
    (benchmarks/read_flood.py).  One at a time, taken in turn between keys, and the heavy ones
    (pages, outlines drawn from the samples) in the read process, they cannot."""
    lane: Lane = request.app.state.lanes["read"]
    async with lane.turn(fair_key(principal), client_gone(request)):
        yield


# a route's declaration that it reads in the read lane: `dependencies=[ReadTurn]`
ReadTurn = Depends(read_turn, scope="function")
