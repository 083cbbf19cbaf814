"""The body of a file upload (a profile, an inventory): raw with its Content-Type, or as the one
file part of a multipart/form-data body, which generated clients send (a client
generated from /openapi.json cannot send a text/csv body).  The part's format comes from its
own Content-Type, or from its file name's extension when that type is generic."""

from __future__ import annotations

from pathlib import PurePath

from fastapi import Request
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from app.api.admission import ClientGone
from app.errors import Invalid

BY_EXTENSION = {
    ".csv": "text/csv",
    ".erd": "application/x-erd",
    ".json": "application/json",
    ".geojson": "application/geo+json",
}
GENERIC = {"", "application/octet-stream", "text/plain"}
MULTIPART_SCHEMA = {
    "schema": {
        "type": "object",
        "properties": {"file": {"type": "string", "format": "binary", "description": "the file"}},
        "required": ["file"],
    }
}


async def upload_body(request: Request) -> tuple[str, bytes]:
    """(content type, bytes) of the upload; a client that leaves mid-body is `ClientGone`."""
    content_type = request.headers.get("content-type", "")
    try:
        if content_type.split(";")[0].strip().lower() != "multipart/form-data":
            return content_type, await request.body()
        form = await request.form(max_files=1, max_fields=8)
    except ClientDisconnect:
        raise ClientGone() from None
    except StarletteHTTPException as exc:
        if exc.status_code != 400:  # the gate's 413 and 408, raised as the body arrives
            raise
        # a form Starlette cannot parse (too many parts, no boundary): its 400, our 422
        raise Invalid("body", f"not a usable multipart form: {exc.detail}") from None
    files = [v for v in form.values() if isinstance(v, UploadFile)]
    if not files:
        raise Invalid("body.file", "a multipart upload needs one file part (named file)")
    part = files[0]
    try:
        data = await part.read()
    finally:
        await form.close()
    kind = (part.content_type or "").split(";")[0].strip().lower()
    if kind in GENERIC:
        kind = BY_EXTENSION.get(PurePath(part.filename or "").suffix.lower(), kind)
    return kind, data
