"""A large campaign's POST and a GET's latency on the same server while it runs, this revision
against another: `.venv/bin/python benchmarks/campaign_bounds.py --other /tmp/before`.

``--other`` is a work tree of the revision to compare (``git worktree add /tmp/before cb3cddd``).
Each side gets a fresh SQLite database (or, with ``--postgres``, a fresh PostgreSQL database on
BFD_TEST_POSTGRES_URL's server), migrated by its own ``bfd db upgrade``, and its own ``bfd serve``
(one process, no rate limit) started from its own code; everything else goes over HTTP, so the
two sides run the same requests.  Per side: ``--bridges`` bridges imported as one CSV, then
GET /v1/bridges/{id} one after another for 3 s (the latency with nothing else running), then a
campaign over all bridges (the paper truck, 80-90 km/h: 10 speed nodes) POSTed from one
thread while another thread keeps GETting with a client key of the database: the POST's wall
time, and the GETs' latency while the POST was in flight (p50, p99, max, how many were answered,
and those not answered 200).  The sides take turns,
``--rounds`` times.

``--only import``: an import with many errors (the attacker's file: 10,000 GeoJSON features of 300
unknown properties each, 27 MiB), POSTed to a fresh server of each side: the answer's status, time
and size, and the API process's resident memory before and at its peak (VmHWM).
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import percentile

# isort: split

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from app.formats.bridge_files import COLUMNS
from tests.support.databases import drop_postgres_database, fresh_postgres_database
from tests.support.servers import free_port, healthy_within

ADMIN = "benchmark-admin-key-0123456789"
H = {"X-API-Key": ADMIN}
HEADER = ",".join(COLUMNS)
BASELINE_S = 3.0
CAMPAIGN = {"vehicle_ids": ["harris2007-5axle"], "all_bridges": True, "speed_kmh": {"min": 80.0, "max": 90.0}}


def inventory(n: int) -> str:
    rows = [
        f"B-{k},bridge {k},{8 + (k % 23)},{6 + (k % 7)},{15000 + 10 * (k % 200)},,,,,,," for k in range(n)
    ]
    return "\n".join([HEADER, *rows]) + "\n"


class Side:
    """One revision's server over its own fresh database."""

    def __init__(self, name: str, root: Path | None, work: Path, postgres: bool) -> None:
        self.name, self.root = name, root
        self.url = fresh_postgres_database() if postgres else f"sqlite:///{work / f'{name}.sqlite3'}"
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "BFD_DATABASE_URL": self.url,
            "BFD_PORT": str(self.port),
            "BFD_ADMIN_API_KEY": ADMIN,
            "BFD_RATE_LIMIT_PER_S": "0",
            "BFD_CACHE_DIR": str(work / f"{name}-cache"),
        }
        if root is not None:
            self.env["PYTHONPATH"] = str(root)
        self.log = open(work / f"{name}.log", "ab")  # kept open for the server's life
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        cwd = self.root or Path.cwd()
        subprocess.run(
            [sys.executable, "-m", "app.cli", "db", "upgrade"],
            env=self.env,
            cwd=cwd,
            check=True,
            stdout=self.log,
        )
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve"],
            env=self.env,
            cwd=cwd,
            stdout=self.log,
            stderr=self.log,
        )
        if not healthy_within(self.base, 60.0, self.process):
            self.log.flush()
            sys.exit(f"{self.name}: the server did not start:\n{Path(self.log.name).read_text()[-3000:]}")

    def stop(self) -> None:
        if self.process is not None:
            self.process.terminate()
            self.process.wait(30)
        self.log.close()
        if self.url.startswith("postgresql"):
            drop_postgres_database(self.url)


def gets(client: httpx.Client, path: str, until: threading.Event | float) -> list[tuple[float, int]]:
    """(latency s, status) of GET ``path`` one after another until ``until`` is set (or its time)."""
    out = []
    while not (until.is_set() if isinstance(until, threading.Event) else time.perf_counter() > until):
        t = time.perf_counter()
        status = client.get(path).status_code
        out.append((time.perf_counter() - t, status))
    return out


