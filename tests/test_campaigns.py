"""Campaigns: a bulk precompute queues one job per bridge and vehicle (reusing existing
ones), checks every id first, and sums its jobs up; the worker runs them as any other job."""

from __future__ import annotations

import pytest
from sqlalchemy import select, update

from app.settings import Settings
from app.store.db import session_scope
from app.store.tables import CampaignJobRow, CampaignRow, Job, utcnow
from tests.support.seeding import run_jobs
from tests.support.servers import LIVE_ADMIN
from workers.runner import run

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
    assert status["jobs"] == {"queued": 4, "running": 0, "done": 0, "failed": 0, "cancelled": 0}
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
        "jobs": {"queued": 0, "running": 0, "done": 4, "failed": 0, "cancelled": 0},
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
    assert failed["jobs"] == {"queued": 0, "running": 0, "done": 2, "failed": 1, "cancelled": 0}
    (only,) = failed["failed_jobs"]
    assert only["job_id"] == jobs[2].id and only["bridge_id"] in ids
    assert (only["vehicle_id"], only["error"]) == (TRUCK, "block 1 failed: boom")


def test_a_campaign_lists_its_first_failed_jobs_and_counts_them_all(api, db_url, monkeypatch):
    """A campaign of 10,000 failed jobs answered 10,000 errors at every poll."""
    import app.service.campaigns

    monkeypatch.setattr(app.service.campaigns, "FAILED_JOBS_LISTED", 2)
    ids = _bridges(api, 3)
    campaign = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids, **SMALL}
    ).json()["campaign_id"]
    with session_scope(db_url) as session:
        session.execute(update(Job).values(state="failed", error="boom"))
    status = api.get(f"/v1/campaigns/{campaign}", headers=H).json()
    assert status["jobs"]["failed"] == 3 and len(status["failed_jobs"]) == 2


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


@pytest.fixture
def bounded(db_url):
    """The app with small queue bounds: 3 queued jobs per key, 5 in all."""
    from fastapi.testclient import TestClient

    from app.api.main import create_app

    settings = Settings(
        database_url=db_url, admin_api_key=LIVE_ADMIN, rate_limit_per_s=0, job_queue_per_key=3, job_queue=5
    )
    with TestClient(create_app(settings)) as client:
        yield client


def _jobs_by_key(db_url) -> dict:
    with session_scope(db_url) as session:
        rows = session.execute(select(Job.api_key_id, Job.state)).all()
    out: dict = {}
    for key_id, state in rows:
        out.setdefault(key_id, []).append(state)
    return out


def test_the_queue_bounds_refuse_with_the_bound_named_and_queue_nothing(bounded, db_url):
    api = bounded
    ids = _bridges(api, 7)
    other = api.post("/v1/api-keys", headers=H, json={"name": "second admin", "role": "admin"}).json()
    H2 = {"X-API-Key": other["key"]}
    # more than a key may ever have queued: a 422, whatever is queued now
    too_big = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids[:4], **SMALL}
    )
    assert too_big.status_code == 422, too_big.text
    assert too_big.json()["detail"] == (
        "body: 4 new jobs, more than may be queued at once (3, BFD_JOB_QUEUE_PER_KEY): split it"
    )
    first = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids[:2], **SMALL}
    )
    assert first.status_code == 202, first.text
    # 2 queued + 2 new > 3: the key's bound
    over = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids[2:4], **SMALL}
    )
    assert over.status_code == 429, over.text
    assert over.json()["detail"].startswith(
        "this key has 2 jobs queued; 2 more would pass its bound of 3 (BFD_JOB_QUEUE_PER_KEY)"
    )
    assert over.headers["Retry-After"] == "60"
    single = {"vehicle_id": TRUCK, **SMALL}
    assert api.post(f"/v1/bridges/{ids[2]}/precompute", headers=H, json=single).status_code == 202
    refused = api.post(f"/v1/bridges/{ids[3]}/precompute", headers=H, json=single)
    assert refused.status_code == 429 and "its bound of 3" in refused.json()["detail"]
    # a set already queued is no new job: asked again, it is answered, not refused
    assert api.post(f"/v1/bridges/{ids[2]}/precompute", headers=H, json=single).status_code == 202
    # another key has its own bound, but all keys together may have 5
    second = api.post(
        "/v1/campaigns", headers=H2, json={"vehicle_ids": [TRUCK], "bridge_ids": ids[3:5], **SMALL}
    )
    assert second.status_code == 202, second.text
    full = api.post(f"/v1/bridges/{ids[5]}/precompute", headers=H2, json=single)
    assert full.status_code == 503, full.text
    assert full.json()["detail"].startswith(
        "5 jobs are queued; 1 more would pass the bound of 5 (BFD_JOB_QUEUE)"
    )
    # each job records the key that queued it (None: the environment's admin key)
    assert _jobs_by_key(db_url) == {None: ["queued"] * 3, other["id"]: ["queued"] * 2}
    with session_scope(db_url) as session:
        assert sorted(c.api_key_id or "" for c in session.scalars(select(CampaignRow))) == ["", other["id"]]
    # a cancelled job no longer counts: another may be queued in its place
    job_id = api.post(f"/v1/bridges/{ids[2]}/precompute", headers=H, json=single).json()["job_id"]
    assert api.delete(f"/v1/jobs/{job_id}", headers=H).json()["state"] == "cancelled"
    again = api.post(f"/v1/bridges/{ids[5]}/precompute", headers=H2, json=single)
    assert again.status_code == 202, again.text
    with session_scope(db_url) as session:
        assert session.get(Job, again.json()["job_id"]).api_key_id == other["id"]
    assert api.post(f"/v1/bridges/{ids[6]}/precompute", headers=H, json=single).status_code == 503


