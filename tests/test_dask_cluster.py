"""The real cluster: `dask scheduler` and two `dask worker` processes from the
installed package, on loopback; `bfd worker` pointed at them with BFD_DASK_SCHEDULER runs a small
campaign; one Dask worker is killed with SIGKILL once blocks are being stored; every job still
finishes, with blocks byte-identical to a direct computation (what a LocalCluster stores,
tests/test_worker.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from sqlalchemy import func, select

from app.formats.inputs import BridgeIn
from app.physics.presets import build_vehicle
from app.physics.response_codec import encode_block
from app.physics.responses import ResponseGrid, compute_block
from app.service.campaigns import CampaignRequest, campaign_status, create_campaign
from app.service.catalog import create_bridge
from app.settings import Settings
from app.store.db import session_scope
from app.store.rows import beam
from app.store.tables import BridgeRow, Job, ResponseBlockRecord, ResponseSetRecord
from tests.support.servers import free_port, wait_until

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
SPEEDS = (80.0, 82.0)


def _start(args: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        args, cwd=ROOT, stdout=log.open("wb"), stderr=subprocess.STDOUT, env={**os.environ, **(env or {})}
    )


def _stop(process: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if process.poll() is None:
        process.send_signal(sig)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _stored_blocks(url: str) -> int:
    with session_scope(url) as session:
        return session.scalar(select(func.count()).select_from(ResponseBlockRecord)) or 0


def test_a_campaign_survives_a_killed_dask_worker_with_identical_blocks(db_url, tmp_path):
    with session_scope(db_url) as session:
        for k, span in enumerate((10.0, 14.0)):
            create_bridge(
                session=session,
                data=BridgeIn(
                    name=f"b{k}", span_m=span, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0
                ),
            )
    request = CampaignRequest(["harris2007-5axle"], None, SPEEDS, (5.0, 45.0), 10.0, n_speeds=3)
    campaign_id = create_campaign(settings=Settings(database_url=db_url), request=request, budget=None)
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = _start(
        [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        tmp_path / "scheduler.log",
    )
    workers = [
        _start(
            [
                str(BIN / "dask"),
                "worker",
                address,
                "--nthreads",
                "1",
                "--no-nanny",
                "--no-dashboard",
                "--name",
                f"w{i}",
            ],
            tmp_path / f"dask-worker-{i}.log",
            {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
        )
        for i in range(2)
    ]
    bfd = None
    try:
        bfd = _start(
            [sys.executable, "-m", "app.cli", "worker"],
            tmp_path / "bfd-worker.log",
            {"BFD_DATABASE_URL": db_url, "BFD_DASK_SCHEDULER": address, "BFD_WORKER_POLL_S": "0.1"},
        )
        wait_until(lambda: _stored_blocks(db_url) >= 1, 180.0, "a first stored block")
        assert _stored_blocks(db_url) < 6, "the kill must come while blocks are still in flight"
        workers[0].send_signal(signal.SIGKILL)
        workers[0].wait(timeout=30)

        def finished() -> bool:
            with session_scope(db_url) as session:
                return campaign_status(session=session, campaign_id=campaign_id).state in ("done", "failed")

        wait_until(finished, 300.0, "the campaign's end")
    finally:
        if bfd is not None:
            _stop(bfd)
        for w in workers:
            _stop(w)
        _stop(scheduler)
    logs = "\n".join(p.read_text(errors="replace")[-2000:] for p in sorted(tmp_path.glob("*.log")))
    # the scheduler saw the worker go, while the campaign ran on
    assert "Remove worker" in (tmp_path / "scheduler.log").read_text() and "name: w0" in logs, logs
    with session_scope(db_url) as session:
        status = campaign_status(session=session, campaign_id=campaign_id)
        assert status.state == "done" and status.jobs["done"] == 2, (status, logs)
        truck = build_vehicle("harris2007-5axle")
        for record in session.scalars(select(ResponseSetRecord)):
            assert record.complete
            grid = ResponseGrid(**record.grid)
            deck = beam(session.get(BridgeRow, record.bridge_id))
            stored = {
                r.speed_index: r.data
                for r in session.scalars(
                    select(ResponseBlockRecord).where(ResponseBlockRecord.set_id == record.id)
                )
            }
            assert sorted(stored) == list(range(grid.n_speeds))
            for i, data in stored.items():
                assert data == encode_block(compute_block(truck, deck, grid, i)), (record.bridge_id, i)
        assert {j.state for j in session.scalars(select(Job))} == {"done"}
