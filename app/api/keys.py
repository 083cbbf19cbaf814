"""/v1/api-keys: list, create and revoke API keys (admin)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response

from app.api.deps import AdminKey, ClientKey, SessionDep, SettingsDep
from app.api.mapping import key_public
from app.api.schemas import ApiKeyCreate, ApiKeyCreated, ApiKeyPublic, Page, PathId, WhoAmI
from app.errors import Forbidden, NotFound
from app.service.keys import create_key, list_keys, revoke_key

router = APIRouter(tags=["keys"])


@router.get("/v1/me", response_model=WhoAmI, summary="The role of the key this request carries")
async def get_me(principal: ClientKey) -> WhoAmI:
    # what the console shows or hides; the endpoints still check every request themselves
    return WhoAmI(role=principal.role, key_id=principal.key_id, expires_at=principal.expires_at)  # type: ignore[arg-type]


@router.get("/v1/api-keys", response_model=Page[ApiKeyPublic], summary="API keys (never the keys themselves)")
def get_keys(
    session: SessionDep,
    _: AdminKey,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> Page[ApiKeyPublic]:
    items, total = list_keys(session=session, limit=limit, offset=offset)
    return Page(
        items=[key_public(k) for k in items],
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
    body: ApiKeyCreate, session: SessionDep, settings: SettingsDep, principal: AdminKey, response: Response
) -> ApiKeyCreated:
    response.headers["Cache-Control"] = "no-store"  # the answer holds the key: no cache keeps it
    if body.role == "admin" and not principal.is_root:
        raise Forbidden("body.role: admin-role keys are created only with the environment's admin key")
    record, key = create_key(
        session=session,
        name=body.name,
        role=body.role,
        issuer_admin_key=settings.admin_api_key if body.role == "admin" else None,
        expires_at=body.expiry(),
    )
    return ApiKeyCreated(key=key, **key_public(record).model_dump())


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
