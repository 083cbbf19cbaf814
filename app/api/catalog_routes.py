"""/v1/vehicles, /v1/jobs and /v1/api-keys."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response

from app.api.bridges import job_public
from app.api.deps import AdminKey, ClientKey, SessionDep, SettingsDep
from app.api.schemas import (
    ApiKeyCreate,
    ApiKeyCreated,
    ApiKeyPublic,
    JobPublic,
    Page,
    PathId,
    VehicleCreate,
    VehiclePublic,
)
from app.catalog import create_vehicle, get_vehicle, list_vehicles
from app.errors import Forbidden, Invalid, NotFound
from app.keys import create_key, list_keys, revoke_key
from app.models import Vehicle
from app.physics.presets import PRESETS
from app.precompute import get_job

router = APIRouter(tags=["catalog"])


def vehicle_public(v: Vehicle) -> VehiclePublic:
    return VehiclePublic(
        id=v.id,
        name=v.name,
        preset=v.preset,
        parameters=dict(v.parameters),
        builtin=v.builtin,
        created_at=v.created_at,
    )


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
        raise Invalid(f"body.preset: unknown preset {body.preset!r}; known: {', '.join(PRESETS)}")
    return vehicle_public(
        create_vehicle(session=session, name=body.name, preset=body.preset, parameters=body.parameters)
    )


@router.get("/v1/jobs/{job_id}", response_model=JobPublic, summary="A precompute job's state and progress")
def get_job_state(job_id: PathId, session: SessionDep, _: ClientKey) -> JobPublic:
    return job_public(get_job(session=session, job_id=job_id))


@router.get("/v1/api-keys", response_model=Page[ApiKeyPublic], summary="API keys (never the keys themselves)")
def get_keys(
    session: SessionDep,
    _: AdminKey,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> Page[ApiKeyPublic]:
    items, total = list_keys(session=session, limit=limit, offset=offset)
    return Page(
        items=[ApiKeyPublic.model_validate(k, from_attributes=True) for k in items],
        total=total,
        limit=limit,
        offset=offset,
    )


@router.post(
    "/v1/api-keys",
    status_code=201,
    response_model=ApiKeyCreated,
    summary="Create an API key",
    description="Admin-role keys can be created only with the environment's admin key "
    "(BFD_ADMIN_API_KEY), and stop working when it is rotated; client keys with any admin key.",
)
def post_key(
    body: ApiKeyCreate, session: SessionDep, settings: SettingsDep, principal: AdminKey
) -> ApiKeyCreated:
    if body.role == "admin" and not principal.is_root:
        raise Forbidden("body.role: admin-role keys are created only with the environment's admin key")
    record, key = create_key(
        session=session,
        name=body.name,
        role=body.role,
        issuer_admin_key=settings.admin_api_key if body.role == "admin" else None,
        expires_at=body.expiry(),
    )
    return ApiKeyCreated(key=key, **ApiKeyPublic.model_validate(record, from_attributes=True).model_dump())


@router.delete(
    "/v1/api-keys/{key_id}",
    status_code=204,
    summary="Revoke an API key",
    description="Refused (401) at once by this API process and within 10 s by every other one.",
)
def delete_key(key_id: PathId, request: Request, session: SessionDep, _: AdminKey) -> Response:
    if revoke_key(session=session, key_id=key_id) is None:
        raise NotFound(f"API key {key_id!r} not found")
    session.commit()  # stored before this process forgets it, so no lookup can bring it back
    request.app.state.keys.forget_key(key_id)
    return Response(status_code=204)
