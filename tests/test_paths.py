"""Paths no test ran before: every 409 body sent as is and then a 200; corrupted blocks
seen by a second API process that has the set cached and by a worker resuming a job (the stored
SHA-256 is read); verify with no covering set; cache eviction under BFD_CACHE_BYTES; the accepted
values of passive_damping_kns_m; every profile limit through every format.

A sprung mass on a 5 m, one-mode bridge keeps blocks cheap (~0.05 s), so the default 61-node
precompute that a 409 asks for runs in seconds."""

import shutil

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update

from app.api.main import create_app
from app.formats.inputs import BridgeIn
from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle
from app.physics.resample import prepare_profile
from app.physics.responses import ResponseGrid
from app.physics.synthesis import synthesize_profile
from app.service.catalog import add_profile, create_bridge
from app.service.precompute import request_precompute
from app.settings import Settings
from app.store.db import session_scope
from app.store.tables import Job, ResponseBlockRecord, ResponseSetRecord
from workers.runner import run

ADMIN = "admin-key-for-path-tests-0123456"
VEHICLE = "sprung-mass"
SHORT = dict(span_m=5.0, first_frequency_hz=15.0, mass_per_length_kg_m=8000.0, n_modes=1)
SMALL = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, approach_m=10.0)
ASK = {"vehicle_id": VEHICLE, "speed_kmh": 81.0}


def _stored_road() -> dict:
    return synthesize_profile(80.0, roughness="C", seed=11, x0_m=-70.0)


# the stored profile sent in the body: the query reads the set's blocks, not the stored
# profile's histories (app.store.histories)
_p = _stored_road()
SENT_ASK = {**ASK, "profile": {"x0_m": _p.x0_m, "dx_m": _p.dx_m, "elevation_m": _p.elevation_m.tolist()}}


def _seed(db_url, grid=SMALL) -> str:
    with session_scope(db_url) as session:
        bridge = create_bridge(session=session, data=BridgeIn(name="short", **SHORT))
        add_profile(
            session=session,
            bridge_id=bridge.id,
            profile=_stored_road(),
            source="json",
        )
        if grid is not None:
            request_precompute(session=session, bridge_id=bridge.id, vehicle_id=VEHICLE, grid=grid)
        return bridge.id


def _work(db_url, dask_client) -> None:
    run(Settings(database_url=db_url, worker_poll_s=0.05), client=dask_client, until_idle=True)


def _api(db_url, **settings) -> TestClient:
    return TestClient(create_app(Settings(database_url=db_url, admin_api_key=ADMIN, **settings)))


H = {"X-API-Key": ADMIN}


def test_every_409_body_can_be_sent_as_is_and_then_the_query_is_answered(db_url, dask_client):
    bridge_id = _seed(db_url)
    _work(db_url, dask_client)
    path = f"/v1/bridges/{bridge_id}/optimal-damping"
    asks = [
        {**ASK, "speed_kmh": 95.0},  # no set covers the speed
        {**ASK, "speed_uncertainty_kmh": 1.5},  # the set covers 81 but not the band 79.5-82.5
    ]
    with _api(db_url) as api:
        assert api.post(path, headers=H, json=ASK).status_code == 200
        jobs = []
        for ask in asks:
            r = api.post(path, headers=H, json=ask)
            assert r.status_code == 409, r.text
            todo = r.json()["precompute"]
            sent = api.request(todo["method"], todo["path"], headers=H, json=todo["body"])
            assert sent.status_code == 202, sent.text
            jobs.append(sent.json()["job_id"])
        assert jobs[0] == jobs[1]  # both ask for the same set: one job
        _work(db_url, dask_client)
        assert api.get(f"/v1/jobs/{jobs[0]}", headers=H).json()["state"] == "done"
        for ask in asks:
            r = api.post(path, headers=H, json=ask)
            assert r.status_code == 200, r.text
        band = r.json()["speed_band_kmh"]
        assert band == pytest.approx([79.5, 82.5])
        # a band no set could ever cover is a 422 naming the field, not a 409 that loops
        r = api.post(path, headers=H, json={**ASK, "speed_kmh": 15.0, "speed_uncertainty_kmh": 10.0})
        assert r.status_code == 422 and r.json()["detail"].startswith("speed_uncertainty_kmh:")


