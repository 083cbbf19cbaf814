"""Small in-process caches of one API process: rows that never change (`LruCache`) and lookups
that may be a moment late (`TtlCache`).  Response blocks have their own store (app.store.blockstore)."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable


class LruCache:
    """A small thread-safe least-recently-used map, bounded in entries (for immutable rows)."""

    def __init__(self, max_items: int) -> None:
        self.max_items = max_items
        self._items: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: str, load: Callable[[], object]) -> object:
        value = self.peek(key)
        if value is None:
            value = load()
            self.put(key, value)
        return value

    def peek(self, key: str) -> object | None:
        """The value kept for ``key``, or None (for a load that must be awaited)."""
        with self._lock:
            if key not in self._items:
                return None
            self._items.move_to_end(key)
            return self._items[key]

    def put(self, key: str, value: object) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)


class TtlCache:
    """Values remembered for ``ttl_s`` seconds: for lookups whose answer changes rarely and may be
    a moment late (the newest profile version, the complete sets of a bridge and vehicle).  A value
    lives ``ttl_s`` from the moment before its load began, so it is never older than that.
    ``clock`` (seconds, monotonic) is replaceable for tests."""

    def __init__(
        self, ttl_s: float, max_items: int = 4096, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.ttl_s = ttl_s
        self.max_items = max_items
        self.clock = clock
        self._items: dict[object, tuple[float, object]] = {}
        self._lock = threading.Lock()

    def get(self, key: object, load: Callable[[], object]) -> object:
        now = self.clock()
        with self._lock:
            hit = self._items.get(key)
            if hit is not None and hit[0] > now:
                return hit[1]
        value = load()
        with self._lock:
            if len(self._items) >= self.max_items:
                self._items.clear()
            self._items[key] = (now + self.ttl_s, value)
        return value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def forget(self, key: object) -> None:
        with self._lock:
            self._items.pop(key, None)
