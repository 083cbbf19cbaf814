"""/v1/bridges: bridges, their profile versions and their precompute jobs."""

from __future__ import annotations

import logging
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, BackgroundTasks, Depends, Query, Request, Response
from pydantic import ValidationError
from sqlalchemy.orm import Session

from app.api.admission import ReadTurn
from app.api.deps import AdminKey, ClientKey, LargeBody, SessionDep, SettingsDep, WeighsRows
from app.api.mapping import bridge_public, job_public, profile_summary
from app.api.pool import OffloadPool
from app.api.reads import bridges_page
from app.api.schemas import (
    BridgeAhead,
    BridgeCreate,
    BridgePublic,
    BridgesAhead,
    ErrorOut,
    ImportOut,
    JobPublic,
    Page,
    PathId,
    PrecomputeIn,
    ProfileSummary,
)
from app.api.uploads import MULTIPART_SCHEMA, upload_body
from app.errors import Invalid, UnsupportedMedia
from app.formats.bridge_files import COLUMNS, Record, parse_bridges
from app.formats.inputs import BridgeIn, BridgeLocation, ProfileIn, error_field
from app.formats.json_input import read_json
from app.formats.profile_files import parse_csv_profile, parse_erd_profile
from app.physics.profile import MAX_PROFILE_OFFSET_M, ProfileError, RoadProfile, check_extent
from app.service.catalog import (
    add_profile,
    create_bridge,
    current_profile,
    current_profiles,
    get_bridge,
)
from app.service.imports import import_bridges
from app.service.places import MAX_AHEAD_M, bridges_ahead, set_location
from app.service.precompute import PrecomputeBudget, precompute_grid, request_precompute, request_speeds
from app.service.queries import Caches, fill_histories
from app.settings import Settings
from app.store.db import within_session

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1/bridges", tags=["bridges"])
CONTENT_TYPES = {
    "application/json": "a Profile object",
    "text/csv": "two columns x (m), elevation (m); a header line is allowed",
    "application/x-erd": "a UMTRI ERD text file (first channel)",
}


@router.post(
    "",
    status_code=201,
    response_model=BridgePublic,
    summary="Add a bridge (and its first profile)",
    responses={409: {"model": ErrorOut, "description": "another bridge has this external_id"}},
)
def post_bridge(body: BridgeCreate, session: SessionDep, _: AdminKey) -> BridgePublic:
    bridge = create_bridge(session=session, data=BridgeIn(**body.model_dump(exclude={"profile"})))
    profile = None
    if body.profile is not None:
        profile = add_profile(session=session, bridge_id=bridge.id, profile=body.profile.raw(), source="json")
    return bridge_public(bridge, profile)


# a page of bridges costs a token of its key's budget per this many rows asked for (measured: a
# page of 500 with their profiles 41-100 ms, 13-35 plain queries: benchmarks/read_flood.py)
LIST_ROWS_PER_TOKEN = 25
PAGE_ROWS, MAX_PAGE_ROWS = 50, 500


@router.get(
    "",
    response_model=Page[BridgePublic],
    summary="List bridges",
    description=f"A page costs one request per {LIST_ROWS_PER_TOKEN} bridges asked for (`limit`) "
    "against the key's rate limit.",
    dependencies=[
        Depends(WeighsRows("limit", LIST_ROWS_PER_TOKEN, default=PAGE_ROWS, most=MAX_PAGE_ROWS)),
        ReadTurn,
    ],
)
async def get_bridges(
    request: Request,
    settings: SettingsDep,
    _: ClientKey,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE_ROWS)] = PAGE_ROWS,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    name: Annotated[
        str | None,
        Query(
            min_length=1,
            max_length=200,
            pattern=r"^[^\x00-\x1f\x7f]+$",  # as a name's; PostgreSQL's text cannot hold NUL
            description="only bridges whose name holds this, in any case",
        ),
    ] = None,
) -> Response:
    # read and written in the read process: made in a thread of this one, a page of 500 holds the
    # GIL ~45 ms, and one page after another took another key's query from p99 5.5 to 27 ms (9 in
    # the read process; benchmarks/read_flood.py)
    pool: OffloadPool = request.app.state.read_pool
    body = await pool.run(bridges_page, settings, limit, offset, name)
    return Response(body, media_type="application/json")


