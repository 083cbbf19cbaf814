"""The one place that converts between stored rows (app.models), the contract's shapes (app.inputs,
app.api.schemas) and physics objects.  Field lists are read off the classes, not written out: the
beam's parameters are its dataclass's fields (`app.physics.beam.Bridge.from_attributes`), the
public shapes are built from the rows' attributes."""

from __future__ import annotations

import numpy as np

from app.api.schemas import ApiKeyPublic, BridgePublic, JobPublic, ProfileSummary, VehiclePublic
from app.models import ApiKey, BridgeRow, Job, ProfileRow, VehicleRow
from app.physics.beam import Bridge
from app.physics.presets import build_vehicle
from app.physics.profile import RoadProfile
from app.physics.vehicle import VehicleModel


def beam(row: BridgeRow) -> Bridge:
    return Bridge.from_attributes(row)


def vehicle_model(row: VehicleRow) -> VehicleModel:
    return build_vehicle(row.preset, row.parameters)


def profile_physics(row: ProfileRow) -> RoadProfile:
    return RoadProfile(row.x0_m, row.dx_m, np.frombuffer(row.elevation, dtype="<f8"))


def profile_samples(profile: RoadProfile) -> bytes:
    """How a profile row stores its elevations: little-endian float64, metres, positive up."""
    return np.ascontiguousarray(profile.elevation_m, dtype="<f8").tobytes()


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