def _corrupt_one_block(db_url, speed_index: int = 1) -> int:
    """Flip a bit of a stored block: node 1 by default, the one block a query at 81 km/h reads."""
    with session_scope(db_url) as session:
        block = session.scalars(
            select(ResponseBlockRecord).where(ResponseBlockRecord.speed_index == speed_index)
        ).one()
        data = bytearray(block.data)
        data[len(data) // 2] ^= 0x01  # one bit, in the middle of the moments
        session.execute(
            update(ResponseBlockRecord).where(ResponseBlockRecord.id == block.id).values(data=bytes(data))
        )
        return block.speed_index


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def test_a_corrupted_block_seen_by_a_second_host_with_the_block_cached(db_url, dask_client, tmp_path):
    bridge_id = _seed(db_url)
    _work(db_url, dask_client)
    path = f"/v1/bridges/{bridge_id}/optimal-damping"
    # two processes on two hosts: each has its own cache directory
    with (
        _api(db_url, cache_dir=str(tmp_path / "a")) as first,
        _api(db_url, cache_dir=str(tmp_path / "b")) as second,
    ):
        clock = Clock()
        second.app.state.caches.lookups.clock = clock
        before = second.post(path, headers=H, json=SENT_ASK).json()  # its block cached on host b
        assert first.post(path, headers=H, json=SENT_ASK).json() == before
        _corrupt_one_block(db_url)
        # host a loses its cache (a new machine, a cleared disk): it must read the block again
        first.app.state.caches.blocks.forget()
        shutil.rmtree(tmp_path / "a")
        r = first.post(path, headers=H, json=SENT_ASK)
        assert r.status_code == 503 and "SHA-256" in r.json()["detail"] and "withdrawn" in r.json()["detail"]
        assert "speed node 1" in r.json()["detail"] and before["response_set_id"] in r.json()["detail"]
        # the second host still holds the good copy it checked: it may answer from it for
        # the lookup's lifetime, with the same numbers, and after it sends the client to precompute
        assert second.post(path, headers=H, json=SENT_ASK).json() == before
        clock.now += 10.0
        gone = second.post(path, headers=H, json=SENT_ASK)
        assert gone.status_code == 409, gone.text
        todo = gone.json()["precompute"]
        assert second.post(todo["path"], headers=H, json=todo["body"]).status_code == 202
        _work(db_url, dask_client)
        clock.now += 10.0
        fresh = first.post(path, headers=H, json=SENT_ASK).json()
        assert fresh["response_set_id"] not in (None, before["response_set_id"])
        # both processes now answer from the new set (its approach is the default 50 m, not the
        # old set's 10 m, so its numbers are its own), and alike
        assert second.post(path, headers=H, json=SENT_ASK).json() == fresh


def test_a_worker_resuming_a_job_computes_a_damaged_stored_block_again(db_url, dask_client):
    bridge_id = _seed(db_url)
    _work(db_url, dask_client)
    with session_scope(db_url) as session:
        good = {b.speed_index: b.data for b in session.scalars(select(ResponseBlockRecord))}
    damaged = _corrupt_one_block(db_url)
    # the job is resumed (as after a crash): it must not trust the damaged block
    with session_scope(db_url) as session:
        session.execute(update(ResponseSetRecord).values(complete=False))
        session.execute(update(Job).values(state="queued", worker=None))
    _work(db_url, dask_client)
    with session_scope(db_url) as session:
        after = {b.speed_index: b.data for b in session.scalars(select(ResponseBlockRecord))}
        assert session.scalars(select(Job.state)).all() == ["done"]
    assert after == good  # the damaged block computed again, byte for byte; the others kept
    assert damaged in after
    with _api(db_url) as api:
        assert api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=H, json=ASK).status_code == 200


