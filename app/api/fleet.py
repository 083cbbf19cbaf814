"""/v1/optimal-damping: a truck's upcoming bridges in one call.  Each item is answered as
the single call answers it (`app.api.compute.answer_one`), one after another in this request, so
a batch costs its items and one request's overhead; an item that fails is that item's error, with
the status and body the single call would have given, never the batch's."""

from __future__ import annotations

import re

from fastapi import APIRouter, Request
from pydantic import ValidationError
from sqlalchemy.exc import OperationalError

from app.api.compute import answer_one, query_tokens
from app.api.deps import ClientKey, SettingsDep
from app.api.errors import error_body, status_of
from app.api.limits import charge
from app.api.schemas import (
    BatchItemOut,
    ErrorOut,
    OptimalDampingBatchIn,
    OptimalDampingBatchOut,
    OptimalDampingIn,
)
from app.errors import Invalid, ServiceError
from app.formats.inputs import ID_PATTERN, error_field
from app.physics.response_codec import ResponseFormatError

router = APIRouter(prefix="/v1", tags=["compute"])
_ID = re.compile(ID_PATTERN)


@router.post(
    "/optimal-damping",
    response_model=OptimalDampingBatchOut,
    summary="The optimal damping for each of a truck's upcoming bridges, in one call",
    description="1 to 50 items, answered in order; each item's `status` is what "
    "`POST /v1/bridges/{id}/optimal-damping` would have answered (a missing set is that item's "
    "409, with the precompute that would cover it). The call counts as one request per item "
    "(a robust item as 10 per 5 km/h of its band, at least 10) against the key's rate limit.",
)
async def optimal_damping_batch(
    body: OptimalDampingBatchIn, request: Request, settings: SettingsDep, principal: ClientKey
) -> OptimalDampingBatchOut:
    tokens = sum(query_tokens(item.speed_uncertainty_kmh) for item in body.items)
    charge(request, tokens, f"a batch of {len(body.items)} items")
    out = []
    for i, item in enumerate(body.items):
        try:
            if not _ID.match(item.bridge_id):
                raise Invalid(f"items.{i}.bridge_id", "not an id as the API returns them")
            try:
                one = OptimalDampingIn.model_validate(
                    {
                        "vehicle_id": body.vehicle_id,
                        "speed_kmh": item.speed_kmh,
                        "speed_uncertainty_kmh": item.speed_uncertainty_kmh,
                    }
                )
            except ValidationError as exc:
                field, problem = error_field(exc)
                raise Invalid(f"items.{i}.{field}", problem) from None
            result = await answer_one(request, settings, principal, item.bridge_id, one)
            out.append(BatchItemOut(bridge_id=item.bridge_id, status=200, result=result))
        except (ServiceError, OperationalError, ResponseFormatError) as exc:
            body_of = error_body(exc)
            if body_of is None:
                raise
            out.append(
                BatchItemOut(bridge_id=item.bridge_id, status=status_of(exc), error=ErrorOut(**body_of))
            )
    return OptimalDampingBatchOut(items=out)
