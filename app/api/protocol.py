"""The HTTP/1.1 protocol the API is served with: uvicorn's httptools implementation (the fast
one), with what it lacks: a bound on each request's head (request line and headers: httptools
buffered a 160 MiB header, re-joining it as it grew, and spent 37 s of the event loop on it), a
deadline on each head, and a cap on open connections, so a client that opens connections and
sends its headers slowly (slowloris) holds neither memory nor file descriptors for long.  Bodies
are the gate's (app.api.gate).  uvicorn's h11 implementation bounds heads too, but costs more CPU
per connection in pure Python (a flood of refused connections then slowed every query)."""

from __future__ import annotations

import asyncio
from collections import Counter
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from app.settings import get_settings

# as h11's default: far above any request this API takes (a key, a JSON content type, a path)
MAX_HEAD_BYTES = 16 * 1024

# open connections of this process by the client's address (one event loop: no lock needed)
_BY_ADDRESS: Counter[str] = Counter()


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """Settings: BFD_HEAD_TIMEOUT_S (a request's head must arrive within this long of the
    connection's opening or of the previous response's end), BFD_MAX_CONNECTIONS (open
    connections per API process; past it a new one is closed at once) and
    BFD_MAX_CONNECTIONS_PER_ADDRESS (the same for one client address, so that one client cannot
    take every connection: 2,100 sockets each sending half a head, renewed every 10 s, had shut
    everyone else out; the addresses of BFD_TRUSTED_PROXIES are not counted, as all their
    clients come through them)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        settings = get_settings()
        self.head_timeout_s = settings.head_timeout_s
        self.max_connections = settings.max_connections
        self.max_per_address = settings.max_connections_per_address
        self.uncounted = frozenset(settings.trusted_proxy_list)
        self._address: str | None = None
        self._head_timer: asyncio.TimerHandle | None = None
        self._in_head = True  # between requests, or inside a head
        self._head_bytes = 0
        self._refused = False

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        peer = transport.get_extra_info("peername")
        address = str(peer[0]) if isinstance(peer, tuple) and peer else ""
        counted = address if address and address not in self.uncounted else None
        if len(self.connections) >= self.max_connections or (
            counted is not None and _BY_ADDRESS[counted] >= self.max_per_address
        ):
            self._refused = True
            transport.close()
            return
        if counted is not None:
            self._address = counted
            _BY_ADDRESS[counted] += 1
        super().connection_made(transport)
        self._arm()

    def _arm(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
        self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_overdue)

    def _head_overdue(self) -> None:
        self._head_timer = None
        if self._in_head and not self.transport.is_closing():
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        if self._in_head:
            self._head_bytes += len(data)
        super().data_received(data)
        # still inside a head after all of this data: counted so far, head bytes only
        if self._in_head and self._head_bytes > MAX_HEAD_BYTES and not self.transport.is_closing():
            self.send_400_response("Request head too large.")

    def on_message_begin(self) -> None:
        self._in_head = True  # a pipelined request's head: counted from here
        super().on_message_begin()

    def on_headers_complete(self) -> None:
        self._in_head = False
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None
        super().on_headers_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._in_head, self._head_bytes = True, 0
            self._arm()  # the next request's head has as long as the first one's

    def connection_lost(self, exc: Exception | None) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None
        if self._address is not None:
            _BY_ADDRESS[self._address] -= 1
            if _BY_ADDRESS[self._address] <= 0:
                del _BY_ADDRESS[self._address]
            self._address = None
        if not self._refused:
            super().connection_lost(exc)
