"""Hostile clients for the flood tests and benchmarks/abuse.py."""

import socket
import threading

MiB = 2**20


def flood_without_key(
    port: int, path: str, stop: threading.Event, sent: list[int], timeout_s: float = 5.0
) -> None:
    """Until ``stop`` is set: POST a 30 MiB body of nested JSON to ``path`` on loopback, without a
    key, on a new connection each time; ``sent[0]`` counts the bodies attempted."""
    body = (b"[" + b"[]," * (30 * MiB // 3))[: 30 * MiB]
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
