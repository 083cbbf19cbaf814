"""Hostile clients for the flood tests and benchmarks/abuse.py."""

import functools
import multiprocessing
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Protocol

MiB = 2**20


class _Stop(Protocol):
    def is_set(self) -> bool: ...


@functools.cache
def _body() -> bytes:
    """30 MiB of nested JSON, made once per process: each sender making its own (three 30 MiB
    copies, the GIL held throughout) stalled every other thread of the process for up to 1 s on
    a loaded machine."""
    return (b"[" + b"[]," * (30 * MiB // 3))[: 30 * MiB]


def flood_without_key(port: int, path: str, stop: _Stop, sent: list[int], timeout_s: float = 5.0) -> None:
    """Until ``stop`` is set: POST a 30 MiB body of nested JSON to ``path`` on loopback, without a
    key, on a new connection each time; ``sent[0]`` counts the bodies attempted."""
    body = _body()
    head = (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    ).encode()
    while not stop.is_set():
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as s:
                s.sendall(head)
                s.sendall(body)  # the server answers and hangs up long before this ends
                s.recv(4096)
        except OSError:
            pass
        sent[0] += 1


def _senders(port: int, path: str, senders: int, stop: Any, shared: Any) -> None:
    """The flooding process: ``senders`` threads, their count copied to ``shared`` as it grows."""
    _body()
    sent = [0]
    threads = [
        threading.Thread(target=flood_without_key, args=(port, path, stop, sent)) for _ in range(senders)
    ]
    for t in threads:
        t.start()
    while not stop.wait(0.02):
        shared.value = sent[0]
    for t in threads:
        t.join(timeout=30)
    shared.value = sent[0]


class Flood:
    """A flood running in a process of its own; ``sent`` is how many bodies it has attempted."""

    def __init__(self, shared: Any) -> None:
        self._shared = shared

    @property
    def sent(self) -> int:
        return int(self._shared.value)


@contextmanager
def flooding(port: int, path: str, senders: int = 4) -> Iterator[Flood]:
    """``senders`` clients without a key sending 30 MiB bodies to ``path`` in a loop, from another
    process, as real clients would be: threads of the caller's process would compete with the
    caller for its GIL, so what the caller measured meanwhile would be its own delays too (a test's
    /healthz probes, in the same process as the senders, saw 1.2 s that a separate process
    probing at the same moment did not)."""
    context = multiprocessing.get_context("spawn")  # no copy of a test process's threads and heap
    stop, shared = context.Event(), context.Value("q", 0)
    process = context.Process(target=_senders, args=(port, path, senders, stop, shared), daemon=True)
    process.start()
    try:
        yield Flood(shared)
    finally:
        stop.set()
        process.join(timeout=30)
        if process.is_alive():
            process.kill()
            process.join(timeout=10)
