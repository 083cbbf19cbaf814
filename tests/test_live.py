"""A live server (`bfd serve` in its own process, on loopback) and the example client against it."""

import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.support.servers import LIVE_ADMIN

ROOT = Path(__file__).resolve().parents[1]
ADMIN = LIVE_ADMIN


def test_example_client_against_a_live_server(live):
    server, bridge_id = live
    base = server.base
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
    # the server's own log (uvicorn's and ours) holds neither key
    bad = httpx.get(f"{base}/v1/bridges", headers={"X-API-Key": key + "-wrong"})
    assert bad.status_code == 401
    log = server.log()
    assert "Application startup complete" in log  # the log is there, and it is clean
    assert key not in log and ADMIN not in log
