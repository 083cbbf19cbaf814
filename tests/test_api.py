"""The HTTP API in-process (FastAPI's TestClient) on SQLite and PostgreSQL: the contract's endpoints,
keys, errors, uploads, and a precompute run by the worker end to end."""

import functools

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.dae import dae_curve, stencil_nodes
from app.physics.presets import build_vehicle
from app.physics.profile import RoadProfile
from app.physics.synthesis import synthesize_profile
from app.settings import Settings
from app.store.db import session_for
from app.store.sets import load_response_set
from workers.runner import run

ADMIN = "admin-key-for-tests-0123456789"
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}
SMALL_GRID = {
    "vehicle_id": "harris2007-5axle",
    "speed_kmh": {"min": 80, "max": 82},
    "approach_m": 10,
    "n_speeds": 3,
}


def _profile_json(seed=1, x0=-12.0, length=23.0):
    p = synthesize_profile(length, roughness="C", seed=seed, x0_m=x0)
    return {"x0_m": p.x0_m, "dx_m": p.dx_m, "elevation_m": p.elevation_m.tolist()}


# ---- the optimum against full simulations, independently of the service -----------------------

ASK_KMH = 81.3  # on _profile_json(), the DAF's minimum over 5-45 kNs/m is inside the range (8.82)
DEFAULT_VERIFY_KNS_M = [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0]
# The reported optimum against the sweep's minimum: measured 5.7e-7 (Brent's 8.820 kNs/m beside the
# sweep's 8.82, both at the kink where the DAF, a maximum over time, has its minimum); the bound sits
# just above.  A verify that kept the sweep's best point (10 kNs/m) would be 1.0e-2 off.
VERIFY_OPTIMUM_DAF_TOL = 2e-6
# c_hat minimises the DAE, which here (between the set's speed nodes) is within 8.7e-4 of the DAF,
# so its regret is at most 1.7e-3 in principle; measured 8.5e-6 (c_hat 8.825 kNs/m): the bound sits
# just above.
C_HAT_REGRET = 2e-5


def _daf_on_the_sets_grid(damping_kns_m):
    """Full-simulation DAF at 81.3 km/h on _profile_json(), built by hand as SMALL_GRID's set
    defines the crossing it stands for: the truck starts at the set's 10 m approach on the profile
    interpolated at 0.1 m knots up to the deck's end (flat after), 5 steps per knot (1 ms at the
    set's slowest speed, 80 km/h, rounded to whole steps per knot)."""
    p = _profile_json()
    x = p["x0_m"] + p["dx_m"] * np.arange(len(p["elevation_m"]))
    knots = -10.0 + 0.1 * np.arange(201)
    road = ProfileRoad.from_arrays(-10.0, 0.1, np.interp(knots, x, p["elevation_m"]))
    crossing = Crossing(ASK_KMH, start_x_m=-10.0, dt_max_s=0.1 / (5 * ASK_KMH / 3.6))
    dampings = np.asarray(damping_kns_m, dtype=float) * 1e3
    return simulate_crossing(
        build_vehicle("harris2007-5axle"), Bridge(), crossing, road, dampings, detail=False
    )


@functools.cache
def _dense_sweep():
    """Every damping simulated and its DAF: 5-45 kNs/m every 2.5, then 11 points 0.5, 0.1 and
    0.02 kNs/m apart around the best so far (50 simulations in four batched runs, ~5 s)."""
    cs = np.linspace(5.0, 45.0, 17)
    dafs = _daf_on_the_sets_grid(cs).daf[:, 0]
    found = dict(zip(cs.tolist(), dafs.tolist(), strict=True))
    for step in (0.5, 0.1, 0.02):
        best = min(found, key=found.get)
        cs = np.unique(np.clip(best + step * np.arange(-5, 6), 5.0, 45.0))
        found |= dict(zip(cs.tolist(), _daf_on_the_sets_grid(cs).daf[:, 0].tolist(), strict=True))
    return found


@pytest.fixture
def api(db_url):
    settings = Settings(database_url=db_url, admin_api_key=ADMIN, worker_poll_s=0.05)
    with TestClient(create_app(settings)) as client:
        client.settings = settings
        yield client


def admin():
    return {"X-API-Key": ADMIN}


def client_key(api):
    return {"X-API-Key": api.post("/v1/api-keys", headers=admin(), json={"name": "fleet"}).json()["key"]}


def test_health_needs_no_key_and_everything_else_does(api):
    assert api.get("/healthz").json() == {"status": "ok", "database": "ok"}
    assert api.get("/v1/bridges").status_code == 401
    assert api.get("/v1/bridges", headers={"X-API-Key": "wrong"}).status_code == 401
    key = client_key(api)
    assert api.get("/v1/bridges", headers=key).status_code == 200
    for method, path in (("post", "/v1/bridges"), ("post", "/v1/vehicles"), ("post", "/v1/api-keys")):
        assert getattr(api, method)(path, headers=key, json={}).status_code == 403


