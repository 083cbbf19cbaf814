"""What the console reads (issue 16), in-process on SQLite and PostgreSQL: bridges searched by name,
a bridge's profile versions and their samples, its response sets with what is stored of them and
their jobs, and the role of the key a request carries."""

import hashlib
import json
from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy import select

from app.db import session_scope
from app.models import Job, ProfileRow, ResponseBlockRecord, utcnow
from app.precompute import claim_job
from tests.support.seeding import seed_small_set
from tests.support.servers import LIVE_ADMIN

ADMIN = {"X-API-Key": LIVE_ADMIN}
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}


def client_key(api) -> dict[str, str]:
    return {"X-API-Key": api.post("/v1/api-keys", headers=ADMIN, json={"name": "fleet"}).json()["key"]}


def test_bridges_are_searched_by_name_in_any_case_with_no_pattern_characters(api):
    for name in ("A28 over the Vecht", "N34 over the Drentse Aa", "a28 ramp", "100%_bridge", "100x bridge"):
        assert api.post("/v1/bridges", headers=ADMIN, json={**PAPER, "name": name}).status_code == 201
    key = client_key(api)

    def names(query: str, **params) -> tuple[list[str], int]:
        page = api.get("/v1/bridges", headers=key, params={"name": query, **params}).json()
        return [b["name"] for b in page["items"]], page["total"]

    assert names("a28") == (["A28 over the Vecht", "a28 ramp"], 2)
    assert names("OVER THE") == (["A28 over the Vecht", "N34 over the Drentse Aa"], 2)
    assert names("%_") == (["100%_bridge"], 1)  # the characters themselves, not LIKE's wildcards
    assert names("_") == (["100%_bridge"], 1)  # an unescaped _ would match every name
    assert names("0_b") == ([], 0)
    assert names("a28", limit=1, offset=1) == (["a28 ramp"], 2)  # the total counts every page
    assert api.get("/v1/bridges", headers=key, params={"name": ""}).status_code == 422
    assert api.get("/v1/bridges", headers=key).json()["total"] == 5


def test_profile_versions_and_their_samples(api):
    bridge = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()
    key = client_key(api)
    path = f"/v1/bridges/{bridge['id']}/profiles"
    assert api.get(path, headers=key).json() == {"items": []}
    rng = np.random.default_rng(3)
    sent = []
    for x0 in (-5.0, -12.5):
        elevation = rng.normal(0, 1e-3, 200).tolist()
        body = {"x0_m": x0, "dx_m": 0.1, "elevation_m": elevation}
        assert api.put(f"/v1/bridges/{bridge['id']}/profile", headers=ADMIN, json=body).status_code == 200
        sent.append(body)
    versions = api.get(path, headers=key).json()["items"]
    assert [v["version"] for v in versions] == [2, 1]  # newest first
    assert [v["x0_m"] for v in versions] == [-12.5, -5.0]
    assert api.get(f"{path}/1", headers=key).status_code == 403  # all samples: the owner's, admin only
    one = api.get(f"{path}/1", headers=ADMIN).json()
    # the samples as stored: float64, so the JSON numbers come back exactly
    assert one["elevation_m"] == sent[0]["elevation_m"] and one["x0_m"] == -5.0 and one["n_samples"] == 200
    with session_scope(api.app.state.settings.database_url) as session:
        row = session.scalars(select(ProfileRow).where(ProfileRow.version == 2)).one()
        assert (
            np.frombuffer(row.elevation, "<f8").tolist()
            == api.get(f"{path}/2", headers=ADMIN).json()["elevation_m"]
        )
    missing = api.get(f"{path}/3", headers=ADMIN)
    assert missing.status_code == 404 and "no profile version 3" in missing.json()["detail"]
    assert (
        api.get("/v1/bridges/br_unknown/profiles/1", headers=ADMIN).json()["detail"]
        == "bridge 'br_unknown' not found"
    )
    assert api.get("/v1/bridges/br_unknown/profiles", headers=key).status_code == 404
    for bad in ("0", "-1", "x", "99999999999", "1_0", "+1", "1.0", "%201", "01"):
        for where in (f"{path}/{bad}", f"{path}/{bad}/outline"):
            r = api.get(where, headers=ADMIN)
            assert r.status_code == 422 and "version" in str(r.json()), where
    assert api.get(path).status_code == 401


