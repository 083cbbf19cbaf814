"""The server's protocol and the gate against slow and oversized clients: a
head over 16 KiB is refused, a head or a body that does not arrive in time ends the connection
(408 for a body), open connections are capped per process, and one key may have only so many
requests in progress.  A live `bfd serve` with short limits."""

import socket
import time

import httpx
import pytest

from tests.support.databases import migrated
from tests.support.servers import LIVE_ADMIN, LiveServer, wait_until

# the limits the server is started with: short, so the tests that wait them out are quick, but
# long enough that the connections a test holds are not ended by them before it is done on a
# slow, loaded machine (its steps take milliseconds)
HEAD_TIMEOUT_S = 3
BODY_TIMEOUT_S = 3


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("protocol")
    url = migrated(f"sqlite:///{tmp / 'bfd.sqlite3'}")
    live = LiveServer(
        url,
        tmp / "server.log",
        BFD_HEAD_TIMEOUT_S=str(HEAD_TIMEOUT_S),
        BFD_BODY_TIMEOUT_S=str(BODY_TIMEOUT_S),
        BFD_MAX_CONNECTIONS="24",
        BFD_MAX_CONNECTIONS_PER_ADDRESS="8",
        BFD_MAX_IN_FLIGHT_PER_KEY="2",
        BFD_RATE_LIMIT_PER_S="0",
    ).start()
    try:
        key = httpx.post(f"{live.base}/v1/api-keys", headers={"X-API-Key": LIVE_ADMIN}, json={}).json()["key"]
        yield live, key
    finally:
        live.stop()


def _connect(live, source: str = "127.0.0.1") -> socket.socket:
    """A connection from ``source``, an address of the loopback network (all of 127/8 is)."""
    return socket.create_connection(("127.0.0.1", live.port), timeout=10, source_address=(source, 0))


def _closed_within(s: socket.socket, seconds: float) -> tuple[bool, bytes]:
    """Whether the server closed the connection within ``seconds``, and what it sent first."""
    s.settimeout(seconds)
    got = b""
    try:
        while True:
            part = s.recv(65536)
            if not part:
                return True, got
            got += part
    except TimeoutError:
        return False, got
    except ConnectionResetError:
        return True, got


def _refused(s: socket.socket) -> bool:
    """Whether the server closed ``s`` without serving it: a whole request sent on it gets no
    answer (a connection it took would be answered, whenever it closed it)."""
    try:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
    except OSError:  # closed before the request went out
        return True
    closed, got = _closed_within(s, 30)
    return closed and got == b""


def _healthy(live) -> bool:
    return httpx.get(f"{live.base}/healthz", timeout=5).status_code == 200


def test_a_head_over_16_kib_is_refused_and_costs_nothing(server):
    live, key = server
    with _connect(live) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-API-Key: " + b"k" * (64 * 1024))
        closed, got = _closed_within(s, 5)
    assert closed and got.startswith(b"HTTP/1.1 400")
    # a real request's head is far below the bound
    r = httpx.get(f"{live.base}/v1/vehicles", headers={"X-API-Key": key, "X-Filler": "f" * 8000})
    assert r.status_code == 200


def test_a_head_that_does_not_arrive_in_time_ends_the_connection(server):
    live, key = server
    with _connect(live) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")  # and then nothing more (slowloris)
        t = time.monotonic()
        closed, got = _closed_within(s, 30)
        # ended by the head's deadline, a timer: a slower machine adds only the event loop's delay
        assert closed and got == b"" and time.monotonic() - t < HEAD_TIMEOUT_S + 5
    # a kept-alive connection after its response: the next head has as long as the first
    with _connect(live) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        s.settimeout(5)
        assert s.recv(65536).startswith(b"HTTP/1.1 200")
        s.sendall(b"GET /healthz HTTP/1.1\r\n")  # half a head, dribbled
        closed, _ = _closed_within(s, 30)
        assert closed
    assert _healthy(live)


def test_open_connections_are_capped_per_process(server):
    live, _ = server
    idle = [_connect(live, f"127.0.0.{1 + k // 8}") for k in range(24)]  # 8 from each of three
    try:
        time.sleep(0.2)
        with _connect(live, "127.0.0.9") as extra:
            # closed at once, unserved (not timed: the head's deadline would close it too, later)
            assert _refused(extra)
    finally:
        for s in idle:
            s.close()
    deadline = time.monotonic() + 10
    while not _healthy(live):  # the idle ones are gone: room again
        assert time.monotonic() < deadline
        time.sleep(0.1)


def test_one_address_cannot_take_every_connection(server):
    """2,100 half heads from one client shut everyone else out; now it has its share only."""
    live, _ = server
    held = [_connect(live) for _ in range(8)]
    for s in held:
        s.sendall(b"GET /healthz HTTP/1.1\r\n")  # half a head each, as the attacker's
    try:
        time.sleep(0.2)
        with _connect(live) as ninth:
            assert _refused(ninth)
        with _connect(live, "127.0.0.5") as other:  # another client is served
            other.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
            other.settimeout(5)
            assert other.recv(65536).startswith(b"HTTP/1.1 200")
    finally:
        for s in held:
            s.close()
    deadline = time.monotonic() + 10
    while not _healthy(live):  # this client's own connections are gone: it is served again
        assert time.monotonic() < deadline
        time.sleep(0.1)


def test_a_body_that_does_not_arrive_in_time_is_408_and_a_key_has_two_requests_in_progress(server):
    live, key = server
    head = (
        "POST /v1/bridges/br_0123/optimal-damping HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        f"X-API-Key: {key}\r\nContent-Length: 1000\r\n\r\n"
    ).encode()
    slow = [_connect(live) for _ in range(2)]
    try:
        for s in slow:
            s.sendall(head + b'{"vehicle_id": ')  # and then stalls

        def third():  # refused at once once the server has both, until their bodies are overdue
            r = httpx.get(f"{live.base}/v1/vehicles", headers={"X-API-Key": key}, timeout=10)
            return r if r.status_code == 429 else None

        # the key's two slots are taken: a third request of that key is refused
        r = wait_until(third, what="a third request refused")
        assert "BFD_MAX_IN_FLIGHT_PER_KEY" in r.json()["detail"]
        for s in slow:
            closed, got = _closed_within(s, 30)
            assert got.startswith(b"HTTP/1.1 408"), got[:100]
    finally:
        for s in slow:
            s.close()
    # the slots are free again
    assert httpx.get(f"{live.base}/v1/vehicles", headers={"X-API-Key": key}).status_code == 200
    assert "Traceback" not in live.log()
