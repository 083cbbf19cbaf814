"""Bulk import of a bridge inventory (issue 15): CSV rows and GeoJSON features validated first,
every error with its number, nothing stored unless all pass (or the valid ones with partial=true),
re-imports updating by external_id, and a bridge with response sets keeping its physics."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from app.bridge_files import COLUMNS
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
    assert r.json() == {"created": 3, "updated": 0, "errors": []}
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
    assert again.json() == {"created": 0, "updated": 3, "errors": []}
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
    assert ok.json() == {"created": 2, "updated": 0, "errors": []}
    got = bridges(api)
    assert got["G-1"]["location"]["start_lat"] == 52.5 and got["G-1"]["location"]["start_lon"] == 6.0
    assert got["G-1"]["location"]["road"] == "A28" and got["G-2"]["location"] is None


def test_a_bridge_with_response_sets_keeps_its_physics(api, db_url):
    from app.db import session_scope
    from app.physics.responses import ResponseGrid
    from app.precompute import request_precompute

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
    import app.bridge_files as bridge_files

    monkeypatch.setattr(bridge_files, "MAX_RECORDS", 2)
    r = send(api, "\n".join([HEADER, *ROWS]))
    assert r.status_code == 422 and r.json()["detail"] == "body: more than 2 bridges; split the file"
    assert bridges(api) == {}


def test_make_run_seeds_the_example_inventory_once(db_url, tmp_path):
    """`bfd up` imports examples/inventory.csv: every row a bridge with the file's values, a
    second run matches them by external_id instead of adding 36 more; no file, nothing."""
    import csv

    from sqlalchemy import func, select

    from app.db import session_scope
    from app.local import EXAMPLE_INVENTORY, seed_inventory
    from app.models import BridgeRow, Job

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
