"""/v1/jobs: a precompute job's state and progress, and its cancelling."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import AdminKey, ClientKey, SessionDep
from app.api.mapping import job_public
from app.api.schemas import ErrorOut, JobPublic, PathId
from app.service.precompute import cancel_job, get_job

router = APIRouter(tags=["jobs"])


@router.get("/v1/jobs/{job_id}", response_model=JobPublic, summary="A precompute job's state and progress")
def get_job_state(job_id: PathId, session: SessionDep, _: ClientKey) -> JobPublic:
    return job_public(get_job(session=session, job_id=job_id))


@router.delete(
    "/v1/jobs/{job_id}",
    response_model=JobPublic,
    summary="Cancel a job that has not finished",
    description="A queued job is never run; a running one stops at its next block (its set stays "
    "incomplete, so no query uses it). The same precompute request then queues a new job. A job "
    "cancelled already answers as it is; a done or failed one is a 409.",
    responses={409: {"model": ErrorOut, "description": "the job is done or failed"}},
)
def delete_job(job_id: PathId, session: SessionDep, _: AdminKey) -> JobPublic:
    return job_public(cancel_job(session=session, job_id=job_id))
