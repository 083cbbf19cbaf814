"""What is stored under a bridge, for its owner to look at (the console's reads): its profile
versions with their samples, and its response sets with their jobs."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Path

from app.api.deps import ClientKey, SessionDep
from app.api.schemas import PathId, ProfileData, ProfileVersions, ResponseSetPublic, ResponseSets, SetJob
from app.catalog import profile_version, profile_versions
from app.mapping import profile_summary
from app.precompute import SetListing, bridge_sets

router = APIRouter(prefix="/v1/bridges", tags=["bridges"])


@router.get(
    "/{bridge_id}/profiles", response_model=ProfileVersions, summary="The bridge's stored profile versions"
)
def get_profile_versions(bridge_id: PathId, session: SessionDep, _: ClientKey) -> ProfileVersions:
    rows = profile_versions(session=session, bridge_id=bridge_id)
    return ProfileVersions(items=[s for s in map(profile_summary, rows) if s is not None])


@router.get(
    "/{bridge_id}/profiles/{version}",
    response_model=ProfileData,
    summary="One stored profile version with its samples",
)
def get_profile_version(
    bridge_id: PathId, version: Annotated[int, Path(ge=1, le=2**31 - 1)], session: SessionDep, _: ClientKey
) -> ProfileData:
    row = profile_version(session=session, bridge_id=bridge_id, version=version)
    summary = profile_summary(row)
    assert summary is not None
    elevation = np.frombuffer(row.elevation, dtype="<f8").tolist()
    return ProfileData(**summary.model_dump(), elevation_m=elevation)


def _set_public(listing: SetListing) -> ResponseSetPublic:
    record, job, grid = listing.record, listing.job, listing.record.grid
    return ResponseSetPublic(
        id=record.id,
        vehicle_id=record.vehicle_id,
        speed_kmh=(grid["speed_min_kmh"], grid["speed_max_kmh"]),
        n_speeds=grid["n_speeds"],
        damping_kns_m=(grid["damping_min_kns_m"], grid["damping_max_kns_m"]),
        n_dampings=grid["n_dampings"],
        approach_m=grid["approach_m"],
        complete=record.complete,
        n_blocks=record.n_blocks,
        blocks_stored=listing.blocks_stored,
        stored_bytes=listing.stored_bytes,
        created_at=record.created_at,
        completed_at=record.completed_at,
        job=None
        if job is None
        else SetJob(job_id=job.id, state=job.state, progress=job.progress, error=job.error),  # type: ignore[arg-type]
    )


@router.get(
    "/{bridge_id}/response-sets",
    response_model=ResponseSets,
    summary="The bridge's response sets: what each covers, how much is stored, its job",
)
def get_response_sets(bridge_id: PathId, session: SessionDep, _: ClientKey) -> ResponseSets:
    return ResponseSets(items=[_set_public(s) for s in bridge_sets(session=session, bridge_id=bridge_id)])