IMPORT_EXAMPLE_ROW = "NL-28-0142,A28 over the Vecht,10,10,17125,0.015,6,52.5126,6.0943,52.51269,6.0943,A28\n"
IMPORT_TYPES = {
    "text/csv": "one bridge a row, header " + ",".join(COLUMNS),
    "application/geo+json": "a FeatureCollection, a Feature per bridge: LineString geometry of the deck "
    "(start first), the other fields as properties",
}


def _upload_text(
    content_type: str, body: bytes, known: dict[str, str], also: set[str], what: str
) -> tuple[str, str]:
    """The upload's media type and its text: a type neither in ``known`` (the formats named in
    the 415) nor in ``also`` is refused, and so are bytes that are not UTF-8."""
    kind = content_type.split(";")[0].strip().lower()
    if kind not in known and kind not in also:
        raise UnsupportedMedia(
            f"Content-Type {kind!r} is not {what}; use one of "
            + "; ".join(f"{k} ({v})" for k, v in known.items())
        )
    try:
        return kind, body.decode("utf-8")
    except UnicodeDecodeError:
        raise Invalid("body", "must be UTF-8 text") from None


def _parse_import(content_type: str, body: bytes) -> list[Record]:
    kind, text = _upload_text(content_type, body, IMPORT_TYPES, {"application/json"}, "an inventory format")
    return parse_bridges(kind, text)


@router.post(
    ":import",
    response_model=ImportOut,
    summary="Import a bridge inventory (CSV or GeoJSON)",
    description="The body: raw `text/csv` (header "
    + ",".join(COLUMNS)
    + "; e.g. "
    + IMPORT_EXAMPLE_ROW.strip()
    + "), a GeoJSON FeatureCollection (`application/geo+json`), or either as the one file part of a "
    "multipart/form-data body (.csv, .geojson). "
    "Every record is validated first and every error reported with its row (CSV, "
    "counted from 1 after the header) or feature number; nothing is stored unless all pass, or "
    "with `partial=true` the valid ones. A record whose `external_id` is already a bridge's "
    "updates it (its physics only while it has no response set).",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/geo+json": {"schema": {"type": "object"}},
                "multipart/form-data": MULTIPART_SCHEMA,
            },
        }
    },
    responses={
        409: {
            "model": ErrorOut,
            "description": "another import added one of the file's new external_ids meanwhile",
        },
        422: {
            "model": ErrorOut,
            "description": "records failed; `errors` lists the first 100 with their numbers, "
            "`error_count` counts all",
        },
    },
    dependencies=[LargeBody],
)
async def import_inventory(
    request: Request,
    settings: SettingsDep,
    _: AdminKey,
    partial: Annotated[bool, Query(description="store the valid records and report the rest")] = False,
) -> ImportOut:
    content_type, body = await upload_body(request)
    records = None
    if len(body) > PARSE_IN_PROCESS_BYTES:  # as a profile upload: a large file in another process
        pool: OffloadPool = request.app.state.parse_pool
        records = await pool.run(_parse_import, content_type, body)

    def store(session: Session) -> ImportOut:
        found = import_bridges(
            session=session, records=records or _parse_import(content_type, body), partial=partial
        )
        return ImportOut(
            created=found.created, updated=found.updated, errors=found.errors, error_count=found.error_count
        )

    return await anyio.to_thread.run_sync(within_session, settings, store)


