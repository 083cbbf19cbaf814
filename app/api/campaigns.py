"""/v1/campaigns: bulk precompute over bridges and vehicles (app.campaigns), for a road authority's
inventory; the jobs run on the Dask cluster through `bfd worker` as any precompute does."""

from __future__ import annotations

from fastapi import APIRouter, Response

from app.api.deps import AdminKey, SessionDep, SettingsDep
from app.api.schemas import CampaignCreated, CampaignIn, CampaignJobs, CampaignOut, FailedJob, PathId
from app.campaigns import CampaignRequest, campaign_status, create_campaign
from app.precompute import PrecomputeBudget

router = APIRouter(prefix="/v1/campaigns", tags=["jobs"])


@router.post(
    "",
    status_code=202,
    response_model=CampaignCreated,
    summary="Queue the response sets of many bridges and vehicles",
    description="One job per bridge and vehicle, as POST /v1/bridges/{id}/precompute would queue "
    "it (an existing job for the same set is reused); every bridge and vehicle is checked first "
    "(an unknown one is a 404 naming it, and nothing is queued).",
)
def post_campaign(
    body: CampaignIn, session: SessionDep, settings: SettingsDep, _: AdminKey, response: Response
) -> CampaignCreated:
    request = CampaignRequest(
        vehicle_ids=body.vehicle_ids,
        bridge_ids=body.bridge_ids,
        speed_kmh=(body.speed_kmh.min, body.speed_kmh.max) if body.speed_kmh else None,
        damping_kns_m=(body.damping_kns_m.min, body.damping_kns_m.max),
        approach_m=body.approach_m,
        n_speeds=body.n_speeds,
    )
    campaign = create_campaign(
        session=session, request=request, budget=PrecomputeBudget.from_settings(settings)
    )
    n = campaign_status(session=session, campaign_id=campaign.id)
    response.headers["Location"] = f"/v1/campaigns/{campaign.id}"
    return CampaignCreated(campaign_id=campaign.id, jobs=sum(n.jobs.values()))


@router.get("/{campaign_id}", response_model=CampaignOut, summary="A campaign's state and progress")
def get_campaign(campaign_id: PathId, session: SessionDep, _: AdminKey) -> CampaignOut:
    status = campaign_status(session=session, campaign_id=campaign_id)
    return CampaignOut(
        campaign_id=status.campaign_id,
        state=status.state,  # type: ignore[arg-type]
        progress=status.progress,
        jobs=CampaignJobs(**status.jobs),
        failed_jobs=[FailedJob(**f) for f in status.failed_jobs],
    )
