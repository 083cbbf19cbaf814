"""/v1/campaigns: bulk precompute over bridges and vehicles (app.service.campaigns), for a road authority's
inventory; the jobs run on the Dask cluster through `bfd worker` as any precompute does."""

from __future__ import annotations

from fastapi import APIRouter, Response

from app.api.deps import AdminKey, SessionDep, SettingsDep
from app.api.schemas import (
    CampaignCreated,
    CampaignIn,
    CampaignJobs,
    CampaignOut,
    ErrorOut,
    FailedJob,
    PathId,
)
from app.service.campaigns import (
    CampaignRequest,
    CampaignStatus,
    campaign_status,
    cancel_campaign,
    create_campaign,
)
from app.service.precompute import PrecomputeBudget
from app.store.db import session_for

router = APIRouter(prefix="/v1/campaigns", tags=["jobs"])


# a sync route, so FastAPI runs it in its thread pool: a campaign of thousands of jobs is seconds
# of work that must not hold the event loop
@router.post(
    "",
    status_code=202,
    response_model=CampaignCreated,
    summary="Queue the response sets of many bridges and vehicles",
    description="One job per bridge and vehicle, as POST /v1/bridges/{id}/precompute would queue "
    "it (an existing job for the same set is reused); every bridge and vehicle is checked first "
    "(an unknown one is a 404 naming it, and nothing is queued), and so are the queue's bounds: "
    "a key may have BFD_JOB_QUEUE_PER_KEY jobs queued (429), all keys together BFD_JOB_QUEUE (503).",
    responses={
        429: {"model": ErrorOut, "description": "the key's queued jobs and these would pass its bound"},
        503: {"model": ErrorOut, "description": "all keys' queued jobs and these would pass the bound"},
    },
)
def post_campaign(
    body: CampaignIn, settings: SettingsDep, key: AdminKey, response: Response
) -> CampaignCreated:
    request = CampaignRequest(
        vehicle_ids=body.vehicle_ids,
        bridge_ids=body.bridge_ids,
        speed_kmh=(body.speed_kmh.min, body.speed_kmh.max) if body.speed_kmh else None,
        damping_kns_m=(body.damping_kns_m.min, body.damping_kns_m.max),
        approach_m=body.approach_m,
        n_speeds=body.n_speeds,
    )
    campaign_id = create_campaign(
        settings=settings,
        request=request,
        budget=PrecomputeBudget.from_settings(settings),
        api_key_id=key.key_id,
    )
    with session_for(settings) as session:
        n = campaign_status(session=session, campaign_id=campaign_id)
    response.headers["Location"] = f"/v1/campaigns/{campaign_id}"
    return CampaignCreated(campaign_id=campaign_id, jobs=sum(n.jobs.values()))


def _out(status: CampaignStatus) -> CampaignOut:
    return CampaignOut(
        campaign_id=status.campaign_id,
        state=status.state,  # type: ignore[arg-type]
        progress=status.progress,
        jobs=CampaignJobs(**status.jobs),
        failed_jobs=[FailedJob(**f) for f in status.failed_jobs],
    )


@router.get("/{campaign_id}", response_model=CampaignOut, summary="A campaign's state and progress")
def get_campaign(campaign_id: PathId, session: SessionDep, _: AdminKey) -> CampaignOut:
    return _out(campaign_status(session=session, campaign_id=campaign_id))


@router.delete(
    "/{campaign_id}",
    response_model=CampaignOut,
    summary="Cancel a campaign's jobs that have not finished",
    description="Its queued jobs are never run; its running ones stop at their next block (their "
    "sets stay incomplete, so no query uses them). A job the campaign shares with another "
    "campaign or request is cancelled for it too; asking for the same sets again queues new "
    "jobs. A campaign whose every job had finished (done or failed) is a 409.",
    responses={409: {"model": ErrorOut, "description": "every job of the campaign had finished"}},
)
def delete_campaign(campaign_id: PathId, session: SessionDep, _: AdminKey) -> CampaignOut:
    return _out(cancel_campaign(session=session, campaign_id=campaign_id))
