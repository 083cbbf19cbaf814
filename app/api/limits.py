"""The rate limit: a token bucket per API key (429 past it).  The gate (app.api.gate) takes a
request's route cost and body tokens before the body is read; `charge` takes the rest once the
body or the read says what the request weighs."""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from fastapi import HTTPException, Request


class RateLimiter:
    """``rate_per_s`` requests per second per key, with bursts of up to ``burst``; per process
    (with ``bfd serve --workers N`` a key may make N times as many).  Bounded in keys, so a flood
    of made-up keys cannot grow it without end: the least recently seen are forgotten."""

    def __init__(
        self,
        rate_per_s: float,
        burst: int,
        max_keys: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.rate_per_s = rate_per_s
        self.clock = clock
        self.burst = float(burst)
        self.max_keys = max_keys
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()  # key -> (tokens, at)
        self._lock = threading.Lock()

    def retry_after_s(self, key: str, cost: float = 1.0) -> float:
        """0 if a request of ``cost`` tokens may go ahead (and they are taken), else the seconds
        until it may.  A cost above the burst is charged as the burst (it could never pass)."""
        if self.rate_per_s <= 0:
            return 0.0
        cost = min(cost, self.burst)
        now = self.clock()
        with self._lock:
            tokens, at = self._buckets.pop(key, (self.burst, now))
            tokens = min(self.burst, tokens + (now - at) * self.rate_per_s)
            wait = 0.0 if tokens >= cost else (cost - tokens) / self.rate_per_s
            self._buckets[key] = (tokens - cost if wait == 0.0 else tokens, now)
            if len(self._buckets) > self.max_keys:
                self._buckets.popitem(last=False)
        return wait


def retry_after_header(wait_s: float) -> str:
    return str(max(1, math.ceil(wait_s)))


def charge(request: Request, tokens: float, what: str) -> None:
    """Charge the request ``tokens`` for its work (its body's tokens besides), now that its body or
    its read says what that is.  What the gate took counts towards it, and the whole is at most the
    burst: a request whose whole cost were taken in two parts, each capped, could need more than a
    full bucket holds and be refused for ever (a batch of 50 robust items was)."""
    rate: RateLimiter = request.app.state.rate
    taken: float = request.state.charged
    whole = min(request.state.body_tokens + tokens, rate.burst)
    if whole <= taken:
        return
    wait = rate.retry_after_s(request.state.bucket, whole - taken)
    if wait > 0:
        per_s = request.app.state.settings.rate_limit_per_s
        raise HTTPException(
            status_code=429,
            detail=f"rate limit of {per_s:g} requests/s exceeded ({what} counts {whole:g}); "
            f"retry in {wait:.2f} s",
            headers={"Retry-After": retry_after_header(wait)},
        )
    request.state.charged = whole