@router.get(
    "/ahead",
    response_model=BridgesAhead,
    summary="The bridges ahead of a truck",
    description="Bridges whose deck has a part within 30 m of the straight line from the truck's "
    "position along its heading, up to `distance_m` (at most 10 km), nearest first; `distance_m` "
    "of each is to the deck's nearer end. Only bridges with a location are found. At most `limit`, "
    f"which costs one request per {LIST_ROWS_PER_TOKEN} bridges against the key's rate limit, as a page.",
    dependencies=[
        Depends(WeighsRows("limit", LIST_ROWS_PER_TOKEN, default=PAGE_ROWS, most=MAX_PAGE_ROWS)),
        ReadTurn,
    ],
)
def get_ahead(
    session: SessionDep,
    _: ClientKey,
    lat: Annotated[
        float, Query(ge=-90, le=90, allow_inf_nan=False, description="WGS84 degrees", examples=[52.5])
    ],
    lon: Annotated[
        float, Query(ge=-180, le=180, allow_inf_nan=False, description="WGS84 degrees", examples=[6.09])
    ],
    heading_deg: Annotated[
        float, Query(ge=0, lt=360, allow_inf_nan=False, description="clockwise from north", examples=[0.0])
    ],
    distance_m: Annotated[
        float, Query(gt=0, le=MAX_AHEAD_M, allow_inf_nan=False, examples=[2000.0])
    ] = 2000.0,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE_ROWS)] = PAGE_ROWS,
) -> BridgesAhead:
    # one more than asked for says whether there are more (a dense inventory's 10 km corridor
    # returned every bridge in it, whatever their number, for one token)
    found = bridges_ahead(
        session=session, lat=lat, lon=lon, heading_deg=heading_deg, distance_m=distance_m, limit=limit + 1
    )
    more, found = len(found) > limit, found[:limit]
    profiles = current_profiles(session=session, bridge_ids=[a.bridge.id for a in found])
    return BridgesAhead(
        items=[
            BridgeAhead(
                bridge=bridge_public(a.bridge, profiles.get(a.bridge.id)),
                distance_m=round(a.distance_m, 1),
                along_deck=a.along_deck,
            )
            for a in found
        ],
        more=more,
    )


@router.put(
    "/{bridge_id}/location",
    response_model=BridgePublic,
    summary="Set or replace where the bridge is",
)
def put_location(bridge_id: PathId, body: BridgeLocation, session: SessionDep, _: AdminKey) -> BridgePublic:
    bridge = set_location(session=session, bridge_id=bridge_id, location=body)
    return bridge_public(bridge, current_profile(session=session, bridge_id=bridge_id))


@router.get("/{bridge_id}", response_model=BridgePublic, summary="One bridge", dependencies=[ReadTurn])
def get_one(bridge_id: PathId, session: SessionDep, _: ClientKey) -> BridgePublic:
    bridge = get_bridge(session=session, bridge_id=bridge_id)
    return bridge_public(bridge, current_profile(session=session, bridge_id=bridge_id))


# below this a body is parsed in a thread of the API process (~5 ms of JSON at most)
PARSE_IN_PROCESS_BYTES = 256 * 1024
TEXT_PARSERS = {
    "text/csv": (parse_csv_profile, "csv"),
    "application/x-erd": (parse_erd_profile, "erd"),
    "text/x-erd": (parse_erd_profile, "erd"),
}


def _parse_profile(content_type: str, body: bytes, x0_m: float | None = None) -> tuple[RoadProfile, str]:
    """The profile in the body; ``x0_m`` places an ERD file's first sample (ERD has no position
    of its own, and a profile at x = 0 would miss the approach every query needs)."""
    kind, text = _upload_text(content_type, body, CONTENT_TYPES, {""} | set(TEXT_PARSERS), "a profile format")
    if kind in ("application/json", ""):
        if x0_m is not None:
            raise Invalid("x0_m", "only for ERD uploads (CSV and JSON carry their own positions)")
        try:
            return ProfileIn.model_validate(read_json(text or "null")).raw(), "json"
        except ValidationError as exc:
            field, problem = error_field(exc)
            raise Invalid(f"body.{field}" if field else "body", problem) from None
    parse, source = TEXT_PARSERS[kind]
    if x0_m is not None and source != "erd":
        raise Invalid("x0_m", "only for ERD uploads (CSV and JSON carry their own positions)")
    try:
        profile = parse(text)
        if x0_m is not None:
            profile = RoadProfile(x0_m, profile.dx_m, profile.elevation_m)
        check_extent(profile.x0_m, profile.dx_m, profile.elevation_m.size)  # as ProfileIn does
    except (ProfileError, ValueError) as exc:
        raise Invalid("body", str(exc)) from None
    return profile, source


