"""Bulk import of a bridge inventory: CSV rows and GeoJSON features validated first,
every error with its number, nothing stored unless all pass (or the valid ones with partial=true),
re-imports updating by external_id, and a bridge with response sets keeping its physics."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from app.formats.bridge_files import COLUMNS
from app.settings import Settings
from tests.support.servers import LIVE_ADMIN
from tests.test_places import destination

H = {"X-API-Key": LIVE_ADMIN}
HEADER = ",".join(COLUMNS)
# 0.00009 degrees of latitude are 10.0 m
ROWS = [
    "NL-1,Vecht,10,10,17125,0.015,6,52.5,6.0,52.50009,6.0,A28",
    "NL-2,Dedemsvaart,20,5.2,15000,,,52.6,6.1,52.60018,6.1,N377",
    "NL-3,no place,15,7,16000,0.02,4,,,,,",
]


def send(api, text: str, content_type: str = "text/csv", **params):
    return api.post(
        "/v1/bridges:import", headers={**H, "Content-Type": content_type}, content=text, params=params
    )


def bridges(api) -> dict[str, dict]:
    items = api.get("/v1/bridges", headers=H, params={"limit": 500}).json()["items"]
    return {b["external_id"]: b for b in items}


def test_a_csv_inventory_is_stored_and_a_reimport_updates_it(api):
    r = send(api, "\n".join([HEADER, *ROWS]) + "\n")
    assert r.status_code == 200, r.text
    assert r.json() == {"created": 3, "updated": 0, "errors": [], "error_count": 0}
    got = bridges(api)
    assert got["NL-1"]["location"] == {
        "start_lat": 52.5,
        "start_lon": 6.0,
        "end_lat": 52.50009,
        "end_lon": 6.0,
        "road": "A28",
    }
    assert got["NL-2"]["damping_ratio"] == 0.015 and got["NL-2"]["n_modes"] == 6  # the defaults
    assert got["NL-3"]["location"] is None and got["NL-3"]["n_modes"] == 4
    renamed = [ROWS[0].replace("Vecht", "Vecht (new deck joints)"), *ROWS[1:]]
    again = send(api, "\n".join([HEADER, *renamed]))
    assert again.json() == {"created": 0, "updated": 3, "errors": [], "error_count": 0}
    after = bridges(api)
    assert len(after) == 3 and after["NL-1"]["name"] == "Vecht (new deck joints)"
    assert after["NL-1"]["id"] == got["NL-1"]["id"]


def test_every_bad_row_is_reported_and_nothing_is_stored_unless_partial(api):
    bad = [
        ROWS[0],
        "NL-2,Dedemsvaart,ten,5.2,15000,,,52.6,6.1,52.60018,6.1,N377",  # row 2: not a number
        ROWS[2],
        "NL-4,north pole,10,10,17125,,,95,6.0,52.5,6.0,",  # row 4: latitude out of range
        "NL-5,far apart,10,10,17125,,,52.5,6.0,52.6,6.0,",  # row 5: 11 km is not a 10 m span
        "NL-1,twice,10,10,17125,,,,,,,",  # row 6: NL-1 again
        "NL-7,half a place,10,10,17125,,,52.5,6.0,,,",  # row 7: two of four coordinates
        ",no id,10,10,17125,,,,,,,",  # row 8: no external_id
    ]
    text = "\n".join([HEADER, *bad])
    r = send(api, text)
    assert r.status_code == 422, r.text
    errors = r.json()["errors"]
    assert [(e["row"], e["field"]) for e in errors] == [
        (2, "span_m"),
        (4, "location.start_lat"),
        (5, "location"),
        (6, "external_id"),
        (7, "end_lat"),
        (8, "external_id"),
    ]
    assert (
        r.json()["detail"].startswith("body: row 2: span_m: not a number")
        and "nothing was stored" in r.json()["detail"]
    )
    assert bridges(api) == {}
    partial = send(api, text, partial="true")
    assert partial.status_code == 200, partial.text
    assert partial.json()["created"] == 2 and [e["row"] for e in partial.json()["errors"]] == [
        2,
        4,
        5,
        6,
        7,
        8,
    ]
    assert sorted(bridges(api)) == ["NL-1", "NL-3"]


def test_a_geojson_inventory_takes_the_deck_from_its_linestring(api):
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[6.0, 52.5], [6.0, 52.50009]]},
                "properties": {
                    "external_id": "G-1",
                    "name": "lon first",
                    "span_m": 10,
                    "first_frequency_hz": 10,
                    "mass_per_length_kg_m": 17125,
                    "road": "A28",
                },
            },
            {
                "type": "Feature",
                "geometry": None,
                "properties": {
                    "external_id": "G-2",
                    "span_m": 12.5,
                    "first_frequency_hz": 8.0,
                    "mass_per_length_kg_m": 16000.0,
                },
            },
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [6, 52]},
                "properties": {"span_m": 1},
            },
            {"type": "Feature", "geometry": None, "properties": {"external_id": "G-4", "colour": "red"}},
        ],
    }
    r = send(api, json.dumps(doc), "application/geo+json")
    assert r.status_code == 422, r.text
    assert [(e["feature"], e["field"]) for e in r.json()["errors"]] == [(3, "geometry"), (4, "colour")]
    doc["features"] = doc["features"][:2]
    ok = send(api, json.dumps(doc), "application/geo+json")
    assert ok.json() == {"created": 2, "updated": 0, "errors": [], "error_count": 0}
    got = bridges(api)
    assert got["G-1"]["location"]["start_lat"] == 52.5 and got["G-1"]["location"]["start_lon"] == 6.0
    assert got["G-1"]["location"]["road"] == "A28" and got["G-2"]["location"] is None


def test_a_bridge_with_response_sets_keeps_its_physics(api, db_url):
    from app.physics.responses import ResponseGrid
    from app.service.precompute import request_precompute
    from app.store.db import session_scope

    assert send(api, "\n".join([HEADER, ROWS[0]])).status_code == 200
    bridge_id = bridges(api)["NL-1"]["id"]
    with session_scope(db_url) as session:
        request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=ResponseGrid()
        )
    longer = ROWS[0].replace(",10,10,17125", ",11,10,17125").replace("52.50009", "52.50010")
    r = send(api, "\n".join([HEADER, longer]))
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "span_m"
    assert "response sets" in r.json()["errors"][0]["detail"]
    assert bridges(api)["NL-1"]["span_m"] == 10.0
    renamed = ROWS[0].replace("Vecht", "Vecht bridge")  # its name and place may change
    assert send(api, "\n".join([HEADER, renamed])).json()["updated"] == 1


@pytest.mark.parametrize(
    ("text", "content_type", "status", "start"),
    [
        ("name,span_m\nx,10\n", "text/csv", 422, "body: the header must be"),
        ("", "text/csv", 422, "body: an empty file"),
        ("{}", "application/geo+json", 422, "body: a GeoJSON FeatureCollection"),
        ("{", "application/geo+json", 422, "body: not valid JSON"),
        (HEADER + "\n1,2\n", "text/csv", 422, "body: row 1: body: 2 fields, not 12"),
        ("anything", "application/pdf", 415, "Content-Type 'application/pdf' is not an inventory format"),
    ],
)
def test_a_file_that_is_not_an_inventory_is_refused(api, text, content_type, status, start):
    r = send(api, text, content_type)
    assert r.status_code == status, r.text
    assert r.json()["detail"].startswith(start)


def test_a_client_key_cannot_import(api):
    key = api.post("/v1/api-keys", headers=H, json={"name": "fleet"}).json()["key"]
    r = api.post(
        "/v1/bridges:import",
        headers={"X-API-Key": key, "Content-Type": "text/csv"},
        content="\n".join([HEADER, ROWS[0]]),
    )
    assert r.status_code == 403


def test_the_example_inventory_imports_and_the_fleet_client_plans_a_trip(db_url, tmp_path):
    """examples/inventory.csv is a valid inventory; examples/fleet_client.py finds the bridges
    ahead of its default position and gets each one's answer or error in one batch call."""
    import sys
    from pathlib import Path

    from tests.support.seeding import seed_small_set

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "examples"))
    try:
        import fleet_client
    finally:
        sys.path.pop(0)
    seeded = seed_small_set(db_url)  # the paper's bridge with a set and a profile
    settings = Settings(
        database_url=db_url, admin_api_key=LIVE_ADMIN, rate_limit_per_s=0, cache_dir=str(tmp_path)
    )
    with TestClient(create_app(settings)) as api:
        r = send(api, (root / "examples" / "inventory.csv").read_text())
        assert r.status_code == 200, r.text
        assert r.json()["created"] == 36 and r.json()["errors"] == []
        spans = [b["span_m"] for b in bridges(api).values()]
        assert min(spans) >= 8 and max(spans) <= 30
        # the paper's bridge on the A28, 100 m ahead of the client's default position (before the rest)
        lat, lon = 52.42, 6.02
        start = destination(lat, lon, 20.0, 100.0)
        end = destination(*start, 20.0, 10.0)
        where = {
            "start_lat": start[0],
            "start_lon": start[1],
            "end_lat": end[0],
            "end_lon": end[1],
            "road": "A28",
        }
        assert api.put(f"/v1/bridges/{seeded}/location", headers=H, json=where).status_code == 200
        api.headers.update(H)
        trip = fleet_client.plan(api, lat=lat, lon=lon, heading_deg=20.0, speed_kmh=81.3)
    names = [t["bridge"]["name"] for t in trip]
    assert names[0] == "paper" and all(n.startswith("A28") for n in names[1:]) and len(names) >= 3
    assert [t["distance_m"] for t in trip] == sorted(t["distance_m"] for t in trip)
    assert trip[0]["status"] == 200 and 5.0 <= trip[0]["result"]["damping_kns_m"] <= 45.0
    # the inventory's bridges have no profile yet: each is its own 422, the trip goes on
    assert {t["status"] for t in trip[1:]} == {422}
    assert "no stored profile" in trip[1]["error"]["detail"]