def test_response_sets_say_what_they_cover_what_is_stored_and_their_job(api, db_url):
    bridge_id = seed_small_set(db_url)  # one finished set: 80-82 km/h, 3 speeds, 3 dampings
    key = client_key(api)
    queued = api.post(
        f"/v1/bridges/{bridge_id}/precompute",
        headers=ADMIN,
        json={
            "vehicle_id": "harris2007-5axle",
            "speed_kmh": {"min": 90, "max": 95},
            "approach_m": 20,
            "n_speeds": 4,
        },
    ).json()
    with session_scope(db_url) as session:  # a worker takes it and stores its first block
        assert claim_job(session=session, worker="w", lease_s=60).id == queued["job_id"]
        done_blocks = session.scalars(select(ResponseBlockRecord)).all()
        sizes = {}
        for block in done_blocks:
            sizes[block.set_id] = sizes.get(block.set_id, 0) + len(block.data)
        session.add(
            ResponseBlockRecord(
                set_id=queued["response_set_id"],
                speed_index=0,
                data=b"x" * 1000,
                sha256=hashlib.sha256(b"x" * 1000).hexdigest(),
            )
        )
        session.get(Job, queued["job_id"]).progress = 0.25
        # an older job of the same set, failed: the listing shows the newest
        session.add(
            Job(
                request_key="older",
                set_id=queued["response_set_id"],
                state="failed",
                error="an older failure",
                created_at=utcnow() - timedelta(hours=1),
            )
        )
    items = api.get(f"/v1/bridges/{bridge_id}/response-sets", headers=key).json()["items"]
    assert [s["id"] for s in items] == [queued["response_set_id"], *sizes]  # newest first
    running, finished = items
    assert running["speed_kmh"] == [90.0, 95.0] and running["n_speeds"] == 4 and running["approach_m"] == 20.0
    assert running["damping_kns_m"] == [5.0, 45.0] and running["n_dampings"] == 7
    assert (running["complete"], running["n_blocks"], running["blocks_stored"], running["stored_bytes"]) == (
        False,
        4,
        1,
        1000,
    )
    assert running["job"] == {"job_id": queued["job_id"], "state": "running", "progress": 0.25, "error": None}
    assert finished["speed_kmh"] == [80.0, 82.0] and finished["n_speeds"] == 3 and finished["n_dampings"] == 3
    assert finished["complete"] and finished["blocks_stored"] == finished["n_blocks"] == 3
    assert finished["stored_bytes"] == sizes[finished["id"]] > 0
    assert finished["job"]["state"] == "done" and finished["completed_at"] is not None
    assert api.get("/v1/bridges/br_unknown/response-sets", headers=key).status_code == 404
    other = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()["id"]
    assert api.get(f"/v1/bridges/{other}/response-sets", headers=key).json() == {"items": []}