def _state(db_url, job_id: str, **values) -> None:
    with session_scope(db_url) as session:
        session.execute(update(Job).where(Job.id == job_id).values(**values))


def test_cancelling_a_campaign_cancels_its_unfinished_jobs_and_the_worker_runs_none(api, db_url):
    ids = _bridges(api, 3)
    campaign = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids, **SMALL}
    ).json()["campaign_id"]
    with session_scope(db_url) as session:
        jobs = [j.id for j in session.scalars(select(Job).order_by(Job.created_at, Job.id))]
    _state(db_url, jobs[0], state="done", progress=1.0)
    _state(db_url, jobs[1], state="running", progress=0.5, worker="elsewhere", heartbeat_at=utcnow())
    r = api.delete(f"/v1/campaigns/{campaign}", headers=H)
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "cancelled" and r.json()["progress"] == 1.0
    assert r.json()["jobs"] == {"queued": 0, "running": 0, "done": 1, "failed": 0, "cancelled": 2}
    assert api.get(f"/v1/campaigns/{campaign}", headers=H).json() == r.json()
    assert [api.get(f"/v1/jobs/{j}", headers=H).json()["state"] for j in jobs] == [
        "done",
        "cancelled",
        "cancelled",
    ]
    assert api.delete(f"/v1/campaigns/{campaign}", headers=H).json() == r.json()  # again: as it is
    (listed,) = api.get(f"/v1/bridges/{ids[2]}/response-sets", headers=H).json()["items"]
    assert listed["job"]["state"] == "cancelled" and not listed["complete"]
    # the worker finds nothing to run: a cancelled job is never claimed
    assert run(Settings(database_url=db_url, worker_poll_s=0.05), until_idle=True, client=NoCluster()) == 0


class NoCluster:
    """A Dask client that must not be used."""

    def submit(self, *args, **kwargs):
        raise AssertionError("a block was submitted")


def test_a_finished_campaign_or_job_is_not_cancelled_and_unknown_ids_are_404s(api, db_url):
    ids = _bridges(api, 1)
    campaign = api.post(
        "/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids, **SMALL}
    ).json()["campaign_id"]
    with session_scope(db_url) as session:
        job_id = session.scalars(select(Job)).one().id
    _state(db_url, job_id, state="done", progress=1.0)
    for path in (f"/v1/campaigns/{campaign}", f"/v1/jobs/{job_id}"):
        r = api.delete(path, headers=H)
        assert r.status_code == 409, r.text
        assert "is done" in r.json()["detail"]
    _state(db_url, job_id, state="failed", error="block 1 failed")
    assert api.delete(f"/v1/jobs/{job_id}", headers=H).status_code == 409
    assert api.get(f"/v1/jobs/{job_id}", headers=H).json()["state"] == "failed"
    for path in ("/v1/campaigns/cp_0000000000000000", "/v1/jobs/job_0000000000000000"):
        r = api.delete(path, headers=H)
        assert r.status_code == 404 and "not found" in r.json()["detail"]
    client_key = {"X-API-Key": api.post("/v1/api-keys", headers=H, json={"name": "fleet"}).json()["key"]}
    for path in (f"/v1/campaigns/{campaign}", f"/v1/jobs/{job_id}"):
        assert api.delete(path, headers=client_key).status_code == 403