def test_an_inventory_of_more_than_the_limit_is_refused_whole(api, monkeypatch):
    import app.formats.bridge_files as bridge_files

    monkeypatch.setattr(bridge_files, "MAX_RECORDS", 2)
    r = send(api, "\n".join([HEADER, *ROWS]))
    assert r.status_code == 422 and r.json()["detail"] == "body: more than 2 bridges; split the file"
    assert bridges(api) == {}


def test_make_run_seeds_the_example_inventory_once(db_url, tmp_path):
    """`bfd up` imports examples/inventory.csv: every row a bridge with the file's values, a
    second run matches them by external_id instead of adding 36 more; no file, nothing."""
    import csv

    from sqlalchemy import func, select

    from app.local import EXAMPLE_INVENTORY, seed_inventory
    from app.store.db import session_scope
    from app.store.tables import BridgeRow, Job

    rows = list(csv.DictReader(EXAMPLE_INVENTORY.read_text().splitlines()))
    assert len(rows) == 36
    for _ in range(2):
        with session_scope(db_url) as session:
            assert seed_inventory(session) == 36
    with session_scope(db_url) as session:
        assert session.scalar(select(func.count(BridgeRow.id))) == 36
        assert session.scalar(select(func.count(Job.id))) == 0  # nothing precomputed
        for row in rows:
            bridge = session.scalars(
                select(BridgeRow).where(BridgeRow.external_id == row["external_id"])
            ).one()
            assert (bridge.name, bridge.span_m, bridge.first_frequency_hz) == (
                row["name"],
                float(row["span_m"]),
                float(row["first_frequency_hz"]),
            )
            assert bridge.location["road"] == row["road"]
        assert seed_inventory(session, tmp_path / "absent.csv") == 0


