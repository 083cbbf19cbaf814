"""What the console reads, in-process on SQLite and PostgreSQL: bridges searched by name,
a bridge's profile versions and their samples, its response sets with what is stored of them and
their jobs, and the role of the key a request carries."""

import hashlib
import json
from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy import select

from app.service.precompute import claim_job
from app.store.db import session_scope
from app.store.tables import Job, ProfileRow, ResponseBlockRecord, utcnow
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


def put_samples(api, bridge_id: str, x0_m: float, dx_m: float, elevation: np.ndarray) -> None:
    body = {"x0_m": x0_m, "dx_m": dx_m, "elevation_m": elevation.tolist()}
    big = {"X-API-Key": LIVE_ADMIN, "Content-Type": "application/json"}
    r = api.put(f"/v1/bridges/{bridge_id}/profile", headers=big, content=json.dumps(body))
    assert r.status_code == 200, r.text


def expected_outline(elevation: np.ndarray, points: int) -> list[int]:
    """The outline's rule read independently: stretches of the shortest power of two samples (8 at
    least) that make at most points/2 of them, laid from the first sample, the last one taking
    the remainder; of each, the first lowest and the first highest sample."""
    n = elevation.size
    size = next(s for s in (8 * 2**k for k in range(40)) if n // s <= points // 2)
    starts = list(range(0, n - size + 1, size))
    picked = set()
    for i, start in enumerate(starts):
        stop = n if i == len(starts) - 1 else start + size
        part = elevation[start:stop]
        picked |= {start + int(np.argmin(part)), start + int(np.argmax(part))}
    return sorted(picked)


def test_an_outline_keeps_every_stretchs_extremes(api):
    bridge = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()
    rng = np.random.default_rng(11)
    elevation = np.cumsum(rng.normal(0, 1e-4, 99_991))
    elevation[51_234] = 0.9  # a spike a plain subsample would skip
    put_samples(api, bridge["id"], -60.0, 0.05, elevation)
    key = client_key(api)
    path = f"/v1/bridges/{bridge['id']}/profiles/1/outline"
    n = elevation.size
    for points in (16, 500, 3000, 10_000):
        out = api.get(path, headers=key, params={"points": points}).json()
        picked = np.rint((np.array(out["x_m"]) + 60.0) / 0.05).astype(int)
        assert picked.tolist() == expected_outline(elevation, points) and len(picked) <= points
        assert out["elevation_m"] == elevation[picked].tolist()
        assert max(out["elevation_m"]) == 0.9 and min(out["elevation_m"]) == elevation.min()
    assert (out["x0_m"], out["n_samples"]) == (-60.0, n) and out["end_m"] == pytest.approx(
        -60.0 + (n - 1) * 0.05
    )
    for bad in (15, 10_001, "x"):
        r = api.get(path, headers=key, params={"points": bad})
        assert r.status_code == 422 and "points" in str(r.json())


@pytest.mark.parametrize("n", [2, 7, 8, 40, 1001, 20_000])
def test_a_client_key_never_reads_a_quarter_of_the_samples_through_outlines(api, n):
    """Whatever ``points`` it asks for, and however many outlines it gathers, a client key gets
    fewer than a quarter of a profile's samples (the owner's data: all of them are admin only)."""
    bridge = api.post("/v1/bridges", headers=ADMIN, json=PAPER).json()
    rng = np.random.default_rng(n)
    elevation = rng.normal(0, 1e-3, n)  # rough: every sample a different stretch's extreme
    put_samples(api, bridge["id"], -0.05 * n, 0.05, elevation)
    key = client_key(api)
    path = f"/v1/bridges/{bridge['id']}/profiles/1"
    gathered: set[int] = set()
    asked = {16, 17, 33, 100, 999, 2000, 4096, 10_000, max(16, n // 4), max(16, min(10_000, n))}
    for points in sorted(asked):
        out = api.get(f"{path}/outline", headers=key, params={"points": points}).json()
        picked = np.rint((np.array(out["x_m"]) + 0.05 * n) / 0.05).astype(int)
        assert len(picked) <= n // 4 and out["elevation_m"] == elevation[picked].tolist()
        gathered |= set(picked.tolist())
    assert len(gathered) <= n // 4
    assert api.get(path, headers=key).status_code == 403
    assert api.get(path, headers=ADMIN).json()["elevation_m"] == elevation.tolist()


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
