"""Campaigns: a bulk precompute over bridges and vehicles.  One job per bridge and
vehicle, as `POST /v1/bridges/{id}/precompute` would queue it (an existing job for the same set
is reused), grouped under one id whose state and progress sum up its jobs'.  The jobs are the
worker's as any other: a campaign adds no engine of its own."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.errors import Finished, Invalid, NotFound
from app.physics.responses import ResponseGrid
from app.service.catalog import get_vehicle
from app.service.precompute import (
    PrecomputeBudget,
    check_queue,
    jobs_for_keys,
    new_set,
    precompute_grid,
    queue_jobs,
    request_key,
    request_speeds,
)
from app.settings import Settings
from app.store.db import session_for
from app.store.rows import vehicle_model
from app.store.tables import BridgeRow, CampaignJobRow, CampaignRow, Job, ResponseSetRecord, utcnow

MAX_CAMPAIGN_JOBS = 10_000
# the states of a job that will not change (it counts as 1 in a campaign's progress)
ENDED = ("done", "failed", "cancelled")
# failed jobs a campaign's status lists (the first ones; `jobs["failed"]` counts them all): a
# campaign of 10,000 failed jobs would otherwise answer 10,000 errors at every poll
FAILED_JOBS_LISTED = 100


@dataclass(frozen=True)
class CampaignRequest:
    vehicle_ids: list[str]
    bridge_ids: list[str] | None  # None: every bridge
    speed_kmh: tuple[float, float] | None
    damping_kns_m: tuple[float, float]
    approach_m: float
    n_speeds: int | None = None


@dataclass
class CampaignStatus:
    campaign_id: str
    state: str
    progress: float
    jobs: dict[str, int]
    failed_jobs: list[dict[str, Any]] = field(default_factory=list)


# jobs queued in one unit of work: each is its own short transaction, so SQLite's writer lock is
# held for one chunk's inserts at a time (a campaign in one transaction held it for all 2,000
# jobs' 40 s, and any other writer waited its busy timeout)
CHUNK_JOBS = 250


@dataclass(frozen=True)
class _Pair:
    bridge: BridgeRow
    vehicle_id: str
    grid: ResponseGrid
    key: str  # the request key of its set (app.service.precompute.request_key)


def create_campaign(
    *,
    settings: Settings,
    request: CampaignRequest,
    budget: PrecomputeBudget | None,
    api_key_id: str | None = None,
) -> str:
    """The new campaign's id.  Every bridge and vehicle is checked first (an unknown one is a 404
    naming it, nothing queued), and so is every new set's cost and the queue's bounds, in one
    look that writes nothing; then the campaign and its jobs are stored `CHUNK_JOBS` at a time,
    each chunk a unit of work of its own (so settings, not a session: the caller's one unit of
    work would hold the database's writer for the whole campaign).  Jobs are recorded as queued
    by ``api_key_id``.  A failure part way (the database gone) leaves the campaign with the jobs
    queued so far, as its GET shows; DELETE cancels them."""
    with session_for(settings) as session:
        pairs = _pairs(session, request)
        existing = jobs_for_keys(session, [p.key for p in pairs])
        models = {v: vehicle_model(get_vehicle(session=session, vehicle_id=v)) for v in request.vehicle_ids}
        new: dict[str, ResponseSetRecord] = {}
        for p in pairs:
            if p.key not in existing:
                new[p.key] = new_set(models[p.vehicle_id], p.bridge, p.vehicle_id, p.grid, budget)
        if budget is not None:
            check_queue(session=session, api_key_id=api_key_id, new_jobs=len(new), budget=budget)
        campaign = CampaignRow(request=_as_stored(request), api_key_id=api_key_id)
        session.add(campaign)
    for start in range(0, len(pairs), CHUNK_JOBS):
        chunk = pairs[start : start + CHUNK_JOBS]
        with session_for(settings) as session:
            fresh = [(p.key, new.pop(p.key)) for p in chunk if p.key in new]
            queued = queue_jobs(session=session, new=fresh, api_key_id=api_key_id)
            jobs = {key: job.id for key, job in queued.items()}
            session.add_all(
                CampaignJobRow(
                    campaign_id=campaign.id,
                    job_id=jobs.get(p.key) or existing[p.key].id,
                    bridge_id=p.bridge.id,
                    vehicle_id=p.vehicle_id,
                )
                for p in chunk
            )
    return campaign.id


def _pairs(session: Session, request: CampaignRequest) -> list[_Pair]:
    """Each bridge and vehicle of the request once, bridges in their order; a 404 naming the first
    unknown id, a 422 when there is none or too many."""
    for i, vehicle_id in enumerate(request.vehicle_ids):
        try:
            get_vehicle(session=session, vehicle_id=vehicle_id)
        except NotFound as exc:
            raise NotFound(f"vehicle_ids[{i}]: {exc.message}") from None
    if request.bridge_ids is None:
        bridges = list(session.scalars(select(BridgeRow).order_by(BridgeRow.created_at, BridgeRow.id)))
    else:
        found: dict[str, BridgeRow] = {}
        for start in range(0, len(request.bridge_ids), 500):  # bounded IN lists
            chunk = request.bridge_ids[start : start + 500]
            found.update({b.id: b for b in session.scalars(select(BridgeRow).where(BridgeRow.id.in_(chunk)))})
        for i, bridge_id in enumerate(request.bridge_ids):
            if bridge_id not in found:
                raise NotFound(f"bridge_ids[{i}]: bridge {bridge_id!r} not found")
        bridges = [found[b] for b in dict.fromkeys(request.bridge_ids)]
    if not bridges:
        raise Invalid("all_bridges", "there is no bridge to precompute")
    vehicles = list(dict.fromkeys(request.vehicle_ids))
    if len(bridges) * len(vehicles) > MAX_CAMPAIGN_JOBS:
        raise Invalid("body", f"more than {MAX_CAMPAIGN_JOBS} jobs; split the campaign")
    pairs: list[_Pair] = []
    for bridge in bridges:
        grid = precompute_grid(
            speed_kmh=request_speeds(bridge, request.speed_kmh),
            damping_kns_m=request.damping_kns_m,
            approach_m=request.approach_m,
            n_speeds=request.n_speeds,
        )
        pairs.extend(_Pair(bridge, v, grid, request_key(bridge.id, v, grid)) for v in vehicles)
    return pairs


def _as_stored(request: CampaignRequest) -> dict[str, Any]:
    return {
        "vehicle_ids": request.vehicle_ids,
        "bridge_ids": request.bridge_ids,
        "speed_kmh": request.speed_kmh,
        "damping_kns_m": request.damping_kns_m,
        "approach_m": request.approach_m,
        "n_speeds": request.n_speeds,
    }


def cancel_campaign(*, session: Session, campaign_id: str) -> CampaignStatus:
    """Cancel every job of the campaign that has not finished (as `cancel_job` does one; a job
    another campaign or request shares is cancelled for it too), and return the campaign's
    status.  A campaign whose jobs had all finished, none cancelled, is `Finished` (409)."""
    status = campaign_status(session=session, campaign_id=campaign_id)
    if status.state in ("done", "failed"):
        raise Finished(f"campaign {campaign_id} is {status.state}: every job has finished; nothing to cancel")
    session.execute(
        update(Job)
        .where(
            Job.id.in_(select(CampaignJobRow.job_id).where(CampaignJobRow.campaign_id == campaign_id)),
            Job.state.in_(("queued", "running")),
        )
        .values(state="cancelled", finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    return campaign_status(session=session, campaign_id=campaign_id)


def campaign_status(*, session: Session, campaign_id: str) -> CampaignStatus:
    if session.get(CampaignRow, campaign_id) is None:
        raise NotFound(f"campaign {campaign_id!r} not found")
    rows = session.execute(
        select(
            CampaignJobRow.job_id,
            CampaignJobRow.bridge_id,
            CampaignJobRow.vehicle_id,
            Job.state,
            Job.progress,
            Job.error,
        )
        .join(Job, Job.id == CampaignJobRow.job_id)
        .where(CampaignJobRow.campaign_id == campaign_id)
        .order_by(CampaignJobRow.id)
    ).all()
    counts = dict.fromkeys(("queued", "running", "done", "failed", "cancelled"), 0)
    failed: list[dict[str, Any]] = []
    progress = 0.0
    for job_id, bridge_id, vehicle_id, state, job_progress, error in rows:
        counts[state] += 1
        progress += 1.0 if state in ENDED else float(job_progress)
        if state == "failed" and len(failed) < FAILED_JOBS_LISTED:
            failed.append(
                {"job_id": job_id, "bridge_id": bridge_id, "vehicle_id": vehicle_id, "error": error}
            )
    n = max(len(rows), 1)
    if counts["queued"] + counts["running"] == 0:
        # someone stopped it: that says more than the failures, which failed_jobs lists anyway
        state = "cancelled" if counts["cancelled"] else "failed" if counts["failed"] else "done"
    elif any(counts[s] for s in ("running", *ENDED)):
        state = "running"
    else:
        state = "queued"
    return CampaignStatus(campaign_id, state, round(progress / n, 4), counts, failed)