def _feature(k: int, **properties) -> dict:
    return {
        "type": "Feature",
        "geometry": None,
        "properties": {
            "external_id": f"F-{k}",
            "span_m": 10,
            "first_frequency_hz": 10,
            "mass_per_length_kg_m": 17125,
            **properties,
        },
    }


def test_an_import_with_many_errors_lists_the_first_100_and_counts_all(api):
    """Odd features carry two unknown properties (two reading errors each), even ones a negative
    span (one validation error each): 300 errors, of which the first 100 in feature order are
    listed (features 1 to 66, then the first of feature 67's), and all 300 counted."""
    features = [
        _feature(k, colour="red", paint="blue") if k % 2 else _feature(k, span_m=-5) for k in range(1, 201)
    ]
    text = json.dumps({"type": "FeatureCollection", "features": features})
    r = send(api, text, "application/geo+json")
    assert r.status_code == 422, r.text[:300]
    body = r.json()
    assert body["error_count"] == 300 and len(body["errors"]) == 100
    assert [(e["feature"], e["field"]) for e in body["errors"][:3]] == [
        (1, "colour"),
        (1, "paint"),
        (2, "span_m"),
    ]
    assert (body["errors"][-1]["feature"], body["errors"][-1]["field"]) == (67, "colour")
    assert "(and 299 more errors; errors lists the first 100); nothing was stored" in body["detail"]
    assert len(r.content) < 20_000
    partial = send(api, text, "application/geo+json", partial="true")
    assert partial.status_code == 200
    assert partial.json()["created"] == 0 and partial.json()["error_count"] == 300
    assert len(partial.json()["errors"]) == 100
    assert bridges(api) == {}


