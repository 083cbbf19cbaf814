"""Reads cost what they weigh: a page of bridges by the rows it asks for and an outline by the
samples it reads (one drawn before, from the process's cache, costs a plain request), client reads
take turns one at a time in their own lane, and a route's own 429 is held back as the gate's are;
a name search that the trigram index can serve on PostgreSQL.  On SQLite and PostgreSQL."""

import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, text

import app.api.bridges
from app.api.main import create_app
from app.physics.profile import RoadProfile
from app.service.catalog import add_profile, get_bridge, list_bridges
from app.settings import Settings
from app.store.db import session_scope
from app.store.tables import BridgeRow
from tests.support.servers import LIVE_ADMIN, wait_until

ADMIN = {"X-API-Key": LIVE_ADMIN}
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}


def frozen(db_url: str, burst: int, **settings) -> TestClient:
    """The app with a budget of ``burst`` tokens per key that never refills."""
    api = create_app(
        Settings(
            database_url=db_url,
            admin_api_key=LIVE_ADMIN,
            rate_limit_per_s=1,
            rate_limit_burst=burst,
            **{"rate_limit_hold_s": 0, **settings},
        )
    )
    api.state.rate.clock = lambda: 1000.0
    return TestClient(api)


def new_key(api: TestClient) -> dict[str, str]:
    return {"X-API-Key": api.post("/v1/api-keys", headers=ADMIN, json={"name": "reader"}).json()["key"]}


def test_a_page_costs_a_token_per_25_rows_it_asks_for(db_url):
    with frozen(db_url, burst=45) as api:
        for k in range(3):
            api.post("/v1/bridges", headers=ADMIN, json={**PAPER, "name": f"bridge {k}"})
        key = new_key(api)
        assert api.get("/v1/bridges", headers=key, params={"limit": 500}).status_code == 200  # 20
        assert api.get("/v1/bridges", headers=key, params={"limit": 500, "name": "bridge"}).status_code == 200
        assert api.get("/v1/bridges", headers=key, params={"limit": 100}).status_code == 200  # 4
        refused = api.get("/v1/bridges", headers=key, params={"limit": 50})  # 2 of the 1 left
        assert refused.status_code == 429 and "rate limit" in refused.json()["detail"]
        assert api.get("/v1/bridges", headers=key, params={"limit": 25}).json()["total"] == 3  # the last


def test_a_limit_the_route_refuses_is_a_422_at_the_most_a_page_costs(db_url):
    with frozen(db_url, burst=20) as api:
        for bad in ("0", "501", "x", "²", "9" * 5000):
            key = new_key(api)
            r = api.get("/v1/bridges", headers=key, params={"limit": bad})
            assert r.status_code == 422 and r.json()["detail"].startswith("query.limit"), bad
            assert api.get("/v1/bridges", headers=key, params={"limit": 1}).status_code == 429  # all 20


def test_the_rows_a_query_string_asks_for():
    from app.api.deps import WeighsRows

    rows = WeighsRows("limit", 25, default=50, most=500)
    assert rows.tokens(b"") == 2.0 and rows.tokens(b"limit=10") == 1.0 and rows.tokens(b"limit=100") == 4.0
    for sent in (b"limit=500", b"limit=10&limit=500", b"limit=abc", b"limit=%C2%B2", b"limit=" + b"9" * 5000):
        assert rows.tokens(sent) == 20.0, sent


def long_profile(db_url: str, bridge_id: str, n_samples: int) -> None:
    rng = np.random.default_rng(5)
    with session_scope(db_url) as session:
        profile = RoadProfile(-50.0, 0.005, np.cumsum(rng.normal(0, 1e-5, n_samples)))
        add_profile(session=session, bridge_id=bridge_id, profile=profile, source="json")


def test_an_outline_costs_the_samples_it_reads_and_one_drawn_before_a_plain_request(db_url):
    with frozen(db_url, burst=20) as api:
        bridge_id = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()["id"]
        long_profile(db_url, bridge_id, 400_000)  # 8 tokens to draw
        key = new_key(api)
        path = f"/v1/bridges/{bridge_id}/profiles/1/outline"
        first = api.get(path, headers=key, params={"points": 3000})
        assert first.status_code == 200 and len(first.json()["x_m"]) <= 3000  # 8: 12 left
        # stretches of 512 samples from 1,562 to 3,123 points: the same outline, drawn before
        for points in (3000, 2500, 2000):
            assert api.get(path, headers=key, params={"points": points}).content == first.content
        assert api.get(path, headers=key, params={"points": 1000}).status_code == 200  # 1024: 8, 1 left
        refused = api.get(path, headers=key, params={"points": 100})
        assert refused.status_code == 429 and "outline of 400000 samples" in refused.json()["detail"]


