"""A bridge carries its road's speed band; a precompute without a speed range covers that band,
with nodes as dense as the default grid's, so the set is smaller than the default 60-120 km/h."""

from __future__ import annotations

import math

from fastapi.testclient import TestClient
from sqlalchemy import select

from app.api.main import create_app
from app.physics.responses import ResponseGrid
from app.settings import Settings
from app.store.db import session_scope
from app.store.tables import ResponseSetRecord
from tests.support.servers import LIVE_ADMIN

H = {"X-API-Key": LIVE_ADMIN}
BRIDGE = {"name": "posted 90", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}


def _grid(db_url: str, set_id_of_job: str) -> dict:
    with session_scope(db_url) as session:
        return session.scalars(
            select(ResponseSetRecord.grid).where(ResponseSetRecord.id == set_id_of_job)
        ).one()


def test_a_precompute_without_speeds_covers_the_bridges_band(db_url):
    with TestClient(create_app(Settings(database_url=db_url, admin_api_key=LIVE_ADMIN))) as api:
        banded = api.post(
            "/v1/bridges", headers=H, json={**BRIDGE, "speed_band_kmh": {"min": 60.0, "max": 90.0}}
        )
        plain = api.post("/v1/bridges", headers=H, json=BRIDGE)
        assert banded.status_code == plain.status_code == 201, banded.text
        assert banded.json()["speed_band_kmh"] == {"min": 60.0, "max": 90.0}
        assert plain.json()["speed_band_kmh"] is None
        assert api.get(f"/v1/bridges/{banded.json()['id']}", headers=H).json()["speed_band_kmh"] == {
            "min": 60.0,
            "max": 90.0,
        }
        grids = {}
        for name, bridge in (("banded", banded), ("plain", plain)):
            job = api.post(
                f"/v1/bridges/{bridge.json()['id']}/precompute",
                headers=H,
                json={"vehicle_id": "harris2007-5axle"},
            )
            assert job.status_code == 202, job.text
            grids[name] = _grid(db_url, job.json()["response_set_id"])
        explicit = api.post(
            f"/v1/bridges/{banded.json()['id']}/precompute",
            headers=H,
            json={"vehicle_id": "harris2007-5axle", "speed_kmh": {"min": 70.0, "max": 80.0}},
        )
        grids["explicit"] = _grid(db_url, explicit.json()["response_set_id"])
    default = ResponseGrid()
    assert (grids["plain"]["speed_min_kmh"], grids["plain"]["speed_max_kmh"]) == (60.0, 120.0)
    assert grids["plain"]["n_speeds"] == default.n_speeds
    assert (grids["banded"]["speed_min_kmh"], grids["banded"]["speed_max_kmh"]) == (60.0, 90.0)
    assert (grids["explicit"]["speed_min_kmh"], grids["explicit"]["speed_max_kmh"]) == (70.0, 80.0)
    # as dense as the default grid: its node ratio, at least, over the band
    ratio = (default.speed_max_kmh / default.speed_min_kmh) ** (1 / (default.n_speeds - 1))
    n = grids["banded"]["n_speeds"]
    assert (90.0 / 60.0) ** (1 / (n - 1)) <= ratio < (90.0 / 60.0) ** (1 / (n - 2))
    assert n == math.ceil(math.log(1.5) / math.log(ratio) - 1e-9) + 1 == 37


def test_a_bad_band_is_a_422_naming_it(db_url):
    with TestClient(create_app(Settings(database_url=db_url, admin_api_key=LIVE_ADMIN))) as api:
        for band in ({"min": 90.0, "max": 60.0}, {"min": 5.0, "max": 60.0}, {"min": 60.0}, [60, 90]):
            r = api.post("/v1/bridges", headers=H, json={**BRIDGE, "speed_band_kmh": band})
            assert r.status_code == 422 and r.json()["detail"].startswith("body.speed_band_kmh"), (
                band,
                r.text,
            )
