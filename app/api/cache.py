"""An in-process cache of decoded response sets, bounded in bytes (least recently used first out),
so a hot bridge never re-reads the database."""

from __future__ import annotations

import threading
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
