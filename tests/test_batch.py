"""A truck's upcoming bridges in one call: POST /v1/optimal-damping answers each item as
the single call would (its result, or its status and error body), in order; a bad item is that
item's error, a malformed request the request's."""

from __future__ import annotations

import pytest

from tests.support.seeding import seeded_profile_body
from tests.test_blockstore import NODES, TRUCK, H, _app

SPEED = 81.3


def single(api, bridge_id: str, speed_kmh: float, **extra):
    return api.post(
        f"/v1/bridges/{bridge_id}/optimal-damping",
        headers=H,
        json={"vehicle_id": TRUCK, "speed_kmh": speed_kmh, **extra},
    )


def batch(api, items, headers=H, vehicle_id=TRUCK):
    return api.post("/v1/optimal-damping", headers=headers, json={"vehicle_id": vehicle_id, "items": items})


@pytest.fixture
def seeded(db_url):
    from tests.support.seeding import seed_small_set

    return seed_small_set(db_url)


def test_each_item_is_answered_as_its_single_call_in_order(db_url, tmp_path, seeded):
    with _app(db_url, tmp_path / "host") as api:
        bare = api.post(
            "/v1/bridges",
            headers=H,
            json={
                "name": "no set",
                "span_m": 12.0,
                "first_frequency_hz": 9.0,
                "mass_per_length_kg_m": 15000.0,
                "profile": seeded_profile_body(),
            },
        ).json()["id"]
        asked = [
            (seeded, SPEED, {}),
            (seeded, 81.0, {"speed_uncertainty_kmh": 0.5}),
            ("br_0000000000000000", SPEED, {}),  # unknown: 404
            (bare, SPEED, {}),  # no set: 409 with the precompute to request
            (seeded, 95.0, {}),  # outside the set's speeds: as the single call says
            (seeded, NODES[0], {}),
        ]
        items = [{"bridge_id": b, "speed_kmh": v, **extra} for b, v, extra in asked]
        r = batch(api, items)
        assert r.status_code == 200, r.text
        got = r.json()["items"]
        assert [g["bridge_id"] for g in got] == [b for b, _, _ in asked]
        for g, (b, v, extra) in zip(got, asked, strict=True):
            one = single(api, b, v, **extra)
            assert g["status"] == one.status_code
            if one.status_code == 200:
                assert g["result"] == one.json() and g["error"] is None
            else:
                assert g["result"] is None
                assert {k: v for k, v in g["error"].items() if v is not None} == one.json()
        assert [g["status"] for g in got] == [200, 200, 404, 409, got[4]["status"], 200]
        assert got[4]["status"] in (409, 422)
        assert got[3]["error"]["precompute"]["path"].endswith(f"/v1/bridges/{bare}/precompute")


def test_an_items_bad_values_are_its_own_422_and_the_others_answer(db_url, tmp_path, seeded):
    with _app(db_url, tmp_path / "host") as api:
        r = batch(
            api,
            [
                {"bridge_id": seeded, "speed_kmh": 500.0},
                {"bridge_id": "../etc/passwd", "speed_kmh": SPEED},
                {"bridge_id": seeded, "speed_kmh": SPEED, "speed_uncertainty_kmh": -1.0},
                {"bridge_id": seeded, "speed_kmh": SPEED},
            ],
        )
        assert r.status_code == 200, r.text
        got = r.json()["items"]
        assert [g["status"] for g in got] == [422, 422, 422, 200]
        assert got[0]["error"]["detail"].startswith("items.0.speed_kmh:")
        assert got[1]["error"]["detail"].startswith("items.1.bridge_id:")
        assert got[2]["error"]["detail"].startswith("items.2.speed_uncertainty_kmh:")


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"vehicle_id": TRUCK, "items": []}, "body.items"),
        ({"vehicle_id": TRUCK, "items": [{"bridge_id": "br_x", "speed_kmh": 80.0}] * 51}, "body.items"),
        (
            {"vehicle_id": TRUCK, "items": [{"bridge_id": "br_x", "speed_kmh": "fast"}]},
            "body.items.0.speed_kmh",
        ),
        (
            {"vehicle_id": TRUCK, "items": [{"bridge_id": "br_x", "speed_kmh": 80.0, "profile": {}}]},
            "body.items.0.profile",
        ),
        ({"items": [{"bridge_id": "br_x", "speed_kmh": 80.0}]}, "body.vehicle_id"),
    ],
)
def test_a_malformed_batch_is_a_422_naming_the_field(db_url, tmp_path, body, field):
    with _app(db_url, tmp_path / "host") as api:
        r = api.post("/v1/optimal-damping", headers=H, json=body)
        assert r.status_code == 422, r.text
        assert r.json()["detail"].startswith(field)


def test_a_batch_counts_one_request_per_item_against_the_key(db_url, tmp_path, seeded):
    from fastapi.testclient import TestClient

    from app.api.main import create_app
    from app.settings import Settings
    from tests.support.servers import LIVE_ADMIN

    limited = Settings(
        database_url=db_url,
        admin_api_key=LIVE_ADMIN,
        cache_dir=str(tmp_path / "host"),
        rate_limit_per_s=0.01,
        rate_limit_burst=12,
        rate_limit_hold_s=0,
    )
    with TestClient(create_app(limited)) as api:
        client = {"X-API-Key": api.post("/v1/api-keys", headers=H, json={"name": "fleet"}).json()["key"]}
        item = {"bridge_id": seeded, "speed_kmh": SPEED}
        ok = batch(api, [item] * 5, headers=client)
        assert ok.status_code == 200 and [g["status"] for g in ok.json()["items"]] == [200] * 5
        refused = batch(api, [item] * 8, headers=client)  # 5 + 8 > 12
        assert refused.status_code == 429 and "batch of 8" in refused.json()["detail"]
        assert batch(api, [item] * 6, headers=client).status_code == 200  # what is left: 12 - 5 - 1


def test_a_batch_costing_more_than_the_burst_passes_on_a_full_budget(db_url, tmp_path, seeded):
    """50 robust items count 500 tokens, more than the default burst of 400: the whole cost is
    taken in one take capped at the burst, so a key whose bucket is full is answered, where a
    second take on top of the gate's could never fit (429 with Retry-After: 1, for ever)."""
    from fastapi.testclient import TestClient

    from app.api.main import create_app
    from app.settings import Settings
    from tests.support.servers import LIVE_ADMIN

    defaults = Settings(database_url=db_url, admin_api_key=LIVE_ADMIN, cache_dir=str(tmp_path / "host"))
    assert (defaults.rate_limit_per_s, defaults.rate_limit_burst) == (200, 400)
    app = create_app(defaults)
    app.state.rate.clock = lambda: 1000.0  # no refill: the answer is the full bucket's
    with TestClient(app) as api:
        client = {"X-API-Key": api.post("/v1/api-keys", headers=H, json={"name": "fleet"}).json()["key"]}
        robust = {"bridge_id": seeded, "speed_kmh": SPEED, "speed_uncertainty_kmh": 0.5}
        r = batch(api, [robust] * 50, headers=client)
        assert r.status_code == 200, r.text
        assert [g["status"] for g in r.json()["items"]] == [200] * 50
        # it took the whole bucket, no more: the next request waits for tokens
        assert batch(api, [{"bridge_id": seeded, "speed_kmh": SPEED}], headers=client).status_code == 429