@router.put(
    "/{bridge_id}/profile",
    response_model=ProfileSummary,
    summary="Store a new version of the bridge's road profile",
    description="The body: a Profile as JSON; or a file as the one part of a multipart/form-data "
    "body (its format from the part's Content-Type or its name: .csv, .erd, .json); or, raw, "
    "`text/csv` (two columns x (m), elevation (m); a header line is allowed, e.g. "
    "`x_m,elevation_m\\n-50.0,0.0\\n-49.9,0.0003`) or `application/x-erd` (a UMTRI ERD file, "
    "first channel; `x0_m` places its first sample). The raw text types are not in the "
    "request body's schema so that generated clients, which cannot send them, see none.",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/ProfileIn"}},
                "multipart/form-data": MULTIPART_SCHEMA,
            },
        }
    },
    dependencies=[LargeBody],
)
async def put_profile(
    bridge_id: PathId,
    request: Request,
    background: BackgroundTasks,
    settings: SettingsDep,
    _: AdminKey,
    x0_m: Annotated[
        float | None,
        Query(
            ge=-MAX_PROFILE_OFFSET_M,
            le=MAX_PROFILE_OFFSET_M,
            allow_inf_nan=False,
            description="ERD uploads: x of the file's first sample, m from the deck's start "
            "(negative on the approach); default 0",
        ),
    ] = None,
) -> ProfileSummary:
    # the only route with bodies up to BFD_MAX_BODY_BYTES: read here, parsed in another process
    # (app.api.pool) when large, and stored from a thread, so a 32 MiB upload never holds the
    # event loop up; a small one is parsed in the thread (a few ms, less than the hand-over)
    # the admin who gives up mid-upload: nothing to answer, nothing stored (ClientGone)
    content_type, body = await upload_body(request)
    parsed = None
    if len(body) > PARSE_IN_PROCESS_BYTES:
        pool: OffloadPool = request.app.state.parse_pool
        parsed = await pool.run(_parse_profile, content_type, body, x0_m)

    def store(session: Session) -> ProfileSummary:
        profile, source = parsed or _parse_profile(content_type, body, x0_m)
        record = add_profile(session=session, bridge_id=bridge_id, profile=profile, source=source)
        return profile_summary(record)  # type: ignore[return-value]

    stored = await anyio.to_thread.run_sync(within_session, settings, store)
    caches = request.app.state.caches
    caches.forget_profile(bridge_id)
    # the new version's histories, after the answer: its first queries then read no block
    background.add_task(_fill_histories, settings, caches, bridge_id)
    return stored


def _fill_histories(settings: Settings, caches: Caches, bridge_id: str) -> None:
    try:
        made = within_session(settings, lambda session: fill_histories(caches, session, bridge_id))
        log.info("bridge %s: histories of its new profile made for %d speed nodes", bridge_id, made)
    except Exception:  # derived data: the queries make what is missing
        log.warning("bridge %s: histories of its new profile not made", bridge_id, exc_info=True)


@router.post(
    "/{bridge_id}/precompute",
    status_code=202,
    response_model=JobPublic,
    summary="Queue the response set of a bridge and vehicle",
    description="Returns the existing job when one for the same set is queued, running or done. "
    "A new job counts against the queue's bounds: BFD_JOB_QUEUE_PER_KEY queued jobs per key (429), "
    "BFD_JOB_QUEUE for all keys together (503).",
    responses={
        429: {"model": ErrorOut, "description": "the key has as many jobs queued as it may"},
        503: {"model": ErrorOut, "description": "all keys together have as many jobs queued as they may"},
    },
)
def post_precompute(
    bridge_id: PathId,
    body: PrecomputeIn,
    session: SessionDep,
    settings: SettingsDep,
    key: AdminKey,
    response: Response,
) -> JobPublic:
    asked = (body.speed_kmh.min, body.speed_kmh.max) if body.speed_kmh is not None else None
    grid = precompute_grid(
        speed_kmh=request_speeds(get_bridge(session=session, bridge_id=bridge_id), asked),
        damping_kns_m=(body.damping_kns_m.min, body.damping_kns_m.max),
        approach_m=body.approach_m,
        n_speeds=body.n_speeds,
    )
    job = request_precompute(
        session=session,
        bridge_id=bridge_id,
        vehicle_id=body.vehicle_id,
        grid=grid,
        budget=PrecomputeBudget.from_settings(settings),
        api_key_id=key.key_id,
    )
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return job_public(job)
