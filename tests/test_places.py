"""Bridges with a place: an inventory number and the deck's ends, validated; the bridges
ahead of a truck, against decks placed by an independent construction (the spherical
destination-point formula, not the code's projection)."""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient

from tests.support.servers import LIVE_ADMIN

H = {"X-API-Key": LIVE_ADMIN}
R_M = 6_371_008.8
TRUCK = (52.5, 6.09)
BEAM = {"first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}


def destination(lat: float, lon: float, bearing_deg: float, d_m: float) -> tuple[float, float]:
    """The point d_m from (lat, lon) along the initial bearing, on the sphere."""
    p1, l1, b, a = math.radians(lat), math.radians(lon), math.radians(bearing_deg), d_m / R_M
    p2 = math.asin(math.sin(p1) * math.cos(a) + math.cos(p1) * math.sin(a) * math.cos(b))
    l2 = l1 + math.atan2(math.sin(b) * math.sin(a) * math.cos(p1), math.cos(a) - math.sin(p1) * math.sin(p2))
    return math.degrees(p2), (math.degrees(l2) + 540.0) % 360.0 - 180.0


def haversine(a: tuple[float, float], b: tuple[float, float]) -> float:
    p1, p2 = math.radians(a[0]), math.radians(b[0])
    h = (
        math.sin((p2 - p1) / 2) ** 2
        + math.cos(p1) * math.cos(p2) * math.sin(math.radians(b[1] - a[1]) / 2) ** 2
    )
    return 2 * R_M * math.asin(math.sqrt(h))


def at(origin, heading_deg: float, along_m: float, across_m: float) -> tuple[float, float]:
    """along the heading, then across it (positive to the right)."""
    p = destination(*origin, heading_deg, along_m)
    return destination(*p, heading_deg + 90.0, across_m) if across_m else p


def deck(start, end, road: str = "N1") -> dict:
    return {"start_lat": start[0], "start_lon": start[1], "end_lat": end[0], "end_lon": end[1], "road": road}


def bridge(api: TestClient, name: str, start, end, **extra) -> dict:
    span = round(haversine(start, end), 1)
    r = api.post(
        "/v1/bridges",
        headers=H,
        json={"name": name, "span_m": span, **BEAM, "location": deck(start, end), **extra},
    )
    assert r.status_code == 201, r.text
    return r.json()


def ahead(api, origin=TRUCK, heading=30.0, distance=2000.0, headers=H):
    r = api.get(
        "/v1/bridges/ahead",
        headers=headers,
        params={"lat": origin[0], "lon": origin[1], "heading_deg": heading, "distance_m": distance},
    )
    assert r.status_code == 200, r.text
    return r.json()["items"]


def test_the_bridges_ahead_are_those_whose_deck_meets_the_corridor_nearest_first(api):
    h = 30.0
    made = {
        # across the line, 20 m long, centred on it
        "crossing": (at(TRUCK, h, 500, -10), at(TRUCK, h, 500, 10)),
        # beside the line, 25 m off (inside the 30 m), along the heading
        "beside": (at(TRUCK, h, 1000, 25), at(TRUCK, h, 1012, 25)),
        # 40 m off: outside
        "off": (at(TRUCK, h, 800, 40), at(TRUCK, h, 812, 40)),
        # behind the truck
        "behind": (at(TRUCK, h, -200, 0), at(TRUCK, h, -188, 0)),
        # both ends outside the corridor, the deck through it (100 m across)
        "spanning": (at(TRUCK, h, 1500, -50), at(TRUCK, h, 1500, 50)),
        # on the line, crossed from its end to its start
        "against": (at(TRUCK, h, 300, 0), at(TRUCK, h, 288, 0)),
        # past the 2000 m asked
        "far": (at(TRUCK, h, 2500, 0), at(TRUCK, h, 2512, 0)),
    }
    ids = {name: bridge(api, name, *ends)["id"] for name, ends in made.items()}
    assert (
        api.post("/v1/bridges", headers=H, json={"name": "nowhere", "span_m": 10.0, **BEAM}).status_code
        == 201
    )

    items = ahead(api, heading=h)
    names = [i["bridge"]["name"] for i in items]
    assert names == ["against", "crossing", "beside", "spanning"]
    for item in items:
        start, end = made[item["bridge"]["name"]]
        assert item["distance_m"] == pytest.approx(
            min(haversine(TRUCK, start), haversine(TRUCK, end)), abs=0.1
        )
        assert item["bridge"]["id"] == ids[item["bridge"]["name"]]
        assert item["bridge"]["location"]["road"] == "N1"
    assert [i["along_deck"] for i in items] == [False, True, True, True]
    assert "far" in [i["bridge"]["name"] for i in ahead(api, heading=h, distance=3000.0)]
    # the other way round, nothing of these is ahead but what lies behind
    assert [i["bridge"]["name"] for i in ahead(api, heading=h + 180.0)] == ["behind"]


def test_ahead_across_the_antimeridian_and_north_through_zero_heading(api):
    east = (10.0, 179.995)  # 550 m west of 180
    made = bridge(api, "date line", at(east, 90.0, 1000, 0), at(east, 90.0, 1015, 0))
    assert made["location"]["start_lon"] < -179.99  # past 180: the other sign
    assert [i["bridge"]["name"] for i in ahead(api, origin=east, heading=90.0)] == ["date line"]
    north = (60.0, 10.0)
    bridge(api, "due north", at(north, 0.0, 700, 5), at(north, 0.0, 715, 5))
    assert [i["bridge"]["name"] for i in ahead(api, origin=north, heading=359.5)] == ["due north"]
    assert [i["bridge"]["name"] for i in ahead(api, origin=north, heading=0.5)] == ["due north"]


def test_a_location_is_validated_and_set_or_replaced_by_an_admin(api):
    start, end = at(TRUCK, 0.0, 0, 0), at(TRUCK, 0.0, 10, 0)
    b = bridge(api, "placed", start, end, external_id="NL-28-0142")
    assert b["external_id"] == "NL-28-0142" and b["location"]["start_lat"] == pytest.approx(start[0])
    listed = api.get("/v1/bridges", headers=H).json()["items"]
    assert listed[0]["external_id"] == "NL-28-0142" and listed[0]["location"] == b["location"]

    def post(**change):
        body = {"name": "x", "span_m": 10.0, **BEAM, "location": deck(start, end), **change}
        return api.post("/v1/bridges", headers=H, json=body)

    bad = post(location={**deck(start, end), "start_lat": 95.0})
    assert bad.status_code == 422 and bad.json()["detail"].startswith("body.location.start_lat")
    far = post(location=deck(start, at(TRUCK, 0.0, 5000, 0)))
    assert far.status_code == 422, far.text
    assert far.json()["detail"].startswith("body.location: the deck's ends are 5000.0 m apart")
    assert post(external_id=" padded").status_code == 422
    twin = post(external_id="NL-28-0142")
    assert (
        twin.status_code == 409
        and "external_id" in twin.json()["detail"]
        and b["id"] in twin.json()["detail"]
    )
    assert api.get("/v1/bridges", headers=H).json()["total"] == 1  # nothing stored by the refusals

    moved = deck(at(TRUCK, 90.0, 1500, 0), at(TRUCK, 90.0, 1511, 0), road="A28")
    client = {"X-API-Key": api.post("/v1/api-keys", headers=H, json={"name": "fleet"}).json()["key"]}
    assert api.put(f"/v1/bridges/{b['id']}/location", headers=client, json=moved).status_code == 403
    assert api.put("/v1/bridges/br_0000000000000000/location", headers=H, json=moved).status_code == 404
    wrong = api.put(
        f"/v1/bridges/{b['id']}/location", headers=H, json={**moved, "end_lat": moved["start_lat"] + 1}
    )
    assert wrong.status_code == 422 and wrong.json()["detail"].startswith("body: the deck's ends")
    assert api.get(f"/v1/bridges/{b['id']}", headers=H).json()["location"] == b["location"]  # unchanged
    r = api.put(f"/v1/bridges/{b['id']}/location", headers=H, json=moved)
    assert r.status_code == 200, r.text
    assert api.get(f"/v1/bridges/{b['id']}", headers=H).json()["location"] == moved
    assert [i["bridge"]["id"] for i in ahead(api, heading=90.0, headers=client)] == [b["id"]]
    assert ahead(api, heading=0.0) == []  # not where it was


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"lat": 91, "lon": 6, "heading_deg": 0}, "lat"),
        ({"lat": 52, "lon": -181, "heading_deg": 0}, "lon"),
        ({"lat": 52, "lon": 6, "heading_deg": 360}, "heading_deg"),
        ({"lat": 52, "lon": 6}, "heading_deg"),
        ({"lat": 52, "lon": 6, "heading_deg": 0, "distance_m": 10001}, "distance_m"),
        ({"lat": 52, "lon": 6, "heading_deg": 0, "distance_m": 0}, "distance_m"),
        ({"lat": "nan", "lon": 6, "heading_deg": 0}, "lat"),
    ],
)
def test_bad_ahead_queries_are_422s_naming_the_parameter(api, params, field):
    r = api.get("/v1/bridges/ahead", headers=H, params=params)
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(f"query.{field}")


def test_the_bridges_ahead_are_at_most_limit_the_nearest_and_say_there_are_more(api):
    """A dense inventory's corridor returned every bridge in it for one token: now `limit` of
    them (default 50, at most 500, costing as a page), the nearest, and `more` when cut."""
    h = 30.0
    for k in range(7):
        bridge(api, f"b{k}", at(TRUCK, h, 100 + 100 * k, 0), at(TRUCK, h, 112 + 100 * k, 0))

    def ask(**params):
        return api.get(
            "/v1/bridges/ahead",
            headers=H,
            params={"lat": TRUCK[0], "lon": TRUCK[1], "heading_deg": h, "distance_m": 2000.0, **params},
        )

    everything = ask().json()
    assert [i["bridge"]["name"] for i in everything["items"]] == [f"b{k}" for k in range(7)]
    assert everything["more"] is False
    cut = ask(limit=3).json()
    assert [i["bridge"]["name"] for i in cut["items"]] == ["b0", "b1", "b2"] and cut["more"] is True
    assert ask(limit=7).json()["more"] is False
    for bad in (0, 501, "x"):
        r = ask(limit=bad)
        assert r.status_code == 422 and "limit" in r.json()["detail"], r.text
