"""What is stored under a bridge, for its owner to look at (the console's reads): its profile
versions with their samples, and its response sets with their jobs."""

from __future__ import annotations

import json
from typing import Annotated

import anyio.to_thread
import numpy as np
from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import Response
from sqlalchemy.orm import Session

from app.api.admission import ReadTurn
from app.api.deps import AdminKey, ClientKey, SessionDep, SettingsDep
from app.api.limits import charge
from app.api.mapping import profile_summary
from app.api.pool import OffloadPool
from app.api.reads import drawn_outline
from app.api.schemas import (
    PathId,
    ProfileData,
    ProfileOutline,
    ProfileVersions,
    ResponseSetPublic,
    ResponseSets,
    SetJob,
)
from app.formats.outline import MIN_STRETCH, stretch_samples
from app.service.catalog import profile_version, profile_versions
from app.service.precompute import SetListing, bridge_sets
from app.store.cache import LruCache
from app.store.db import within_session

# a version as written, digits only ("1_0", "+1" and "1.0" are not versions)
Version = Annotated[str, Path(pattern=r"^[1-9][0-9]{0,8}$", description="a version number, 1 or more")]

router = APIRouter(prefix="/v1/bridges", tags=["bridges"])
# an outline drawn from the samples costs a token of its key's budget per this many of them
# (measured: 1,000,000 samples read and drawn in 22-67 ms on SQLite, 110-190 ms on PostgreSQL,
# 6-67 plain queries: benchmarks/read_flood.py); one drawn before costs the gate's token
OUTLINE_SAMPLES_PER_TOKEN = 50_000
# outlines kept per API process, as written (rows never change): at most ~0.45 MB each
OUTLINES_KEPT = 64


@router.get(
    "/{bridge_id}/profiles",
    response_model=ProfileVersions,
    summary="The bridge's stored profile versions",
    dependencies=[ReadTurn],
)
def get_profile_versions(bridge_id: PathId, session: SessionDep, _: ClientKey) -> ProfileVersions:
    rows = profile_versions(session=session, bridge_id=bridge_id)
    return ProfileVersions(items=[s for s in map(profile_summary, rows) if s is not None])


@router.get(
    "/{bridge_id}/profiles/{version}",
    response_model=ProfileData,
    summary="One stored profile version with all its samples (admin: the owner's measured data)",
    description="Up to 1,000,000 samples (~22 MB of JSON); `/outline` draws it in a few thousand.",
    dependencies=[ReadTurn],
)
def get_profile_version(bridge_id: PathId, version: Version, session: SessionDep, _: AdminKey) -> Response:
    row = profile_version(session=session, bridge_id=bridge_id, version=int(version))
    summary = profile_summary(row)
    assert summary is not None
    # written here, in the route's thread: a million floats through the response model would
    # cost the event loop ~80 ms and ~60 MB of objects
    body = {
        **summary.model_dump(mode="json"),
        "elevation_m": np.frombuffer(row.elevation, dtype="<f8").tolist(),
    }
    return Response(json.dumps(body), media_type="application/json")


@router.get(
    "/{bridge_id}/profiles/{version}/outline",
    response_model=ProfileOutline,
    summary="A stored profile version drawn in at most `points` samples (each stretch's extremes)",
    description=f"Never more than a quarter of the samples: stretches of at least {MIN_STRETCH} "
    "samples, a power of two long from the first, so that outlines at different `points` nest. "
    f"Drawn from the samples, it costs one request per {OUTLINE_SAMPLES_PER_TOKEN:,} of them "
    "against the key's rate limit; drawn before, one.",
    dependencies=[ReadTurn],
)
async def get_profile_outline(
    bridge_id: PathId,
    version: Version,
    request: Request,
    settings: SettingsDep,
    _: ClientKey,
    points: Annotated[int, Query(ge=16, le=10_000)] = 2000,
) -> Response:
    def find(session: Session) -> tuple[str, int]:
        row = profile_version(session=session, bridge_id=bridge_id, version=int(version))
        return row.id, row.n_samples

    profile_id, n_samples = await anyio.to_thread.run_sync(within_session, settings, find)
    # every `points` of one stretch length draws the same outline
    key = f"{profile_id}/{stretch_samples(n_samples, points)}"
    outlines: LruCache = request.app.state.outlines
    body = outlines.peek(key)
    if body is None:
        charge(request, max(1.0, n_samples / OUTLINE_SAMPLES_PER_TOKEN), f"an outline of {n_samples} samples")
        pool: OffloadPool = request.app.state.read_pool  # as a page of bridges (app.api.bridges)
        body = await pool.run(drawn_outline, settings, profile_id, points)
        outlines.put(key, body)
    assert isinstance(body, bytes)
    return Response(body, media_type="application/json")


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
    dependencies=[ReadTurn],
)
def get_response_sets(bridge_id: PathId, session: SessionDep, _: ClientKey) -> ResponseSets:
    return ResponseSets(items=[_set_public(s) for s in bridge_sets(session=session, bridge_id=bridge_id)])
