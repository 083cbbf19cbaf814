"""A live server: ``bfd serve`` in its own process on loopback, and waiting for state, not for time."""

import itertools
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, TypeVar

import httpx
import pytest

T = TypeVar("T")

# the admin key of every live server the tests start
LIVE_ADMIN = "admin-key-for-live-tests-0123"


# each pytest-xdist worker takes its ports from a range of its own, below the kernel's ephemeral
# ports (32768-60999 here, what bind(0) and outgoing connections take): two workers asking the
# kernel for a free port at once may be given the same one, and a server that then fails to bind
# leaves its test talking to the other worker's server
PORTS_PER_WORKER = 1000
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_next_port = itertools.count(random.randrange(PORTS_PER_WORKER))


def free_port() -> int:
    """A TCP port on loopback that nothing listens on (now), from this test process's own range."""
    first = 10000 + PORTS_PER_WORKER * _WORKER
    for _ in range(PORTS_PER_WORKER):
        port = first + next(_next_port) % PORTS_PER_WORKER
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port in {first}-{first + PORTS_PER_WORKER - 1}")


def wait_until(
    condition: Callable[[], T],
    timeout_s: float = 300.0,
    what: str = "the condition",
    interval_s: float = 0.02,
) -> T:
    """Poll ``condition()`` until it is true; fail after ``timeout_s`` (a bound for a machine many
    times slower than ours, not a window the test depends on: 60 s was passed once, by the
    concurrency test's fresh answers, with the suite's four processes and two busy loops on two
    cores).  Returns the true value."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"{what} did not happen within {timeout_s:g} s")
        time.sleep(interval_s)


def healthy_within(
    base: str, timeout_s: float, process: subprocess.Popen | None = None, interval_s: float = 0.05
) -> bool:
    """Whether ``GET {base}/healthz`` answers 200 within ``timeout_s``; False at once if ``process``
    (the server) has exited."""
    deadline = time.monotonic() + timeout_s
    # one client for the whole wait: each httpx.get makes a client and its TLS context (~30 ms of
    # CPU, even for http), so polling with it took a third of a core while a server started
    with httpx.Client(timeout=1) as client:
        while time.monotonic() < deadline:
            if process is not None and process.poll() is not None:
                return False
            try:
                if client.get(f"{base}/healthz").status_code == 200:
                    return True
            except httpx.TransportError:
                pass
            time.sleep(interval_s)
    return False


class LiveServer:
    """``bfd serve`` as a subprocess; stderr goes to a file, so it can be read after the fact."""

    def __init__(
        self, db_url: str, log_path: Path, port: int | None = None, workers: int = 1, **env: str
    ) -> None:
        self.db_url, self.log_path, self.workers = db_url, log_path, workers
        self.port = port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "BFD_DATABASE_URL": db_url,
            "BFD_PORT": str(self.port),
            "BFD_ADMIN_API_KEY": LIVE_ADMIN,
            **env,
        }
        self.process: subprocess.Popen | None = None
        self._log: IO[Any] | None = None

    def start(self, wait: bool = True) -> "LiveServer":
        if self._log is not None:
            self._log.close()  # of a process that was killed without stop()
        self._log = open(self.log_path, "ab")  # kept open for the process's life
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--workers", str(self.workers)],
            env=self.env,
            stdout=self._log,
            stderr=self._log,
            # its own process group: a server that will not stop is killed with all its processes
            start_new_session=True,
        )
        if wait:
            try:
                self.wait_healthy()
            except BaseException:  # a server that never came up must not outlive the test
                self.stop(signal_number=9)
                raise
        return self

    def wait_healthy(self, timeout_s: float = 120.0) -> None:
        """Until the server answers /healthz: a start takes 3-5 s here (three processes import the
        service), 30 s and more with the suite's workers beside it on two cores (seen)."""
        if healthy_within(self.base, timeout_s, self.process):
            return
        if self.process is not None and self.process.poll() is not None:
            pytest.fail(f"server exited with {self.process.returncode}: {self.log()}")
        pytest.fail(f"server did not start: {self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self, signal_number: int | None = None, timeout_s: float = 20.0) -> None:
        """SIGTERM (or ``signal_number``), then SIGKILL to its whole process group if it has not
        exited within ``timeout_s``: a server that does not stop must not keep holding its port."""
        if self.process is None:
            return
        process, self.process = self.process, None
        try:
            process.send_signal(signal.SIGTERM if signal_number is None else signal_number)
            try:
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass
        finally:
            try:  # what is left of the group (the server if it hung, any worker it left behind)
                os.killpg(process.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            process.wait(timeout=10)
            if self._log is not None:
                self._log.close()
