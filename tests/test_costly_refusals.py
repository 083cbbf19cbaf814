"""Refusals cost little and always answer: a body with 150,000 bad samples or 70,000 unknown
fields is one error (each was over a second of the event loop's time, pydantic making an error
per item three times over: the one error is what keeps it cheap, asserted here rather than a
time, which a slower machine would break), and text the client sent that UTF-8 cannot write (a
lone surrogate) is escaped in the answer, not a 500."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from app.settings import Settings
from tests.support.seeding import seed_small_set
from tests.support.servers import LIVE_ADMIN

ADMIN = {"X-API-Key": LIVE_ADMIN}
TRUCK = "harris2007-5axle"


@pytest.fixture
def api(db_url):
    bridge_id = seed_small_set(db_url)
    with TestClient(
        create_app(Settings(database_url=db_url, admin_api_key=LIVE_ADMIN, rate_limit_per_s=0))
    ) as client:
        client.bridge_id = bridge_id
        yield client


def _post(api, body: str):
    return api.post(
        f"/v1/bridges/{api.bridge_id}/optimal-damping",
        headers={**ADMIN, "Content-Type": "application/json"},
        content=body.encode("utf-8", "surrogatepass"),
    )


@pytest.mark.parametrize("sample", ["true", '"a"', "NaN", "null"])
def test_a_profile_of_many_bad_samples_is_one_error_made_at_once(api, sample):
    samples = ",".join([sample] * 150_000)
    profile = f'{{"x0_m": -11.0, "dx_m": 0.1, "elevation_m": [0.0, {samples}]}}'
    body = f'{{"vehicle_id": "{TRUCK}", "speed_kmh": 81.0, "profile": {profile}}}'
    assert len(body) < 2**20  # within the body limit: the gate lets it through
    r = _post(api, body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(
        "body.profile.elevation_m: Value error, sample 1 must be a finite number"
    )
    assert len(r.json()["errors"]) == 1


def test_many_unknown_fields_are_one_error(api):
    fields = {f"k{i}": 1 for i in range(70_000)}
    body = json.dumps({"vehicle_id": TRUCK, "speed_kmh": 81.0, **fields})
    r = _post(api, body)
    assert r.status_code == 422, r.text
    assert "70000 unknown fields" in r.json()["detail"] and len(r.json()["errors"]) == 1
    few = _post(api, json.dumps({"vehicle_id": TRUCK, "speed_kmh": 81.0, "spede_kmh": 80.0}))
    assert few.status_code == 422 and few.json()["detail"].startswith("body.spede_kmh: Extra inputs")


@pytest.mark.parametrize(
    "body",
    [
        f'{{"vehicle_id": "{TRUCK}", "speed_kmh": 81.0, "\\udc00": 1}}',
        '{"vehicle_id": "\\ud800", "speed_kmh": 81.0}',
        f'{{"vehicle_id": "{TRUCK}", "speed_kmh": "\\ud800"}}',
    ],
)
def test_a_lone_surrogate_is_a_422_with_the_text_escaped(api, body):
    r = _post(api, body)
    assert r.status_code == 422, r.text
    assert "\\ud800" in r.text or "\\udc00" in r.text
