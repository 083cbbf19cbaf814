"""Campaigns (issue 15): a bulk precompute queues one job per bridge and vehicle (reusing existing
ones), checks every id first, and sums its jobs up; the worker runs them as any other job."""

from __future__ import annotations

import pytest
from sqlalchemy import select, update

from app.db import session_scope
from app.models import Job
from tests.support.seeding import run_jobs
from tests.support.servers import LIVE_ADMIN

H = {"X-API-Key": LIVE_ADMIN}
TRUCK = "harris2007-5axle"
SMALL = {"speed_kmh": {"min": 80.0, "max": 82.0}, "n_speeds": 2, "approach_m": 5.0}


def _bridges(api, n: int) -> list[str]:
    ids = []
    for k in range(n):
        body = {
            "name": f"b{k}",
            "span_m": 10.0 + k,
            "first_frequency_hz": 10.0,
            "mass_per_length_kg_m": 17125.0,
        }
        ids.append(api.post("/v1/bridges", headers=H, json=body).json()["id"])
    return ids


def test_a_campaign_queues_a_job_per_bridge_and_vehicle_and_follows_them_to_done(api, db_url):
    ids = _bridges(api, 2)
    r = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK, "sprung-mass"], "bridge_ids": ids, **SMALL}
    )
    assert r.status_code == 202, r.text
    campaign = r.json()["campaign_id"]
    assert r.json()["jobs"] == 4 and r.headers["Location"] == f"/v1/campaigns/{campaign}"
    status = api.get(f"/v1/campaigns/{campaign}", headers=H).json()
    assert status["state"] == "queued" and status["progress"] == 0.0
    assert status["jobs"] == {"queued": 4, "running": 0, "done": 0, "failed": 0}
    # the same sets asked again (all_bridges now): the same jobs, no new ones
    again = api.post("/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "all_bridges": True, **SMALL})
    assert again.json()["jobs"] == 2
    with session_scope(db_url) as session:
        assert len(session.scalars(select(Job)).all()) == 4
    run_jobs(db_url)
    done = api.get(f"/v1/campaigns/{campaign}", headers=H).json()
    assert done == {
        "campaign_id": campaign,
        "state": "done",
        "progress": 1.0,
        "jobs": {"queued": 0, "running": 0, "done": 4, "failed": 0},
        "failed_jobs": [],
    }
    # each bridge answers for both vehicles now
    for bridge_id in ids:
        for vehicle in (TRUCK, "sprung-mass"):
            q = api.post(
                f"/v1/bridges/{bridge_id}/optimal-damping",
                headers=H,
                json={
                    "vehicle_id": vehicle,
                    "speed_kmh": 81.0,
                    "profile": {"x0_m": -5.0, "dx_m": 0.1, "elevation_m": [0.0] * 300},
                },
            )
            assert q.status_code == 200, q.text


def test_a_campaign_reports_its_failed_jobs_and_its_state(api, db_url):
    ids = _bridges(api, 3)
    campaign = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids, **SMALL}
    ).json()["campaign_id"]
    with session_scope(db_url) as session:
        jobs = session.scalars(select(Job).order_by(Job.created_at, Job.id)).all()
        session.execute(update(Job).where(Job.id == jobs[0].id).values(state="done", progress=1.0))
        session.execute(update(Job).where(Job.id == jobs[1].id).values(state="running", progress=0.5))
    running = api.get(f"/v1/campaigns/{campaign}", headers=H).json()
    assert running["state"] == "running" and running["progress"] == pytest.approx(0.5)
    with session_scope(db_url) as session:
        session.execute(update(Job).where(Job.id == jobs[1].id).values(state="done", progress=1.0))
        session.execute(
            update(Job).where(Job.id == jobs[2].id).values(state="failed", error="block 1 failed: boom")
        )
    failed = api.get(f"/v1/campaigns/{campaign}", headers=H).json()
    assert failed["state"] == "failed" and failed["progress"] == 1.0
    assert failed["jobs"] == {"queued": 0, "running": 0, "done": 2, "failed": 1}
    (only,) = failed["failed_jobs"]
    assert only["job_id"] == jobs[2].id and only["bridge_id"] in ids
    assert (only["vehicle_id"], only["error"]) == (TRUCK, "block 1 failed: boom")


@pytest.mark.parametrize(
    ("body", "status", "start"),
    [
        ({"vehicle_ids": [TRUCK], "bridge_ids": ["br_0000000000000000"]}, 404, "bridge_ids[0]: bridge"),
        ({"vehicle_ids": ["no-such-truck"], "all_bridges": True}, 404, "vehicle_ids[0]:"),
        ({"vehicle_ids": [TRUCK]}, 422, "body: Value error, give bridge_ids or all_bridges"),
        ({"vehicle_ids": [TRUCK], "bridge_ids": ["x"], "all_bridges": True}, 422, "body: Value error, give"),
        ({"vehicle_ids": [], "all_bridges": True}, 422, "body.vehicle_ids"),
        ({"vehicle_ids": [TRUCK] * 21, "all_bridges": True}, 422, "body.vehicle_ids"),
    ],
)
def test_a_bad_campaign_is_refused_and_queues_nothing(api, db_url, body, status, start):
    _bridges(api, 1)
    r = api.post("/v1/campaigns", headers=H, json=body)
    assert r.status_code == status, r.text
    assert r.json()["detail"].startswith(start), r.json()["detail"]
    with session_scope(db_url) as session:
        assert session.scalars(select(Job)).all() == []
    assert api.get("/v1/campaigns/cp_0000000000000000", headers=H).status_code == 404
