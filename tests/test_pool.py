"""The offload pool (app.api.pool): its processes run at a lower priority and end with their API
process, however it ends (seen: pool processes left running after a SIGTERM-ed server)."""

import os
import signal
import time

import httpx
import pytest
from conftest import LIVE_ADMIN, LiveServer

from app.api.bridges import PARSE_IN_PROCESS_BYTES
from app.catalog import ensure_presets
from app.db import session_scope
from app.migrate import upgrade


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
    url = f"sqlite:///{tmp_path / 'bfd.sqlite3'}"
    upgrade(url)
    with session_scope(url) as session:
        ensure_presets(session=session)
    live = LiveServer(url, tmp_path / "server.log").start()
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
            assert os.getpriority(os.PRIO_PROCESS, pid) > os.getpriority(os.PRIO_PROCESS, live.process.pid)
        live.stop(signal_number=how)
        deadline = time.monotonic() + 10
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
        assert failed.value.status == 503 and failed.value.headers["Retry-After"] == "5"
        return await pool.run(os.getpid)

    first = asyncio.run(run())
    assert first != os.getpid()  # the next task runs, in a new process
