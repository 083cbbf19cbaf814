"""An in-process cache of decoded response sets, bounded in bytes (least recently used first out),
so a hot bridge never re-reads the database."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from app.physics.responses import ResponseSet


class ResponseSetCache:
    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._sets: OrderedDict[str, ResponseSet] = OrderedDict()
        self._lock = threading.Lock()
        self._loading: dict[str, threading.Lock] = {}
        self.hits = 0
        self.loads = 0

    @property
    def nbytes(self) -> int:
        return sum(rs.nbytes for rs in self._sets.values())

    def get(self, set_id: str, load: Callable[[], ResponseSet]) -> ResponseSet:
        """The set, loading it once even when many requests ask for it at the same time."""
        with self._lock:
            rs = self._sets.get(set_id)
            if rs is not None:
                self._sets.move_to_end(set_id)
                self.hits += 1
                return rs
            gate = self._loading.setdefault(set_id, threading.Lock())
        with gate:
            with self._lock:
                rs = self._sets.get(set_id)
                if rs is not None:
                    self.hits += 1
                    return rs
            rs = load()
            with self._lock:
                self.loads += 1
                self._sets[set_id] = rs
                while len(self._sets) > 1 and self.nbytes > self.max_bytes:
                    self._sets.popitem(last=False)
                self._loading.pop(set_id, None)
            return rs


class LruCache:
    """A small thread-safe least-recently-used map, bounded in entries (for immutable rows)."""

    def __init__(self, max_items: int) -> None:
        self.max_items = max_items
        self._items: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: str, load: Callable[[], object]) -> object:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = load()
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)
        return value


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
