"""/v1/vehicles: the presets and presets with parameters set."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from app.api.deps import AdminKey, ClientKey, SessionDep
from app.api.mapping import vehicle_public
from app.api.schemas import Page, PathId, VehicleCreate, VehiclePublic
from app.errors import Invalid
from app.physics.presets import PRESETS
from app.service.catalog import create_vehicle, get_vehicle, list_vehicles

router = APIRouter(tags=["vehicles"])


@router.get("/v1/vehicles", response_model=Page[VehiclePublic], summary="Presets and custom vehicles")
def get_vehicles(
    session: SessionDep,
    _: ClientKey,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> Page[VehiclePublic]:
    items, total = list_vehicles(session=session, limit=limit, offset=offset)
    return Page(items=[vehicle_public(v) for v in items], total=total, limit=limit, offset=offset)


@router.get("/v1/vehicles/{vehicle_id}", response_model=VehiclePublic, summary="One vehicle")
def get_one_vehicle(vehicle_id: PathId, session: SessionDep, _: ClientKey) -> VehiclePublic:
    return vehicle_public(get_vehicle(session=session, vehicle_id=vehicle_id))


@router.post(
    "/v1/vehicles", status_code=201, response_model=VehiclePublic, summary="A preset with parameters set"
)
def post_vehicle(body: VehicleCreate, session: SessionDep, _: AdminKey) -> VehiclePublic:
    if body.preset not in PRESETS:
        raise Invalid("body.preset", f"unknown preset {body.preset!r}; known: {', '.join(PRESETS)}")
    return vehicle_public(
        create_vehicle(session=session, name=body.name, preset=body.preset, parameters=body.parameters)
    )
