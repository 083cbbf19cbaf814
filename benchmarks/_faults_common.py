"""What the fault modules of benchmarks/faults.py share: the summary row each returns, the client
calls they record, the process groups they start (and only ever kill), and client threads."""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tests.support.servers import LIVE_ADMIN

TRUCK = "harris2007-5axle"
ADMIN = {"X-API-Key": LIVE_ADMIN}
STARTED: set[int] = set()  # process groups this script started (and only these are ever killed)


@dataclass
class Outcome:
    """One row of the summary; ``violations`` lists every figure that must be 0 and is not."""

    fault: str
    injected: str = "-"
    survived: str = "-"
    requests: str = "-"
    errors: str = "-"
    data_lost: str = "-"
    violations: list[str] = field(default_factory=list)

    def must(self, ok: bool, message: str) -> bool:
        if not ok:
            self.violations.append(message)
            print(f"  VIOLATION: {message}", flush=True)
        return ok


@dataclass
class Call:
    """One HTTP request as a client saw it: monotonic start and end, what, and a status or an error."""

    t0: float
    t1: float
    kind: str
    status: int | str
    clear: bool = True  # for a 503: the body says why (and Retry-After is set)


# ---- process groups ----------------------------------------------------------------------------


def group_members(pgid: int) -> list[int]:
    """The live (not zombie) processes of a process group, from /proc."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] not in ("Z", "X"):
            pids.append(int(entry))
    return pids


def kill_group(pgid: int, sig: int = signal.SIGKILL, timeout_s: float = 30.0) -> bool:
    """Signal a process group this script started and wait until it is empty; False if it is not.
    A group found empty is forgotten (its id may be reused), so nothing else is ever signalled."""
    if pgid not in STARTED:
        return True
    if group_members(pgid):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + timeout_s
    while group_members(pgid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    STARTED.discard(pgid)
    return True


def stop_group(process: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """SIGTERM (a clean stop), then SIGKILL for whatever is left of the group."""
    if not kill_group(process.pid, signal.SIGTERM, timeout_s):
        kill_group(process.pid, signal.SIGKILL)
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def spawn(command: list[str], env: dict[str, str], log_path: Path) -> subprocess.Popen:
    """``command`` in a process group of its own (remembered in STARTED), its output appended to
    ``log_path``."""
    with open(log_path, "ab") as log:  # the child has its own copy of the descriptor
        process = subprocess.Popen(command, env=env, stdout=log, stderr=log, start_new_session=True)
    STARTED.add(process.pid)
    return process


# ---- clients -----------------------------------------------------------------------------------


def run_clients(
    workers: list[Callable[[threading.Event], None]],
) -> tuple[threading.Event, list[threading.Thread]]:
    """Each of ``workers`` in a daemon thread of its own, until the event returned is set."""
    stop = threading.Event()
    threads = [threading.Thread(target=w, args=(stop,), daemon=True) for w in workers]
    for t in threads:
        t.start()
    return stop, threads