def one_round(side: Side, n_bridges: int) -> dict[str, Any]:
    with (
        httpx.Client(base_url=side.base, timeout=600) as client,
        httpx.Client(base_url=side.base, timeout=600) as other,
    ):
        r = client.post(
            "/v1/bridges:import", headers={**H, "Content-Type": "text/csv"}, content=inventory(n_bridges)
        )
        assert r.status_code == 200, r.text
        bridge = client.get("/v1/bridges", headers=H, params={"limit": 1}).json()["items"][0]["id"]
        path = f"/v1/bridges/{bridge}"
        # a client key of the database: its use is recorded (a write, every 10 s per process)
        other.headers["X-API-Key"] = client.post("/v1/api-keys", headers=H, json={"name": "reader"}).json()[
            "key"
        ]
        idle = gets(other, path, time.perf_counter() + BASELINE_S)
        done = threading.Event()
        during: list[tuple[float, int]] = []
        reader = threading.Thread(target=lambda: during.extend(gets(other, path, done)))
        reader.start()
        t = time.perf_counter()
        r = client.post("/v1/campaigns", headers=H, json=CAMPAIGN)
        post_s = time.perf_counter() - t
        done.set()
        reader.join()
        assert r.status_code == 202, r.text
        return {"post_s": post_s, "jobs": r.json()["jobs"], "idle": idle, "during": during}


def many_errors(n_features: int = 10_000, n_unknown: int = 300) -> bytes:
    junk = {f"u{i:03d}": 0 for i in range(n_unknown)}
    features = [
        {
            "type": "Feature",
            "geometry": None,
            "properties": {
                "external_id": f"E-{k}",
                "span_m": 10,
                "first_frequency_hz": 10,
                "mass_per_length_kg_m": 17125,
                **junk,
            },
        }
        for k in range(n_features)
    ]
    return json.dumps({"type": "FeatureCollection", "features": features}, separators=(",", ":")).encode()


def memory_kib(pid: int) -> dict[str, int]:
    with open(f"/proc/{pid}/status") as f:
        return {
            k: int(v.split()[0]) for k, v in (line.split(":", 1) for line in f) if k in ("VmRSS", "VmHWM")
        }


def import_round(side: Side, body: bytes) -> str:
    assert side.process is not None
    before = memory_kib(side.process.pid)
    with httpx.Client(base_url=side.base, timeout=600) as client:
        t = time.perf_counter()
        r = client.post(
            "/v1/bridges:import", headers={**H, "Content-Type": "application/geo+json"}, content=body
        )
        elapsed = time.perf_counter() - t
    after = memory_kib(side.process.pid)
    listed = len(r.json().get("errors") or [])
    return (
        f"{side.name:>7}: {r.status_code} in {elapsed:.1f} s, {len(r.content) / 2**20:.2f} MiB answer "
        f"({listed} errors listed, error_count {r.json().get('error_count', 'not given')}); API process "
        f"{before['VmRSS'] / 1024:.0f} MiB before, peak {after['VmHWM'] / 1024:.0f} MiB"
    )


def report(name: str, result: dict[str, Any]) -> str:
    def stats(answers: list[tuple[float, int]]) -> str:
        ms = [1000.0 * t for t, _ in answers]
        bad = sorted({status for _, status in answers if status != 200})
        return (
            f"p50 {percentile(ms, 50):6.1f} ms  p99 {percentile(ms, 99):7.1f} ms  max {max(ms):7.1f} ms  "
            f"({len(ms)} GETs{', not 200: ' + str(bad) if bad else ''})"
        )

    return (
        f"{name:>7}: POST of {result['jobs']} jobs {result['post_s']:.2f} s\n"
        f"         GET idle:   {stats(result['idle'])}\n"
        f"         GET during: {stats(result['during']) if result['during'] else 'none answered'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--other", type=Path, help="a work tree of the revision to compare")
    parser.add_argument("--bridges", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--postgres", action="store_true")
    parser.add_argument("--only", choices=["campaign", "import"], action="append", help="default: both")
    args = parser.parse_args()
    only = set(args.only or ["campaign", "import"])
    sides: list[tuple[str, Path | None]] = [("this", None)]
    if args.other is not None:
        sides.insert(0, ("other", args.other.resolve()))
    with tempfile.TemporaryDirectory(prefix="bfd-campaign-bounds-") as tmp:
        if "campaign" in only:
            print(
                f"campaign of {args.bridges} bridges x 1 vehicle on "
                f"{'PostgreSQL' if args.postgres else 'SQLite'}, bfd serve (1 process); {args.rounds} "
                "rounds, the sides taking turns"
            )
            for k in range(args.rounds):
                for name, root in sides:
                    # a fresh database each round: the campaign then queues every job anew
                    side = Side(f"{name}{k}", root, Path(tmp), args.postgres)
                    try:
                        side.start()
                        print(report(name, one_round(side, args.bridges)), flush=True)
                    finally:
                        side.stop()
        if "import" in only:
            body = many_errors()
            print(f"import of {len(body) / 2**20:.1f} MiB: 10,000 features of 300 unknown properties")
            for name, root in sides:
                side = Side(name, root, Path(tmp), args.postgres)
                try:
                    side.start()
                    print(import_round(side, body), flush=True)
                finally:
                    side.stop()


if __name__ == "__main__":
    main()
