"""/v1/jobs: a precompute job's state and progress."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import ClientKey, SessionDep
from app.api.schemas import JobPublic, PathId
from app.mapping import job_public
from app.precompute import get_job

router = APIRouter(tags=["jobs"])


@router.get("/v1/jobs/{job_id}", response_model=JobPublic, summary="A precompute job's state and progress")
def get_job_state(job_id: PathId, session: SessionDep, _: ClientKey) -> JobPublic:
    return job_public(get_job(session=session, job_id=job_id))