def test_an_inventory_with_thousands_of_unknown_properties_answers_a_small_body(api):
    """Many unknown properties, scaled down: 2,000 features of 300 unknown properties each."""
    junk = {f"p{i:03d}": i for i in range(300)}
    features = [_feature(k, **junk) for k in range(2000)]
    r = send(api, json.dumps({"type": "FeatureCollection", "features": features}), "application/geo+json")
    assert r.status_code == 422
    assert r.json()["error_count"] == 600_000 and len(r.json()["errors"]) == 100
    assert len(r.content) < 20_000


def test_the_csv_reader_keeps_the_details_of_the_first_errors_and_counts_the_rest():
    from app.formats.bridge_files import MAX_ERRORS, parse_bridges

    bad = "NL-{k},b,ten,eleven,17125,,,,,,,"  # two reading errors a row
    records = parse_bridges("text/csv", "\n".join([HEADER, *(bad.format(k=k) for k in range(200))]))
    assert sum(r.n_errors for r in records) == 400
    assert sum(len(r.errors) for r in records) == MAX_ERRORS
    assert [len(r.errors) for r in records[49:51]] == [2, 0] and records[50].n_errors == 2


def _add_elsewhere(db_url: str, external_id: str) -> None:
    """A bridge stored and committed by another unit of work, as a concurrent import would."""
    from app.formats.inputs import BridgeIn
    from app.service.catalog import create_bridge
    from app.store.db import session_scope

    with session_scope(db_url) as session:
        create_bridge(
            session=session,
            data=BridgeIn(
                name="the other import's",
                external_id=external_id,
                span_m=10.0,
                first_frequency_hz=10.0,
                mass_per_length_kg_m=17125.0,
            ),
        )


def _after_planning(monkeypatch, then) -> None:
    """``then(attempt)`` after each of an import's looks at which external_ids exist (the moment
    another import's insert can slip in), before it stores."""
    import app.service.imports as imports

    plan, attempts = imports._plan, []

    def planned(*args, **kwargs):
        out = plan(*args, **kwargs)
        attempts.append(1)
        then(len(attempts))
        return out

    monkeypatch.setattr(imports, "_plan", planned)


def test_an_external_id_added_while_an_import_stores_is_then_updated(api, db_url, monkeypatch):
    _after_planning(monkeypatch, lambda attempt: attempt == 1 and _add_elsewhere(db_url, "NL-1"))
    r = send(api, "\n".join([HEADER, *ROWS]))
    assert r.status_code == 200, r.text
    assert (r.json()["created"], r.json()["updated"]) == (2, 1)
    got = bridges(api)
    assert sorted(got) == ["NL-1", "NL-2", "NL-3"] and got["NL-1"]["name"] == "Vecht"


def test_a_second_collision_is_a_409_naming_the_external_id_and_stores_nothing(api, db_url, monkeypatch):
    if db_url.startswith("sqlite"):
        pytest.skip("SQLite: the retry holds the writer's lock, so no other import can insert before it")
    _after_planning(monkeypatch, lambda attempt: _add_elsewhere(db_url, f"NL-{attempt}"))
    r = send(api, "\n".join([HEADER, *ROWS]))
    assert r.status_code == 409, r.text
    assert r.json()["external_id"] == "NL-2"
    assert r.json()["detail"].startswith("body: row 2: external_id 'NL-2' was added by another import")
    got = bridges(api)
    assert sorted(got) == ["NL-1", "NL-2"] and {b["name"] for b in got.values()} == {"the other import's"}


def test_two_imports_racing_with_the_same_new_external_ids_both_succeed(api, monkeypatch):
    """Both look before either stores (a barrier holds each after its first look): one creates the
    bridges, the other's insert collides and it updates them instead; no 500."""
    import threading

    barrier = threading.Barrier(2, timeout=30)
    _after_planning(monkeypatch, lambda attempt: attempt <= 2 and barrier.wait())
    text = "\n".join([HEADER, *ROWS])
    answers: list = []
    threads = [threading.Thread(target=lambda: answers.append(send(api, text))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert [a.status_code for a in answers] == [200, 200], [a.text for a in answers]
    assert sorted((a.json()["created"], a.json()["updated"]) for a in answers) == [(0, 3), (3, 0)]
    assert sorted(bridges(api)) == ["NL-1", "NL-2", "NL-3"]