def test_client_reads_take_turns_one_at_a_time(db_url, monkeypatch):
    """Reads run in threads of the API process (pages and outlines in its read process); at once,
    each holding the GIL, they took another key's query from p99 7 ms to 296 ms
    (benchmarks/read_flood.py)."""
    running, most, release = [0], [0], threading.Event()
    lock = threading.Lock()

    def slow_bridge(**kwargs):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        release.wait(30)
        with lock:
            running[0] -= 1
        return get_bridge(**kwargs)

    monkeypatch.setattr(app.api.bridges, "get_bridge", slow_bridge)
    with TestClient(create_app(Settings(database_url=db_url, admin_api_key=LIVE_ADMIN))) as api:
        bridge_id = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()["id"]
        keys = [new_key(api) for _ in range(3)]
        answers: list[int] = []
        readers = [
            threading.Thread(
                target=lambda k=k: answers.append(api.get(f"/v1/bridges/{bridge_id}", headers=k).status_code)
            )
            for k in keys
        ]
        for t in readers:
            t.start()
        lanes = api.app.state.lanes

        def arrived() -> bool:  # each read running, or waiting for its turn
            return running[0] + (lanes["read"].waiting if "read" in lanes else 0) == 3

        try:
            wait_until(arrived, what="every read running or waiting")
        finally:
            release.set()
            for t in readers:
                t.join(30)
        assert answers == [200, 200, 200] and most[0] == 1


def test_a_routes_own_429_is_held_back_as_the_gates_are(db_url):
    """A robust query that its key's budget cannot pay is refused after the hold (never past its
    Retry-After), so a client retrying at once costs one refusal per hold."""
    with frozen(db_url, burst=12, rate_limit_hold_s=0.5) as api:
        key = new_key(api)
        ask = {"vehicle_id": "harris2007-5axle", "speed_kmh": 81.0, "speed_uncertainty_kmh": 3.0}
        assert api.post("/v1/bridges/br_0123/optimal-damping", headers=key, json=ask).status_code == 404
        t = time.monotonic()  # 2 tokens left: the gate takes 1, the route's charge wants 9 more
        refused = api.post("/v1/bridges/br_0123/optimal-damping", headers=key, json=ask)
        took = time.monotonic() - t
        assert refused.status_code == 429 and "robust" in refused.json()["detail"]
        # a lower bound: a slower machine only adds to it
        assert took >= 0.5 and int(refused.headers["Retry-After"]) >= 1


def test_a_name_search_can_be_served_by_the_trigram_index(db_url):
    """On 10,000 bridges: the statements a name search runs can be answered from the trigram
    index on the folded name (the planner may still prefer a scan of so small a table: ~2 ms)."""
    if not db_url.startswith("postgresql"):
        pytest.skip("the trigram index is PostgreSQL's (SQLite has a b-tree of the same name)")
    rivers = ("Vecht", "Aa", "Maas", "Waal", "IJssel", "Dommel", "Berkel", "Regge", "Linge", "Dinkel")
    with session_scope(db_url) as session:
        session.add_all(
            BridgeRow(
                name=f"N{k % 997} over the {rivers[k % 10]} {k}",
                span_m=10.0,
                first_frequency_hz=9.0,
                mass_per_length_kg_m=15000.0,
                damping_ratio=0.015,
                n_modes=6,
            )
            for k in range(10_000)
        )
    with session_scope(db_url) as session:
        session.execute(text("ANALYZE bridges"))
        ran: list[tuple[str, object]] = []
        bind = session.connection()
        event.listen(bind, "before_cursor_execute", lambda c, cur, sql, params, *_: ran.append((sql, params)))
        items, total = list_bridges(session=session, limit=50, offset=0, name="DINKEL 99")
        assert total == 12 and {b.name for b in items} >= {"N99 over the Dinkel 99"}
        searches = [(sql, params) for sql, params in ran if "name_folded" in sql and "LIKE" in sql.upper()]
        assert len(searches) == 2  # the count and the page
        session.execute(text("SET LOCAL enable_seqscan = off"))
        for sql, params in searches:
            plan = "\n".join(bind.exec_driver_sql("EXPLAIN " + sql, params).scalars())
            assert "ix_bridges_name_folded" in plan, plan