def test_verify_with_no_covering_set_simulates_from_the_profiles_start(db_url):
    bridge_id = _seed(db_url, grid=None)
    profile = synthesize_profile(40.0, roughness="B", seed=3, x0_m=-20.0)
    body = {
        **ASK,
        "profile": {"x0_m": profile.x0_m, "dx_m": profile.dx_m, "elevation_m": profile.elevation_m.tolist()},
        "damping_kns_m": [1.0, 3.0, 9.0],
    }
    with _api(db_url) as api:
        r = api.post(f"/v1/bridges/{bridge_id}/verify", headers=H, json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["response_set_id"] is None and [x["dae"] for x in out["results"]] == [None] * 3
    # independently: the same crossing simulated here, started at the profile's first point
    knots = prepare_profile(profile, filter_base_m=None)
    road = ProfileRoad.from_arrays(knots.x0_m, knots.dx_m, knots.elevation_m)
    direct = simulate_crossing(
        build_vehicle(VEHICLE),
        Bridge(**SHORT, damping_ratio=0.015),
        Crossing(81.0, start_x_m=-20.0),
        road,
        np.array([1.0, 3.0, 9.0]) * 1e3,
    )
    np.testing.assert_allclose([x["daf"] for x in out["results"]], direct.daf[:, 0], rtol=1e-12)
    assert out["m0_nm"] == pytest.approx(direct.m0_nm, rel=1e-12)
    assert min(x["daf"] for x in out["results"]) >= out["optimum"]["daf"]


def test_the_cache_holds_at_most_its_budget_and_evicts_the_least_recently_used(db_url, dask_client, tmp_path):
    bridge_id = _seed(db_url)
    path = f"/v1/bridges/{bridge_id}/optimal-damping"
    _work(db_url, dask_client)
    # the nodes are uniform in log(speed): 80, 80.9975, 82 km/h; a query at a node reads its block
    # alone (81 km/h would read all three)
    low, middle, high = (float(v) for v in SMALL.speed_nodes_kmh())
    with _api(db_url, cache_dir=str(tmp_path / "probe")) as probe:
        probe.post(path, headers=H, json={**SENT_ASK, "speed_kmh": low})
        one_block = probe.app.state.caches.blocks.directory_bytes()
        assert probe.app.state.caches.blocks.counts.db_blocks == 1
    assert one_block > 0
    # room for two block files, not three
    with _api(db_url, cache_bytes=int(2.5 * one_block), cache_dir=str(tmp_path / "host")) as api:
        store = api.app.state.caches.blocks
        answers = {}
        for speed in (middle, low, high, middle, low, low):
            r = api.post(path, headers=H, json={**SENT_ASK, "speed_kmh": speed})
            assert r.status_code == 200
            answers.setdefault(speed, r.json())
            assert r.json() == answers[speed]  # a block read again answers the same
            assert store.directory_bytes() <= store.max_bytes
            assert store.mapped_bytes <= store.max_bytes
        # database reads: middle, low, high (evicts middle), middle (evicts low), low (evicts
        # high), then low is mapped
        assert (store.counts.db_blocks, store.counts.files_evicted) == (5, 3)


def test_passive_damping_is_any_damping_of_the_set(db_url, dask_client):
    bridge_id = _seed(db_url)
    _work(db_url, dask_client)
    base = f"/v1/bridges/{bridge_id}"
    with _api(db_url) as api:
        default = api.post(f"{base}/optimal-damping", headers=H, json=ASK).json()
        assert default["passive_damping_kns_m"] == 10.0
        for c in (5.0, 17.5, 45.0):  # the set's ends and a point between nodes
            r = api.post(f"{base}/optimal-damping", headers=H, json={**ASK, "passive_damping_kns_m": c})
            assert r.status_code == 200 and r.json()["passive_damping_kns_m"] == c
            # the same DAE as verify's (evaluated there at the damping itself, not on the curve)
            v = api.post(f"{base}/verify", headers=H, json={**ASK, "damping_kns_m": [c]}).json()
            assert r.json()["dae_passive"] == pytest.approx(v["results"][0]["dae"], rel=1e-9)
            assert r.json()["damping_kns_m"] == default["damping_kns_m"]  # the optimum does not move
        for c, field in ((50.0, "passive_damping_kns_m: passive_damping"), (0.4, "passive_damping_kns_m")):
            r = api.post(f"{base}/optimal-damping", headers=H, json={**ASK, "passive_damping_kns_m": c})
            assert r.status_code == 422 and field in r.json()["detail"], r.text


def _erd(dx_m: float, values_mm: list[float]) -> str:
    data = "\n".join(str(v) for v in values_mm)
    head = f"ERDFILEV2.00\n1, {len(values_mm)}, -1, 1, 5, {dx_m}, -1\nTITLE   t\nUNITSNAMmm\nXUNITS  m\nEND\n"
    return head + data + "\n"


def _csv(x0_m: float, dx_m: float, values_m: list[float]) -> str:
    return "x,z\n" + "".join(f"{x0_m + dx_m * i!r},{v!r}\n" for i, v in enumerate(values_m))


# every limit a profile has, in each format that can state it (an ERD has no position: it starts
# at x = 0, so the offset limit cannot be reached through it)
LIMITS = [
    ("elevation", "must be <= 1 m", {"x0_m": -5.0, "dx_m": 0.1, "values_m": [0.0, 1.2, 0.0]}),
    ("spacing", "at most 10 m", {"x0_m": -5.0, "dx_m": 12.0, "values_m": [0.0, 0.0, 0.0]}),
    ("length", "at most 10000 m", {"x0_m": -5.0, "dx_m": 10.0, "values_m": [0.0] * 1002}),
    ("offset", "within 10000 m", {"x0_m": -10_500.0, "dx_m": 1.0, "values_m": [0.0] * 3}),
]


CASES = [
    (fmt, *limit)
    for limit in LIMITS
    for fmt in ("json", "csv", "erd")
    if (fmt, limit[0]) != ("erd", "offset")
]


@pytest.mark.parametrize(("fmt", "limit", "words", "profile"), CASES, ids=[f"{c[1]}-{c[0]}" for c in CASES])
def test_every_profile_limit_through_every_format(db_url, fmt, limit, words, profile):
    bridge_id = _seed(db_url, grid=None)
    put = f"/v1/bridges/{bridge_id}/profile"
    x0, dx, values = profile["x0_m"], profile["dx_m"], profile["values_m"]
    with _api(db_url) as api:
        if fmt == "json":
            r = api.put(put, headers=H, json={"x0_m": x0, "dx_m": dx, "elevation_m": values})
        elif fmt == "csv":
            r = api.put(put, headers={**H, "content-type": "text/csv"}, content=_csv(x0, dx, values))
        else:
            erd = _erd(dx, [1000 * v for v in values])
            r = api.put(put, headers={**H, "content-type": "application/x-erd"}, content=erd)
        assert r.status_code == 422, (fmt, limit, r.text)
        if fmt == "json" and limit == "spacing":  # refused by the field's own bound, which names it
            words = "dx_m: Input should be less than or equal to 10"
        assert words in r.json()["detail"], (fmt, limit, r.json()["detail"])
        # and just inside the limit, the same format is stored
        inside = {
            "elevation": (x0, dx, [0.0, 0.99, 0.0]),
            "spacing": (x0, 10.0, values),
            "length": (x0, dx, [0.0] * 1001),
            "offset": (-9_999.0, dx, values),
        }[limit]
        if fmt == "json":
            ok = api.put(put, headers=H, json=dict(zip(("x0_m", "dx_m", "elevation_m"), inside, strict=True)))
        elif fmt == "csv":
            ok = api.put(put, headers={**H, "content-type": "text/csv"}, content=_csv(*inside))
        else:
            erd = _erd(inside[1], [1000 * v for v in inside[2]])
            ok = api.put(put, headers={**H, "content-type": "application/x-erd"}, content=erd)
        assert ok.status_code == 200, (fmt, limit, ok.text)
        assert ok.json()["version"] == 2  # the seeded profile, then this: the refused one stored nothing


def test_an_erd_upload_is_placed_by_x0_m_and_then_serves_queries(db_url, dask_client):
    bridge_id = _seed(db_url)
    _work(db_url, dask_client)
    z_mm = (1000 * synthesize_profile(20.0, roughness="B", seed=4, x0_m=-12.0).elevation_m).tolist()
    erd = _erd(0.1, z_mm)
    put = f"/v1/bridges/{bridge_id}/profile"
    with _api(db_url) as api:
        placed = api.put(f"{put}?x0_m=-12", headers={**H, "content-type": "application/x-erd"}, content=erd)
        assert placed.status_code == 200, placed.text
        assert placed.json()["x0_m"] == -12.0 and placed.json()["source"] == "erd"
        r = api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=H, json=ASK)
        assert r.status_code == 200 and r.json()["profile_version"] == placed.json()["version"]
        # without x0_m an ERD starts on the deck, and misses the approach a query needs
        api.put(put, headers={**H, "content-type": "application/x-erd"}, content=erd)
        missed = api.post(f"/v1/bridges/{bridge_id}/optimal-damping", headers=H, json=ASK)
        assert missed.status_code == 422 and "approach" in missed.json()["detail"]
        # the other formats carry their own positions
        r = api.put(
            f"{put}?x0_m=-12", headers={**H, "content-type": "text/csv"}, content=_csv(-12, 0.1, [0.0] * 200)
        )
        assert r.status_code == 422 and r.json()["detail"].startswith("x0_m:")
        r = api.put(f"{put}?x0_m=-20000", headers={**H, "content-type": "application/x-erd"}, content=erd)
        assert r.status_code == 422 and "x0_m" in r.json()["detail"]
