"""The offload pool (app.api.pool): its processes run at a lower priority and end with their API
process, however it ends (seen: pool processes left running after a SIGTERM-ed server)."""

import os
import signal
import time

import httpx
import pytest

from app.api.bridges import PARSE_IN_PROCESS_BYTES
from app.api.errors import status_of
from app.settings import Settings
from tests.support.databases import migrated
from tests.support.servers import LIVE_ADMIN, LiveServer


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_pool_processes_are_niced_and_end_with_their_server(tmp_path, how):
    url = migrated(f"sqlite:///{tmp_path / 'bfd.sqlite3'}")
    # the production default (the suite runs its servers' pools at its own priority: conftest.py)
    niceness = Settings.model_fields["pool_niceness"].default
    live = LiveServer(url, tmp_path / "server.log", BFD_POOL_NICENESS=str(niceness)).start()
    try:
        admin = {"X-API-Key": LIVE_ADMIN}
        bridge = httpx.post(
            f"{live.base}/v1/bridges",
            headers=admin,
            json={"name": "b", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0},
        ).json()["id"]
        # over PARSE_IN_PROCESS_BYTES: parsed in the pool
        csv = "x,z\n" + "".join(f"{-20 + 0.01 * i:.2f},0.000000\n" for i in range(30_000))
        assert len(csv) > PARSE_IN_PROCESS_BYTES
        r = httpx.put(
            f"{live.base}/v1/bridges/{bridge}/profile",
            headers={**admin, "Content-Type": "text/csv"},
            content=csv,
            timeout=60,
        )
        assert r.status_code == 200, r.text
        pool = [
            p for p in _children(live.process.pid) if b"spawn_main" in open(f"/proc/{p}/cmdline", "rb").read()
        ]
        assert pool, "no pool process"
        for pid in pool:
            assert niceness > 0
            assert os.getpriority(os.PRIO_PROCESS, pid) == niceness + os.getpriority(
                os.PRIO_PROCESS, live.process.pid
            )
        live.stop(signal_number=how)
        deadline = time.monotonic() + 60  # a bound for a slow, loaded machine, not a window
        while any(map(_alive, pool)):
            assert time.monotonic() < deadline, "pool processes outlived their server"
            time.sleep(0.1)
    finally:
        live.stop(signal_number=signal.SIGKILL)


def test_a_pool_process_that_dies_twice_is_a_503_and_the_pool_recovers():
    import asyncio

    from app.api.pool import OffloadFailed, OffloadPool

    pool = OffloadPool(1)

    async def run():
        with pytest.raises(OffloadFailed) as failed:
            await pool.run(os._exit, 3)  # dies, is retried in a new pool, dies again
        assert status_of(failed.value) == 503 and failed.value.headers["Retry-After"] == "5"
        return await pool.run(os.getpid)

    first = asyncio.run(run())
    assert first != os.getpid()  # the next task runs, in a new process


def test_service_errors_cross_a_process_boundary_whole():
    """An upload is parsed in a pool process: its Invalid must arrive with its field, and any
    service error with its headers and detail (a lost argument made every bad upload a 503)."""
    import pickle

    from app.errors import Invalid, NotPrecomputed

    bad = pickle.loads(pickle.dumps(Invalid("body.elevation_m", "too many samples", hint=3)))
    assert (type(bad), bad.field, bad.problem, bad.message, bad.detail) == (
        Invalid,
        "body.elevation_m",
        "too many samples",
        "body.elevation_m: too many samples",
        {"hint": 3},
    )
    busy = pickle.loads(
        pickle.dumps(NotPrecomputed("no set", headers={"Retry-After": "2"}, precompute={"a": 1}))
    )
    assert (busy.message, busy.headers, busy.detail, str(busy)) == (
        "no set",
        {"Retry-After": "2"},
        {"precompute": {"a": 1}},
        "no set",
    )
