"""The fleet and network API's timings: `.venv/bin/python benchmarks/fleet.py`.

Bridges ahead on 10,000 bridges, on SQLite and on PostgreSQL (BFD_TEST_POSTGRES_URL's server, a
fresh database dropped afterwards): 200 straight roads across the Netherlands' box (50.8-53.5 N,
3.4-7.2 E), 50 bridges on each 1 km apart, spans 8-30 m, their decks along the road; a truck on a
random road at a random point, heading along it, asks for the bridges within 10 km (about 10 on
its road, and the crossings of other roads).  Prints per database the median and p99 of
`app.service.places.bridges_ahead` (the lookup: the index's bounding box, then the corridor in numpy) and
of GET /v1/bridges/ahead in process (FastAPI's TestClient: routing, the key, serialisation), and
the same lookup with the index on the deck's start dropped; and how the database plans the box.

The bulk import (POST /v1/bridges:import) of a 1,000-row CSV, in process, on both databases: all
rows new, then the same file again (all updates).  A campaign of 20 bridges run by the worker on a
LocalCluster of 2 (`--only campaign`).

Then the batch call (POST /v1/optimal-damping) against `bfd serve --workers 2` on SQLite with the
paper's bridge and the default set (benchmarks/.cache/default-set.bfdrs, from dae_engine.py) and
its stored profile: the wall time of a call of 1, 10 and 50 items at random speeds, one call at a
time over one kept-alive connection, and of 50 single calls, per item.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import need_default_set, percentile

# isort: split

import argparse
import random
import statistics
import tempfile
import time
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import insert, text

from app.api.main import create_app
from app.formats.geo import destination
from app.service.places import bridges_ahead
from app.settings import Settings
from app.store.db import get_engine, session_scope
from app.store.migrate import upgrade
from app.store.tables import BridgeRow, new_id, utcnow
from tests.support.databases import drop_postgres_database, fresh_postgres_database

ADMIN = "benchmark-admin-key-0123456789"
BOX = (50.8, 53.5, 3.4, 7.2)


def roads(rng: random.Random, n_roads: int, per_road: int) -> list[tuple[tuple[float, float], float]]:
    """(start, heading) of each road; its bridges are every 1 km from the start."""
    out = []
    for _ in range(n_roads):
        start = (rng.uniform(BOX[0] + 0.2, BOX[1] - 0.2), rng.uniform(BOX[2] + 0.3, BOX[3] - 0.3))
        out.append((start, rng.uniform(0.0, 360.0)))
    return out


def fill(
    url: str, layout: list[tuple[tuple[float, float], float]], per_road: int, rng: random.Random
) -> float:
    rows = []
    for r, (start, heading) in enumerate(layout):
        for k in range(per_road):
            span = rng.uniform(8.0, 30.0)
            a = destination(*start, heading, 1000.0 * k)
            b = destination(*a, heading, span)
            rows.append(
                {
                    "id": new_id("br"),
                    "name": f"road {r} bridge {k}",
                    "external_id": f"R{r:03d}-{k:02d}",
                    "span_m": span,
                    "first_frequency_hz": 95.4 / span**0.933 if span > 10 else 10.0,
                    "mass_per_length_kg_m": 17125.0,
                    "damping_ratio": 0.015,
                    "n_modes": 6,
                    "start_lat": a[0],
                    "start_lon": a[1],
                    "end_lat": b[0],
                    "end_lon": b[1],
                    "road": f"road {r}",
                    "created_at": utcnow(),
                }
            )
    t = time.perf_counter()
    with session_scope(url) as session:
        session.execute(insert(BridgeRow), rows)
    return time.perf_counter() - t


def trucks(layout, per_road: int, n: int, rng: random.Random) -> list[tuple[float, float, float]]:
    out = []
    for _ in range(n):
        start, heading = rng.choice(layout)
        lat, lon = destination(*start, heading, rng.uniform(0.0, 1000.0 * (per_road - 10)))
        out.append((lat, lon, heading))
    return out


def time_lookups(url: str, asks, distance_m: float) -> tuple[list[float], list[int]]:
    times, found = [], []
    with session_scope(url) as session:
        for lat, lon, heading in asks:
            t = time.perf_counter()
            items = bridges_ahead(
                session=session, lat=lat, lon=lon, heading_deg=heading, distance_m=distance_m
            )
            times.append(time.perf_counter() - t)
            found.append(len(items))
    return times, found


def time_http(url: str, asks, distance_m: float) -> list[float]:
    times = []
    settings = Settings(database_url=url, admin_api_key=ADMIN, rate_limit_per_s=0)
    with TestClient(create_app(settings)) as api:
        for lat, lon, heading in asks:
            t = time.perf_counter()
            r = api.get(
                "/v1/bridges/ahead",
                headers={"X-API-Key": ADMIN},
                params={"lat": lat, "lon": lon, "heading_deg": heading, "distance_m": distance_m},
            )
            times.append(time.perf_counter() - t)
            assert r.status_code == 200, r.text
    return times


def plan(url: str) -> str:
    box = "start_lat BETWEEN 52 AND 52.1 AND start_lon BETWEEN 5 AND 5.2"
    with get_engine(url).connect() as c:
        if url.startswith("sqlite"):
            rows = c.execute(text(f"EXPLAIN QUERY PLAN SELECT * FROM bridges WHERE {box}")).all()
            return "; ".join(str(r[-1]) for r in rows)
        rows = c.execute(text(f"EXPLAIN SELECT * FROM bridges WHERE {box}")).all()
        return "; ".join(r[0].strip() for r in rows[:2])


def line(label: str, times: list[float]) -> str:
    ms = [1e3 * t for t in times]
    return f"{label}: median {statistics.median(ms):.2f} ms, p99 {percentile(ms, 99):.2f} ms"


def run(url: str, label: str, args) -> None:
    rng = random.Random(args.seed)
    upgrade(url)
    layout = roads(rng, args.roads, args.per_road)
    filled = fill(url, layout, args.per_road, rng)
    asks = trucks(layout, args.per_road, args.queries, rng)
    n = args.roads * args.per_road
    print(f"\n{label}: {n} bridges inserted in {filled:.1f} s; plan of the box: {plan(url)}")
    time_lookups(url, asks[:20], args.distance_m)  # warm the connection and the statements
    times, found = time_lookups(url, asks, args.distance_m)
    print(f"  {line('bridges_ahead', times)}; found median {statistics.median(found):.0f}, max {max(found)}")
    print(f"  {line('GET /v1/bridges/ahead (in process)', time_http(url, asks, args.distance_m))}")
    with get_engine(url).begin() as c:
        c.execute(text("DROP INDEX ix_bridges_start"))
    times, again = time_lookups(url, asks, args.distance_m)
    assert again == found
    print(f"  {line('bridges_ahead without the index', times)}")


def batch_timings(calls: int) -> None:
    import httpx
    from api_load import build_database, start_server, wait_healthy

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'batch.sqlite3'}"
        bridge_id = build_database(url)
        server, base = start_server(url, 2)
        try:
            wait_healthy(base)
            rng = random.Random(5)
            with httpx.Client(base_url=base, headers={"X-API-Key": ADMIN}, timeout=60) as http:

                def call(n: int) -> float:
                    items = [{"bridge_id": bridge_id, "speed_kmh": rng.uniform(60, 120)} for _ in range(n)]
                    t = time.perf_counter()
                    r = http.post(
                        "/v1/optimal-damping", json={"vehicle_id": "harris2007-5axle", "items": items}
                    )
                    elapsed = time.perf_counter() - t
                    assert r.status_code == 200 and all(i["status"] == 200 for i in r.json()["items"]), r.text
                    return elapsed

                for _ in range(40):  # both processes: their histories and lookups in memory
                    call(50)
                print("\nbatch calls, SQLite, bfd serve --workers 2, the default set, one call at a time:")
                for n in (1, 10, 50):
                    times = [call(n) for _ in range(calls)]
                    med = statistics.median(times)
                    print(f"  {n} items: median {1e3 * med:.2f} ms a call, {1e3 * med / n:.2f} ms an item")
                singles = []
                for _ in range(calls):
                    t = time.perf_counter()
                    for _ in range(50):
                        r = http.post(
                            f"/v1/bridges/{bridge_id}/optimal-damping",
                            json={"vehicle_id": "harris2007-5axle", "speed_kmh": rng.uniform(60, 120)},
                        )
                        assert r.status_code == 200
                    singles.append(time.perf_counter() - t)
                med = statistics.median(singles)
                print(f"  50 single calls: median {1e3 * med:.1f} ms, {1e3 * med / 50:.2f} ms an item")
        finally:
            server.terminate()
            server.wait(timeout=30)


def import_timings(url: str, label: str, n: int) -> None:
    """POST /v1/bridges:import of an n-row CSV (in process), then the same file again (updates)."""
    from app.formats.bridge_files import COLUMNS

    upgrade(url)
    rng = random.Random(4)
    lines = [",".join(COLUMNS)]
    for k in range(n):
        span = rng.uniform(8.0, 30.0)
        a = (rng.uniform(BOX[0], BOX[1]), rng.uniform(BOX[2], BOX[3]))
        b = destination(*a, rng.uniform(0, 360), span)
        f1 = 95.4 / span**0.933 if span > 10 else 10.0
        lines.append(
            f"INV-{k:05d},bridge {k},{span:.2f},{f1:.3f},17125,0.015,6,"
            f"{a[0]:.7f},{a[1]:.7f},{b[0]:.7f},{b[1]:.7f},road {k % 37}"
        )
    text = "\n".join(lines) + "\n"
    settings = Settings(database_url=url, admin_api_key=ADMIN, rate_limit_per_s=0)
    with TestClient(create_app(settings)) as api:
        headers = {"X-API-Key": ADMIN, "Content-Type": "text/csv"}
        for what in ("created", "updated"):
            t = time.perf_counter()
            r = api.post("/v1/bridges:import", headers=headers, content=text)
            elapsed = time.perf_counter() - t
            assert r.status_code == 200 and r.json()[what] == n, r.text
            print(f"  {label}: import of {n} rows ({len(text) / 1024:.0f} KiB), all {what}: {elapsed:.2f} s")


def campaign_timing(n_bridges: int, worker_jobs: int, n_speeds: int | None = None) -> None:
    """A campaign of n bridges (spans 8-30 m, the paper truck, 80-90 km/h: 10 speed nodes each,
    or ``n_speeds``) on SQLite, run by `bfd worker`'s loop on a LocalCluster of 2 single-threaded
    workers, with ``worker_jobs`` jobs at once."""
    from app.formats.inputs import BridgeIn
    from app.service.campaigns import CampaignRequest, campaign_status, create_campaign
    from app.service.catalog import create_bridge, ensure_presets
    from workers.runner import run as run_worker

    rng = random.Random(20)
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'campaign.sqlite3'}"
        upgrade(url)
        with session_scope(url) as session:
            ensure_presets(session=session)
            for k in range(n_bridges):
                span = rng.uniform(8.0, 30.0)
                f1 = 95.4 / span**0.933 if span > 10 else 10.0
                create_bridge(
                    session=session,
                    data=BridgeIn(
                        name=f"c{k}", span_m=span, first_frequency_hz=f1, mass_per_length_kg_m=17125.0
                    ),
                )
        request = CampaignRequest(["harris2007-5axle"], None, (80.0, 90.0), (5.0, 45.0), 50.0, n_speeds)
        settings = Settings(
            database_url=url, worker_poll_s=0.05, cache_dir=str(Path(tmp) / "c"), worker_jobs=worker_jobs
        )
        campaign_id = create_campaign(settings=settings, request=request, budget=None)
        t = time.perf_counter()
        run_worker(settings, until_idle=True)
        elapsed = time.perf_counter() - t
        with session_scope(url) as session:
            status = campaign_status(session=session, campaign_id=campaign_id)
        print(
            f"\ncampaign of {n_bridges} bridges (80-90 km/h, {n_speeds or 'default'} speed nodes, "
            "the paper truck), bfd worker on a LocalCluster "
            f"of 2, {worker_jobs} job(s) at once: {elapsed:.0f} s ({elapsed / n_bridges:.1f} s a bridge); "
            f"state {status.state}, "
            f"jobs {status.jobs}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--roads", type=int, default=200)
    parser.add_argument("--per-road", type=int, default=50)
    parser.add_argument("--queries", type=int, default=300)
    parser.add_argument("--distance-m", type=float, default=10_000.0)
    parser.add_argument("--seed", type=int, default=15)
    parser.add_argument("--calls", type=int, default=30, help="batch calls of each size")
    parser.add_argument(
        "--only", choices=["ahead", "batch", "import", "campaign"], action="append", help="default: all"
    )
    parser.add_argument("--campaign-bridges", type=int, default=20)
    parser.add_argument(
        "--campaign-speeds", type=int, default=None, help="speed nodes a bridge (default: 10)"
    )
    parser.add_argument(
        "--worker-jobs", default="1,2", help="BFD_WORKER_JOBS values to run the campaign with, in turn"
    )
    args = parser.parse_args()
    only = set(args.only or ["ahead", "batch", "import", "campaign"])
    if "campaign" in only:
        for worker_jobs in (int(j) for j in args.worker_jobs.split(",")):
            campaign_timing(args.campaign_bridges, worker_jobs, args.campaign_speeds)
    if "import" in only:
        print("\nbulk import, in process (TestClient):")
        with tempfile.TemporaryDirectory() as tmp:
            import_timings(f"sqlite:///{Path(tmp) / 'import.sqlite3'}", "SQLite", 1000)
        url = fresh_postgres_database()
        try:
            import_timings(url, "PostgreSQL", 1000)
        finally:
            get_engine(url).dispose()
            drop_postgres_database(url)
    if "batch" in only:
        need_default_set()
        batch_timings(args.calls)
    if "ahead" not in only:
        return
    with tempfile.TemporaryDirectory() as tmp:
        run(f"sqlite:///{Path(tmp) / 'fleet.sqlite3'}", "SQLite", args)
    url = fresh_postgres_database()
    try:
        run(url, "PostgreSQL", args)
    finally:
        get_engine(url).dispose()
        drop_postgres_database(url)


if __name__ == "__main__":
    main()