def test_an_outline_keeps_every_stretchs_extremes(api):
    """The outline against an independent reading of its rule: the first and last sample, and
    of each of points/2 - 1 equal stretches (the last one short) the lowest and the highest."""
    bridge = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()
    rng = np.random.default_rng(11)
    elevation = np.cumsum(rng.normal(0, 1e-4, 99_991))
    elevation[51_234] = 0.9  # a spike a plain subsample would skip
    body = {"x0_m": -60.0, "dx_m": 0.05, "elevation_m": elevation.tolist()}
    big = {"X-API-Key": LIVE_ADMIN, "Content-Type": "application/json"}
    assert (
        api.put(f"/v1/bridges/{bridge['id']}/profile", headers=big, content=json.dumps(body)).status_code
        == 200
    )
    key = client_key(api)
    out = api.get(
        f"/v1/bridges/{bridge['id']}/profiles/1/outline", headers=key, params={"points": 500}
    ).json()
    stretches, n = 500 // 2 - 1, elevation.size
    size = -(-n // stretches)
    expected = {0, n - 1}
    for start in range(0, n, size):
        part = elevation[start : start + size]
        expected |= {start + int(np.argmin(part)), start + int(np.argmax(part))}
    x = np.array(out["x_m"])
    picked = np.rint((x + 60.0) / 0.05).astype(int)
    assert sorted(expected) == picked.tolist() and len(picked) <= 500
    assert out["elevation_m"] == elevation[picked].tolist()
    assert max(out["elevation_m"]) == 0.9 and min(out["elevation_m"]) == elevation.min()
    assert (out["x0_m"], out["n_samples"]) == (-60.0, n) and out["end_m"] == pytest.approx(
        -60.0 + (n - 1) * 0.05
    )
    small = api.get(f"/v1/bridges/{bridge['id']}/profiles/1/outline", headers=key, params={"points": 10_000})
    assert len(small.json()["x_m"]) <= 10_000
    for bad in (15, 10_001, "x"):
        r = api.get(f"/v1/bridges/{bridge['id']}/profiles/1/outline", headers=key, params={"points": bad})
        assert r.status_code == 422 and "points" in str(r.json())


def test_a_short_profile_is_its_own_outline(api):
    bridge = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()
    body = {"x0_m": -3.0, "dx_m": 0.25, "elevation_m": [0.001 * k for k in range(40)]}
    api.put(f"/v1/bridges/{bridge['id']}/profile", headers=ADMIN, json=body)
    out = api.get(f"/v1/bridges/{bridge['id']}/profiles/1/outline", headers=client_key(api)).json()
    assert out["elevation_m"] == body["elevation_m"] and out["x_m"] == [-3.0 + 0.25 * k for k in range(40)]


def test_names_are_searched_in_any_case_beyond_ascii_and_control_characters_refused(api):
    for name in ("Ölbach-Brücke", "ÉCLUSE 3", "plain"):
        api.post("/v1/bridges", headers=ADMIN, json={**PAPER, "name": name})
    key = client_key(api)

    def found(q):
        return [b["name"] for b in api.get("/v1/bridges", headers=key, params={"name": q}).json()["items"]]

    assert found("ölbach") == found("ÖLBACH") == found("brücke") == ["Ölbach-Brücke"]
    assert found("écluse") == ["ÉCLUSE 3"]
    for bad in ("\x00", "a\x00b", "\n", "\x7f"):
        r = api.get("/v1/bridges", headers=key, params={"name": bad})
        assert r.status_code == 422 and "name" in str(r.json()), repr(bad)


def test_a_created_key_is_never_cached(api):
    made = api.post("/v1/api-keys", headers=ADMIN, json={"name": "fleet"})
    assert made.status_code == 201 and made.headers["cache-control"] == "no-store"


@pytest.mark.parametrize("role", ["root", "admin", "client"])
def test_me_says_the_role_of_the_key(api, role):
    if role == "root":
        headers, key_id = ADMIN, None
    else:
        made = api.post(
            "/v1/api-keys", headers=ADMIN, json={"name": role, "role": role, "ttl_s": 3600}
        ).json()
        headers, key_id = {"X-API-Key": made["key"]}, made["id"]
    me = api.get("/v1/me", headers=headers).json()
    assert me["role"] == ("client" if role == "client" else "admin") and me["key_id"] == key_id
    assert (me["expires_at"] is None) == (role == "root")
    assert api.get("/v1/me").status_code == 401
    assert api.get("/v1/me", headers={"X-API-Key": "wrong-key-0000000000000"}).status_code == 401
