"""Precompute end to end through the worker: `.venv/bin/python benchmarks/precompute_e2e.py`.

For 1 and 2 Dask worker processes (a LocalCluster, as `bfd worker` starts by default): a fresh
SQLite database with the paper's bridge, the default precompute queued through the service
function the API calls, then `workers.runner.run` until the job is done.  Prints the time from
claim to done, the speed-up, and checks the two runs stored byte-identical blocks.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import tempfile
import time
from pathlib import Path

from sqlalchemy import select

from app.local import SEED_BRIDGE
from app.physics.responses import ResponseGrid
from app.service.catalog import create_bridge, ensure_presets
from app.service.precompute import get_job, request_precompute
from app.settings import Settings
from app.store.db import session_scope
from app.store.migrate import upgrade
from app.store.tables import ResponseBlockRecord
from workers.runner import run


def once(n_workers: int) -> tuple[float, list[bytes]]:
    url = f"sqlite:///{Path(tempfile.mkdtemp()) / 'bfd.sqlite3'}"
    upgrade(url)
    with session_scope(url) as session:
        ensure_presets(session=session)
        bridge = create_bridge(session=session, data=SEED_BRIDGE)
        job_id = request_precompute(
            session=session, bridge_id=bridge.id, vehicle_id="harris2007-5axle", grid=ResponseGrid()
        ).id
    settings = Settings(database_url=url, dask_workers=n_workers, worker_poll_s=0.1)
    t0 = time.perf_counter()
    run(settings, until_idle=True)
    seconds = time.perf_counter() - t0
    with session_scope(url) as session:
        job = get_job(session=session, job_id=job_id)
        assert job.state == "done", (job.state, job.error)
        blocks = list(
            session.scalars(
                select(ResponseBlockRecord.data)
                .where(ResponseBlockRecord.set_id == job.set_id)
                .order_by(ResponseBlockRecord.speed_index)
            )
        )
    return seconds, blocks


def main() -> None:
    one, blocks_1 = once(1)
    print(f"1 Dask worker: {one:.1f} s (cluster start-up included)", flush=True)
    two, blocks_2 = once(2)
    print(f"2 Dask workers: {two:.1f} s; speed-up {one / two:.2f}")
    print(f"blocks byte-identical between the runs: {blocks_1 == blocks_2} ({len(blocks_1)} blocks)")


if __name__ == "__main__":
    main()
