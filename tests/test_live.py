"""A live server (`bfd serve` in its own process, on loopback) and the example client against it."""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from distributed import Client, LocalCluster

from app.catalog import add_profile, create_bridge
from app.db import session_scope
from app.inputs import BridgeIn
from app.physics.profiles import synthesize_profile
from app.physics.responses import ResponseGrid
from app.precompute import request_precompute
from app.settings import Settings
from workers.runner import run

ROOT = Path(__file__).resolve().parents[1]
ADMIN = "admin-key-for-live-tests-0123"
GRID = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def live(db_url):
    with session_scope(db_url) as session:
        bridge = create_bridge(
            session=session,
            data=BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0),
        )
        add_profile(
            session=session,
            bridge_id=bridge.id,
            profile=synthesize_profile(22.0, roughness="B", seed=5, x0_m=-11.0),
            source="json",
        )
        request_precompute(session=session, bridge_id=bridge.id, vehicle_id="harris2007-5axle", grid=GRID)
        bridge_id = bridge.id
    cluster = LocalCluster(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None)
    with Client(cluster) as client:
        run(Settings(database_url=db_url, worker_poll_s=0.05), client=client, until_idle=True)
    cluster.close()
    port = _free_port()
    env = {**os.environ, "BFD_DATABASE_URL": db_url, "BFD_PORT": str(port), "BFD_ADMIN_API_KEY": ADMIN}
    server = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(200):
            try:
                if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.1)
        else:
            pytest.fail(f"server did not start: {server.stderr.read1().decode() if server.stderr else ''}")
        yield base, bridge_id
    finally:
        server.terminate()
        server.wait(timeout=20)


def test_example_client_against_a_live_server(live):
    base, bridge_id = live
    key = httpx.post(f"{base}/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "fleet"}).json()[
        "key"
    ]
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "client.py"),
            "--url",
            base,
            "--key",
            key,
            "--speed",
            "80.5",
            "--speed",
            "81.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines() if line.strip()[:1].isdigit() and "." in line]
    assert [float(r[0]) for r in rows] == [80.5, 81.5]
    direct = httpx.post(
        f"{base}/v1/bridges/{bridge_id}/optimal-damping",
        headers={"X-API-Key": key},
        json={"vehicle_id": "harris2007-5axle", "speed_kmh": 81.5},
    ).json()
    assert float(rows[1][1]) == pytest.approx(direct["damping_kns_m"], abs=0.005)
    # a speed no precompute covers: the client stops with the server's message
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "client.py"), "--url", base, "--key", key, "--speed", "100"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1 and "HTTP 409" in out.stderr and "covers 100 km/h" in out.stderr