def test_other_requests_write_and_read_while_a_large_campaign_is_queued(api, db_url):
    """A campaign of more jobs than one chunk (app.service.campaigns.CHUNK_JOBS): as soon as a unit of work
    has committed some but not all of its jobs, another request writes (a new bridge) and reads
    (with a client key) and is answered at once.  Queued in one transaction, the campaign held
    SQLite's writer throughout: the other write waited out the busy timeout (5 s) for a 503, and
    no commit ever left a campaign half queued."""
    import threading

    from sqlalchemy import event, func
    from sqlalchemy.orm import Session

    from app.service.campaigns import CHUNK_JOBS
    from tests.test_import import HEADER

    n = CHUNK_JOBS + 50
    rows = [f"C-{k},c{k},{8 + k % 20},10,17125,,,,,,," for k in range(n)]
    r = api.post(
        "/v1/bridges:import", headers={**H, "Content-Type": "text/csv"}, content="\n".join([HEADER, *rows])
    )
    assert r.json()["created"] == n
    reader = {"X-API-Key": api.post("/v1/api-keys", headers=H, json={"name": "reader"}).json()["key"]}
    bridge_id = api.get("/v1/bridges", headers=H, params={"limit": 1}).json()["items"][0]["id"]
    answers: list[int] = []
    answered_meanwhile: list[bool] = []
    local = threading.local()

    def others() -> None:
        for send in (
            lambda: api.post(
                "/v1/bridges",
                headers=H,
                json={
                    "name": "meanwhile",
                    "span_m": 12.0,
                    "first_frequency_hz": 9.0,
                    "mass_per_length_kg_m": 16000.0,
                },
            ),
            lambda: api.get(f"/v1/bridges/{bridge_id}", headers=reader),
        ):
            answers.append(send().status_code)

    once = threading.Lock()

    def after_commit(_session) -> None:
        if getattr(local, "looking", False) or once.locked():
            return
        local.looking = True  # the count's own unit of work commits too
        try:
            with session_scope(db_url) as session:
                linked = session.scalar(select(func.count(CampaignJobRow.id))) or 0
        finally:
            local.looking = False
        # a campaign half queued, and nothing of it holds the database now
        if 0 < linked < n and once.acquire(blocking=False):
            thread = threading.Thread(target=others)
            thread.start()
            thread.join(30)
            answered_meanwhile.append(not thread.is_alive())

    event.listen(Session, "after_commit", after_commit)
    try:
        r = api.post("/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "all_bridges": True, **SMALL})
    finally:
        event.remove(Session, "after_commit", after_commit)
    assert r.status_code == 202 and r.json()["jobs"] == n, r.text
    # Not timed: the campaign waits in its own after_commit until these are answered, so a writer
    # it held would be held throughout (the write could only end in the busy timeout's 503), and
    # so would anything else it held that they need (they would not be answered meanwhile)
    assert answered_meanwhile == [True] and answers == [201, 200], "no commit left the campaign half queued"


def test_a_set_another_request_queued_while_the_campaign_was_stored_is_that_jobs(api, db_url, monkeypatch):
    """Between the campaign's look and its insert a single precompute queues one of its sets: the
    partial unique index refuses the campaign's duplicate, and the campaign links the job queued
    meanwhile (one job per set, as ever), the others as its own."""
    import app.service.campaigns as campaigns
    from app.service.precompute import precompute_grid, request_precompute

    ids = _bridges(api, 3)
    look = campaigns.jobs_for_keys
    meanwhile: list[str] = []

    def looked(session, keys):
        found = look(session, keys)
        with session_scope(db_url) as other:
            grid = precompute_grid(
                speed_kmh=(80.0, 82.0), damping_kns_m=(5.0, 45.0), approach_m=5.0, n_speeds=2
            )
            meanwhile.append(
                request_precompute(session=other, bridge_id=ids[1], vehicle_id=TRUCK, grid=grid).id
            )
        return found

    monkeypatch.setattr(campaigns, "jobs_for_keys", looked)
    r = api.post("/v1/campaigns", headers=H, json={"vehicle_ids": [TRUCK], "bridge_ids": ids, **SMALL})
    assert r.status_code == 202 and r.json()["jobs"] == 3, r.text
    with session_scope(db_url) as session:
        assert len(session.scalars(select(Job)).all()) == 3
        linked = {row.bridge_id: row.job_id for row in session.scalars(select(CampaignJobRow))}
    assert linked[ids[1]] == meanwhile[0] and len(set(linked.values())) == 3
