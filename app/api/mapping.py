"""Stored rows (app.store.tables) as the contract's response shapes (app.api.schemas), built from
the rows' attributes."""

from __future__ import annotations

from app.api.schemas import ApiKeyPublic, BridgePublic, JobPublic, ProfileSummary, VehiclePublic
from app.store.tables import ApiKey, BridgeRow, Job, ProfileRow, VehicleRow


def profile_summary(row: ProfileRow | None) -> ProfileSummary | None:
    return None if row is None else ProfileSummary.model_validate(row, from_attributes=True)


def bridge_public(row: BridgeRow, profile: ProfileRow | None) -> BridgePublic:
    public = BridgePublic.model_validate(row, from_attributes=True)
    return public.model_copy(update={"profile": profile_summary(profile)})


def vehicle_public(row: VehicleRow) -> VehiclePublic:
    return VehiclePublic.model_validate(row, from_attributes=True)


def job_public(job: Job) -> JobPublic:
    return JobPublic.model_validate(job, from_attributes=True)


def key_public(row: ApiKey) -> ApiKeyPublic:
    return ApiKeyPublic.model_validate(row, from_attributes=True)
