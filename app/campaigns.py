"""Campaigns (issue 15): a bulk precompute over bridges and vehicles.  One job per bridge and
vehicle, as `POST /v1/bridges/{id}/precompute` would queue it (an existing job for the same set
is reused), grouped under one id whose state and progress sum up its jobs'.  The jobs are the
worker's as any other: a campaign adds no engine of its own."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.catalog import get_vehicle
from app.errors import Invalid, NotFound
from app.models import BridgeRow, CampaignJobRow, CampaignRow, Job
from app.precompute import PrecomputeBudget, precompute_grid, request_precompute, request_speeds

MAX_CAMPAIGN_JOBS = 10_000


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


def create_campaign(
    *, session: Session, request: CampaignRequest, budget: PrecomputeBudget | None
) -> CampaignRow:
    """Every bridge and vehicle checked first (an unknown one is a 404 naming it, nothing queued),
    then one job each."""
    for i, vehicle_id in enumerate(request.vehicle_ids):
        try:
            get_vehicle(session=session, vehicle_id=vehicle_id)
        except NotFound as exc:
            raise NotFound(f"vehicle_ids[{i}]: {exc.message}") from None
    if request.bridge_ids is None:
        bridges = list(session.scalars(select(BridgeRow).order_by(BridgeRow.created_at, BridgeRow.id)))
    else:
        found = {
            b.id: b for b in session.scalars(select(BridgeRow).where(BridgeRow.id.in_(request.bridge_ids)))
        }
        for i, bridge_id in enumerate(request.bridge_ids):
            if bridge_id not in found:
                raise NotFound(f"bridge_ids[{i}]: bridge {bridge_id!r} not found")
        bridges = [found[b] for b in dict.fromkeys(request.bridge_ids)]
    if not bridges:
        raise Invalid("all_bridges", "there is no bridge to precompute")
    if len(bridges) * len(request.vehicle_ids) > MAX_CAMPAIGN_JOBS:
        raise Invalid("body", f"more than {MAX_CAMPAIGN_JOBS} jobs; split the campaign")
    campaign = CampaignRow(
        request={
            "vehicle_ids": request.vehicle_ids,
            "bridge_ids": request.bridge_ids,
            "speed_kmh": request.speed_kmh,
            "damping_kns_m": request.damping_kns_m,
            "approach_m": request.approach_m,
            "n_speeds": request.n_speeds,
        }
    )
    session.add(campaign)
    session.flush()
    for bridge in bridges:
        grid = precompute_grid(
            speed_kmh=request_speeds(bridge, request.speed_kmh),
            damping_kns_m=request.damping_kns_m,
            approach_m=request.approach_m,
            n_speeds=request.n_speeds,
        )
        for vehicle_id in dict.fromkeys(request.vehicle_ids):
            job = request_precompute(
                session=session, bridge_id=bridge.id, vehicle_id=vehicle_id, grid=grid, budget=budget
            )
            session.add(
                CampaignJobRow(
                    campaign_id=campaign.id, job_id=job.id, bridge_id=bridge.id, vehicle_id=vehicle_id
                )
            )
    session.flush()
    return campaign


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
    counts = dict.fromkeys(("queued", "running", "done", "failed"), 0)
    failed = []
    progress = 0.0
    for job_id, bridge_id, vehicle_id, state, job_progress, error in rows:
        counts[state] += 1
        progress += 1.0 if state in ("done", "failed") else float(job_progress)
        if state == "failed":
            failed.append(
                {"job_id": job_id, "bridge_id": bridge_id, "vehicle_id": vehicle_id, "error": error}
            )
    n = max(len(rows), 1)
    if counts["queued"] + counts["running"] == 0:
        state = "failed" if counts["failed"] else "done"
    elif counts["running"] or counts["done"] or counts["failed"]:
        state = "running"
    else:
        state = "queued"
    return CampaignStatus(campaign_id, state, round(progress / n, 4), counts, failed)