def test_bridges_are_created_listed_and_paginated(api):
    ids = [
        api.post("/v1/bridges", headers=admin(), json={**PAPER, "name": f"b{k}"}).json()["id"]
        for k in range(3)
    ]
    key = client_key(api)
    page = api.get("/v1/bridges?limit=2&offset=1", headers=key).json()
    assert page["total"] == 3 and page["limit"] == 2 and [b["id"] for b in page["items"]] == ids[1:]
    one = api.get(f"/v1/bridges/{ids[0]}", headers=key).json()
    assert one["name"] == "b0"
    assert one["created_at"].endswith(("Z", "+00:00"))  # UTC on SQLite as on PostgreSQL
    assert api.get("/v1/bridges/nope", headers=key).status_code == 404
    bad = api.post("/v1/bridges", headers=admin(), json={**PAPER, "span_m": -1})
    assert bad.status_code == 422 and bad.json()["detail"].startswith("body.span_m:")


def test_profile_versions_by_json_csv_and_erd(api):
    bridge_id = api.post("/v1/bridges", headers=admin(), json=PAPER).json()["id"]
    put = f"/v1/bridges/{bridge_id}/profile"
    r1 = api.put(put, headers=admin(), json=_profile_json())
    csv = "x_m,elevation_m\n" + "".join(f"{-12 + 0.25 * k:.2f},{0.001 * (k % 3):.4f}\n" for k in range(93))
    r2 = api.put(put, headers={**admin(), "content-type": "text/csv"}, content=csv)
    assert (r1.status_code, r2.status_code) == (200, 200)
    assert (r1.json()["version"], r2.json()["version"], r2.json()["source"]) == (1, 2, "csv")
    shown = api.get(f"/v1/bridges/{bridge_id}", headers=admin()).json()["profile"]
    assert shown["version"] == 2 and shown["dx_m"] == 0.25
    broken = api.put(put, headers={**admin(), "content-type": "text/csv"}, content="x,e\n1,0\n0.5,0\n")
    assert broken.status_code == 422 and "increasing" in broken.json()["detail"]
    assert api.put(put, headers={**admin(), "content-type": "image/png"}, content=b"x").status_code == 415
    erd = api.put(put, headers={**admin(), "content-type": "application/x-erd"}, content="not an erd")
    assert erd.status_code == 422


def test_optimal_damping_409_then_precompute_then_answer(api, dask_client):
    bridge_id = api.post("/v1/bridges", headers=admin(), json={**PAPER, "profile": _profile_json()}).json()[
        "id"
    ]
    key = client_key(api)
    ask = {"vehicle_id": "harris2007-5axle", "speed_kmh": ASK_KMH}
    missing = api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json=ask)
    assert missing.status_code == 409
    assert missing.json()["precompute"]["path"] == f"/v1/bridges/{bridge_id}/precompute"
    job = api.post(f"/v1/bridges/{bridge_id}/precompute", headers=admin(), json=SMALL_GRID)
    assert job.status_code == 202 and job.json()["state"] == "queued"
    again = api.post(f"/v1/bridges/{bridge_id}/precompute", headers=admin(), json=SMALL_GRID)
    assert again.json()["job_id"] == job.json()["job_id"]
    assert api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json=ask).status_code == 409
    run(api.settings, client=dask_client, until_idle=True)
    state = api.get(f"/v1/jobs/{job.json()['job_id']}", headers=key).json()
    assert (state["state"], state["progress"]) == ("done", 1.0)

    answer = api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json=ask)
    assert answer.status_code == 200, answer.json()
    body = answer.json()
    # the same as the engine directly on the stored set and the stored profile
    # decoded whole from the database, apart from the block store the API reads
    with session_for(api.settings) as session:
        rs = load_response_set(session=session, set_id=body["response_set_id"])
    p = _profile_json()
    expected = dae_curve(rs, RoadProfile(p["x0_m"], p["dx_m"], np.asarray(p["elevation_m"])), ASK_KMH)
    assert body["damping_kns_m"] == pytest.approx(expected.optimal_damping_kns_m, abs=1e-9)
    assert body["dae"] == pytest.approx(expected.dae_optimal, abs=1e-9)
    assert body["passive_damping_kns_m"] == 10.0 and body["profile_version"] == 1
    assert len(body["curve"]["dae"]) == len(body["curve"]["damping_kns_m"])
    # the worker made the stored profile's histories when the set finished: the query read its
    # speed stencil's (81.3 km/h lies between nodes: 4 of them, or all of a set with fewer) and
    # no block, and the second request below reads nothing
    store, kept = api.app.state.caches.blocks, api.app.state.caches.histories
    assert kept.counts.db_rows == len(stencil_nodes(rs, ASK_KMH)) == min(4, rs.grid.n_speeds)
    assert store.counts.db_blocks == 0
    api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json=ask)
    assert kept.counts.db_rows == min(4, rs.grid.n_speeds) and store.counts.headers == 1

    # verify: full simulation beside the DAE, the optimum refined between the sweep's points; all
    # of it against the full simulations of an independent dense sweep
    v = api.post(f"/v1/bridges/{bridge_id}/verify", headers=key, json=ask).json()
    dampings = [r["damping_kns_m"] for r in v["results"]]
    assert dampings == DEFAULT_VERIFY_KNS_M
    sweep = _dense_sweep()
    direct = [sweep[c] for c in DEFAULT_VERIFY_KNS_M]
    np.testing.assert_allclose([r["daf"] for r in v["results"]], direct, rtol=0, atol=1e-12)
    assert all(abs(r["dae"] - r["daf"]) < 3e-3 for r in v["results"])
    c_best = min(sweep, key=sweep.get)
    assert 5.5 < c_best < 44.5  # the case is an interior optimum
    at = _daf_on_the_sets_grid([v["optimum"]["damping_kns_m"], body["damping_kns_m"]]).daf[:, 0]
    assert v["optimum"]["daf"] == pytest.approx(at[0], rel=0, abs=1e-12)
    assert abs(at[0] - sweep[c_best]) <= VERIFY_OPTIMUM_DAF_TOL
    # the API's c_hat, found from the set in milliseconds: inside the range, and nearly as good
    assert body["at_bound"] is None and 5.0 < body["damping_kns_m"] < 45.0
    assert at[1] - sweep[c_best] <= C_HAT_REGRET

    # out of the set's range: 409 naming the range to precompute; bad speed: 422
    far = api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json={**ask, "speed_kmh": 100})
    assert far.status_code == 409
    zero = api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json={**ask, "speed_kmh": 0})
    assert zero.status_code == 422 and zero.json()["detail"].startswith("body.speed_kmh:")
    short = api.post(
        f"/v1/bridges/{bridge_id}/optimal-damping",
        headers=key,
        json={**ask, "profile": _profile_json(x0=-5.0, length=16.0)},
    )
    assert short.status_code == 422 and "approach" in short.json()["detail"]


def test_unknown_vehicle_and_no_profile(api):
    bridge_id = api.post("/v1/bridges", headers=admin(), json=PAPER).json()["id"]
    key = client_key(api)
    r = api.post(
        f"/v1/bridges/{bridge_id}/optimal-damping", headers=key, json={"vehicle_id": "bus", "speed_kmh": 80}
    )
    assert r.status_code == 404 and "vehicle 'bus'" in r.json()["detail"]
    r = api.post(
        f"/v1/bridges/{bridge_id}/optimal-damping",
        headers=key,
        json={"vehicle_id": "harris2007-5axle", "speed_kmh": 80},
    )
    assert r.status_code == 422 and r.json()["detail"].startswith("profile:")


def test_custom_vehicles(api):
    made = api.post(
        "/v1/vehicles",
        headers=admin(),
        json={"name": "light", "preset": "sprung-mass", "parameters": {"mass_kg": 3e3}},
    )
    assert made.status_code == 201
    listed = api.get("/v1/vehicles?limit=100", headers=admin()).json()
    ids = [v["id"] for v in listed["items"]]
    assert "harris2007-5axle" in ids and made.json()["id"] in ids
    bad = api.post(
        "/v1/vehicles", headers=admin(), json={"name": "x", "preset": "sprung-mass", "parameters": {"n": 1}}
    )
    assert bad.status_code == 422 and "not a parameter" in bad.json()["detail"]


def test_openapi_document_has_examples_and_the_contract_paths(api):
    doc = api.get("/openapi.json").json()
    for path in (
        "/v1/bridges",
        "/v1/bridges/{bridge_id}",
        "/v1/vehicles",
        "/v1/bridges/{bridge_id}/profile",
        "/v1/bridges/{bridge_id}/precompute",
        "/v1/jobs/{job_id}",
        "/v1/bridges/{bridge_id}/optimal-damping",
        "/v1/bridges/{bridge_id}/verify",
        "/v1/api-keys",
        "/healthz",
    ):
        assert path in doc["paths"], path
    assert doc["components"]["schemas"]["PrecomputeIn"].get("examples")
    upload = doc["paths"]["/v1/bridges/{bridge_id}/profile"]["put"]
    # raw text/csv and ERD are described, not declared: generated clients cannot send them
    assert "multipart/form-data" in upload["requestBody"]["content"] and "text/csv" in upload["description"]
