"""Request and response bodies of the HTTP API (names fixed by ../shared/api-contract.md; fields
added, never renamed).  Separate from the tables in app.store.tables."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any, Generic, Literal, TypeVar

from fastapi import Path
from pydantic import AliasChoices, BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from app.formats.inputs import (
    ID_PATTERN,
    Body,
    BridgeIn,
    BridgeLocation,
    Identifier,
    Name,
    ProfileIn,
    Range,
    Speed,
    SpeedRange,
    StructureIn,
)

T = TypeVar("T")
PathId = Annotated[str, Path(pattern=ID_PATTERN, description="an id as the API returned it")]


def _utc(value: Any) -> Any:
    # SQLite hands back naive datetimes (stored as UTC); PostgreSQL aware ones: show both the same
    if isinstance(value, datetime) and value.tzinfo is None:
        return value.replace(tzinfo=UTC)
    return value


Timestamp = Annotated[datetime, BeforeValidator(_utc)]
# the speeds a truck crosses a bridge at; below 10 km/h a full simulation takes minutes
Damping = Annotated[float, Field(ge=0.5, le=200, allow_inf_nan=False)]


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int = Field(description="number of items over all pages")
    limit: int
    offset: int


# fields of a bridge as built (`bfd simulate` takes them) that the service cannot store yet
NOT_YET_STORED = tuple(sorted(set(StructureIn.model_fields) - set(BridgeIn.model_fields)))


class BridgeCreate(BridgeIn):
    """A bridge, optionally with its first road profile."""

    profile: ProfileIn | None = None

    @model_validator(mode="before")
    @classmethod
    def _not_a_structure_yet(cls, data: Any) -> Any:
        if isinstance(data, dict) and (given := [k for k in NOT_YET_STORED if k in data]):
            raise ValueError(
                f"{', '.join(given)}: a bridge as built (spans_m, supports, effects) is not stored by the "
                "service yet (bfd simulate takes it); give one simply supported span_m"
            )
        return data

    model_config = ConfigDict(
        extra="forbid",
        strict=True,  # JSON true is not a number, "5" is not a float
        json_schema_extra={
            "examples": [
                {
                    "name": "A12 over the Vecht",
                    "span_m": 10.0,
                    "first_frequency_hz": 10.0,
                    "mass_per_length_kg_m": 17125.0,
                    "damping_ratio": 0.015,
                    "n_modes": 6,
                    "external_id": "NL-28-0142",
                    "location": {
                        "start_lat": 52.51260,
                        "start_lon": 6.09430,
                        "end_lat": 52.51269,
                        "end_lon": 6.09430,
                        "road": "A28",
                    },
                }
            ]
        },
    )


class ProfileSummary(BaseModel):
    version: int
    x0_m: float
    dx_m: float
    n_samples: int
    end_m: float
    source: str
    created_at: Timestamp


class BridgePublic(BaseModel):
    id: str
    name: str
    span_m: float
    first_frequency_hz: float | None
    flexural_rigidity_n_m2: float | None
    mass_per_length_kg_m: float
    damping_ratio: float
    n_modes: int
    speed_band_kmh: SpeedRange | None = Field(
        None,
        description="the road's speed band (e.g. its posted limit), the default speed range of a precompute",
    )
    created_at: Timestamp
    profile: ProfileSummary | None = Field(None, description="the newest stored profile version, if any")
    external_id: str | None = Field(None, description="the owner's inventory number")
    location: BridgeLocation | None = Field(None, description="the deck's ends (WGS84) and its road")


class BridgeAhead(BaseModel):
    bridge: BridgePublic
    distance_m: float = Field(description="from the truck to the deck's nearer end (great circle)")
    along_deck: bool = Field(
        description="the heading runs from the deck's start to its end (the direction of travel "
        "its response sets assume), within 90 degrees"
    )


class BridgesAhead(BaseModel):
    items: list[BridgeAhead] = Field(description="nearest first, at most `limit`")
    more: bool = Field(False, description="more bridges lie ahead within distance_m than limit")


class VehicleCreate(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,  # JSON true is not a number, "5" is not a float
        json_schema_extra={
            "examples": [{"name": "light van", "preset": "sprung-mass", "parameters": {"mass_kg": 3500.0}}]
        },
    )

    name: Name
    preset: str = Field(description="a preset id from GET /v1/vehicles (builtin items)")
    parameters: dict[str, Annotated[float, Field(allow_inf_nan=False)]] = Field(default_factory=dict)


class VehiclePublic(BaseModel):
    id: str
    name: str
    preset: str
    parameters: dict[str, float]
    builtin: bool
    created_at: Timestamp


class DampingRange(Range):
    min: Damping
    max: Damping


class PrecomputeIn(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,  # JSON true is not a number, "5" is not a float
        json_schema_extra={
            "examples": [
                {
                    "vehicle_id": "harris2007-5axle",
                    "speed_kmh": {"min": 60, "max": 120},
                    "damping_kns_m": {"min": 5, "max": 45},
                    "approach_m": 50,
                }
            ]
        },
    )

    vehicle_id: Identifier = Field(examples=["harris2007-5axle"])
    speed_kmh: SpeedRange | None = Field(
        None, description="default: the bridge's speed_band_kmh, else 60-120 km/h"
    )
    damping_kns_m: DampingRange = Field(default_factory=lambda: DampingRange(min=5.0, max=45.0))
    approach_m: float = Field(50.0, ge=0, le=1000, allow_inf_nan=False)
    n_speeds: int | None = Field(
        None, ge=2, le=400, description="speed nodes; default: as dense as the default grid (1.16 % apart)"
    )


class JobPublic(BaseModel):
    # built from a job row: its id and set_id under the contract's names
    job_id: str = Field(validation_alias=AliasChoices("job_id", "id"))
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float = Field(ge=0, le=1)
    attempts: int
    error: str | None
    response_set_id: str = Field(validation_alias=AliasChoices("response_set_id", "set_id"))
    created_at: Timestamp
    started_at: Timestamp | None
    finished_at: Timestamp | None


class OptimalDampingIn(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,  # JSON true is not a number, "5" is not a float
        json_schema_extra={"examples": [{"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4}]},
    )

    vehicle_id: Identifier
    speed_kmh: Speed
    profile: ProfileIn | None = Field(None, description="default: the bridge's newest stored profile")
    speed_uncertainty_kmh: float = Field(
        0.0, ge=0, le=50, allow_inf_nan=False, description="> 0: minimise the worst DAE over speed +/- this"
    )
    passive_damping_kns_m: Damping = 10.0


class DaeCurve(BaseModel):
    damping_kns_m: list[float]
    dae: list[float]


class OptimalDampingOut(BaseModel):
    damping_kns_m: float = Field(description="c_hat, the damping that minimises the DAE")
    dae: float = Field(description="DAE at c_hat")
    passive_damping_kns_m: float
    dae_passive: float
    speed_kmh: float
    speed_band_kmh: tuple[float, float] | None
    at_bound: Literal["lower", "upper"] | None = Field(
        description="the optimum is at the end of the precomputed damping range"
    )
    peak_in_window: bool
    curve: DaeCurve
    response_set_id: str
    profile_version: int | None = Field(
        description="the stored profile version used; null for a sent profile"
    )


class VerifyIn(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,  # JSON true is not a number, "5" is not a float
        json_schema_extra={
            "examples": [
                {"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4, "damping_kns_m": [5, 10, 20, 45]}
            ]
        },
    )

    vehicle_id: Identifier
    speed_kmh: Speed
    profile: ProfileIn | None = None
    damping_kns_m: list[Damping] | None = Field(
        None, min_length=1, max_length=41, description="default: 5 to 45 kNs/m every 5"
    )


class VerifyResult(BaseModel):
    damping_kns_m: float
    daf: float
    dae: float | None = Field(description="null when no finished precompute covers the request")


class VerifyOptimum(BaseModel):
    damping_kns_m: float
    daf: float


class VerifyOut(BaseModel):
    results: list[VerifyResult]
    optimum: VerifyOptimum = Field(
        description="the best full-simulation DAF, refined between the sweep's points"
    )
    m0_nm: float
    speed_kmh: float
    response_set_id: str | None
    profile_version: int | None


MAX_KEY_TTL_S = 10 * 365 * 86400


def _rfc3339_text(value: Any) -> Any:
    # pydantic would also take Unix times, as numbers or as digit strings
    if not isinstance(value, str) or not re.match(r"\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}", value):
        raise ValueError("expires_at must be an RFC 3339 date and time, e.g. 2027-01-31T00:00:00Z")
    return value


class ApiKeyCreate(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"name": "fleet-backend", "role": "client", "ttl_s": 7776000}]},
    )

    name: Name = "client"
    role: Literal["client", "admin"] = Field(
        "client", description="admin-role keys are made only with the environment's admin key"
    )
    # not strict (a JSON body holds the time as a string), but a string: no Unix timestamps
    expires_at: Annotated[datetime, BeforeValidator(_rfc3339_text)] | None = Field(
        None, strict=False, description="RFC 3339 with a time zone, in the future, at most 10 years ahead"
    )
    ttl_s: int | None = Field(None, ge=60, le=MAX_KEY_TTL_S, description="expires this long from now")

    @model_validator(mode="after")
    def _one_expiry(self) -> ApiKeyCreate:
        if self.expires_at is not None and self.ttl_s is not None:
            raise ValueError("give expires_at or ttl_s, not both")
        if self.expires_at is not None:
            if self.expires_at.tzinfo is None:
                raise ValueError("expires_at must carry a time zone, e.g. 2027-01-31T00:00:00Z")
            now = datetime.now(UTC)
            if self.expires_at <= now:
                raise ValueError(f"expires_at must be in the future, got {self.expires_at.isoformat()}")
            if self.expires_at > now + timedelta(seconds=MAX_KEY_TTL_S):
                raise ValueError(
                    f"expires_at must be at most 10 years ahead, got {self.expires_at.isoformat()}"
                )
        return self

    def expiry(self) -> datetime | None:
        """In UTC: SQLite keeps no offset, so a time stored with one would move by it."""
        if self.ttl_s is not None:
            return datetime.now(UTC) + timedelta(seconds=self.ttl_s)
        return None if self.expires_at is None else self.expires_at.astimezone(UTC)


class ApiKeyPublic(BaseModel):
    """A key's record: never the key or its hash."""

    id: str
    name: str
    role: str
    prefix: str = Field(description="the key's first characters, to recognise it")
    created_at: Timestamp
    last_used_at: Timestamp | None = Field(description="updated at most every 10 s per API process")
    expires_at: Timestamp | None
    revoked_at: Timestamp | None


class ApiKeyCreated(ApiKeyPublic):
    key: str = Field(description="shown once; only its hash is stored")


class ErrorOut(BaseModel):
    detail: str
    errors: list[dict[str, Any]] | None = None
    precompute: dict[str, Any] | None = Field(None, description="on 409: the request that would cover this")
    error_count: int | None = Field(
        None, description="an import's 422: how many errors in all (`errors` lists the first 100)"
    )
    external_id: str | None = Field(
        None, description="an import's 409: the external_id another import added at the same time"
    )


class HealthOut(BaseModel):
    status: Literal["ok", "degraded"]
    database: Literal["ok", "unreachable"]


class BlockStoreOut(BaseModel):
    pid: int = Field(description="the API process that answered")
    directory: str | None = Field(
        description="the host's trusted block-cache directory; null when none could be trusted "
        "(the process then keeps the blocks it reads in its memory; its log says why)"
    )
    max_bytes: int = Field(description="BFD_CACHE_BYTES: the directory's bound, and each process's mappings'")
    directory_bytes: int = Field(description="the block files on this host now, all processes together")
    mapped_bytes: int = Field(description="the blocks this process maps now")
    counts: dict[str, int] = Field(
        description="since this process started: db_blocks read from the database, files_mapped, "
        "files_replaced (damaged or foreign, made again), files_evicted, headers read, waits for a "
        "block another request was loading"
    )
    history_bytes: int = Field(
        0, description="the stored profiles' histories this process keeps now (BFD_HISTORY_BYTES bounds it)"
    )
    history_counts: dict[str, int] = Field(
        default_factory=dict,
        description="since this process started, speed nodes of stored profiles' histories: hits "
        "(kept here), db_rows (read from the database), computed (made from their blocks and "
        "stored), replaced (a stored row refused: damaged or made from another block)",
    )


MAX_BATCH_ITEMS = 50


class BatchItemIn(Body):
    """One bridge of a batch: its values are checked per item (a bad one is that item's 422)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    bridge_id: str = Field(max_length=200, examples=["br_0123456789abcdef"])
    speed_kmh: float = Field(allow_inf_nan=False, examples=[83.4])
    speed_uncertainty_kmh: float = Field(0.0, allow_inf_nan=False)


class OptimalDampingBatchIn(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "vehicle_id": "harris2007-5axle",
                    "items": [
                        {"bridge_id": "br_0123456789abcdef", "speed_kmh": 83.4},
                        {"bridge_id": "br_fedcba9876543210", "speed_kmh": 71.0, "speed_uncertainty_kmh": 3.0},
                    ],
                }
            ]
        },
    )

    vehicle_id: Identifier
    items: list[BatchItemIn] = Field(min_length=1, max_length=MAX_BATCH_ITEMS)


class BatchItemOut(BaseModel):
    bridge_id: str
    status: int = Field(description="200, or the status the single call would have answered", examples=[200])
    result: OptimalDampingOut | None = Field(default=None, description="on 200: the single call's answer")
    error: ErrorOut | None = Field(default=None, description="otherwise: the single call's error body")


class OptimalDampingBatchOut(BaseModel):
    items: list[BatchItemOut] = Field(description="one per item asked, in order")


class ImportOut(BaseModel):
    created: int
    updated: int
    errors: list[dict[str, Any]] = Field(
        description="with partial=true, the records not stored: {row or feature, field, detail}; the "
        "first 100 errors"
    )
    error_count: int = Field(0, description="the errors in all, of which `errors` lists the first 100")


class CampaignIn(Body):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"vehicle_ids": ["harris2007-5axle"], "all_bridges": True}]},
    )

    vehicle_ids: list[Identifier] = Field(min_length=1, max_length=20)
    bridge_ids: list[Identifier] | None = Field(None, min_length=1, max_length=10_000)
    all_bridges: bool = False
    speed_kmh: SpeedRange | None = Field(
        None, description="default: each bridge's speed_band_kmh, else 60-120 km/h"
    )
    damping_kns_m: DampingRange = Field(default_factory=lambda: DampingRange(min=5.0, max=45.0))
    approach_m: float = Field(50.0, ge=0, le=1000, allow_inf_nan=False)
    n_speeds: int | None = Field(None, ge=2, le=400)

    @model_validator(mode="after")
    def _which_bridges(self) -> CampaignIn:
        if (self.bridge_ids is None) == (not self.all_bridges):
            raise ValueError("give bridge_ids or all_bridges: true, not both")
        return self


class CampaignCreated(BaseModel):
    campaign_id: str
    jobs: int = Field(description="one per bridge and vehicle (existing jobs reused)")


class CampaignJobs(BaseModel):
    queued: int
    running: int
    done: int
    failed: int
    cancelled: int


class FailedJob(BaseModel):
    job_id: str
    bridge_id: str
    vehicle_id: str
    error: str | None


class CampaignOut(BaseModel):
    campaign_id: str
    state: Literal["queued", "running", "done", "failed", "cancelled"] = Field(
        description="done: every job done; failed: every job finished and some failed; cancelled: "
        "every job finished and some were cancelled"
    )
    progress: float = Field(description="0..1, the jobs' mean (a finished or cancelled job counts 1)")
    jobs: CampaignJobs
    failed_jobs: list[FailedJob] = Field(
        description="the first 100 failed jobs; `jobs.failed` counts them all"
    )


class ProfileVersions(BaseModel):
    items: list[ProfileSummary] = Field(description="every stored version, newest first")


class ProfileData(ProfileSummary):
    """One stored version with its samples: the contract's Profile fields and the summary's."""

    elevation_m: list[float] = Field(description="elevation (m, up positive) at x0_m + k * dx_m")


class ProfileOutline(BaseModel):
    """A stored version drawn in at most ``points`` samples: each stretch's lowest and highest."""

    version: int
    x0_m: float
    end_m: float
    n_samples: int = Field(description="the version's own samples")
    x_m: list[float] = Field(description="where the outline's samples lie, increasing")
    elevation_m: list[float]


class SetJob(BaseModel):
    job_id: str
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float
    error: str | None


class ResponseSetPublic(BaseModel):
    id: str
    vehicle_id: str
    speed_kmh: tuple[float, float] = Field(description="the speed nodes' range (min, max)")
    n_speeds: int
    damping_kns_m: tuple[float, float] = Field(description="the damping nodes' range (min, max)")
    n_dampings: int
    approach_m: float
    complete: bool = Field(description="every block stored: queries may use it")
    n_blocks: int
    blocks_stored: int
    stored_bytes: int = Field(description="the stored blocks' bytes in the database")
    created_at: Timestamp
    completed_at: Timestamp | None
    job: SetJob | None = Field(description="the newest job computing the set")


class ResponseSets(BaseModel):
    items: list[ResponseSetPublic] = Field(description="newest first")


class WhoAmI(BaseModel):
    role: Literal["admin", "client"]
    key_id: str | None = Field(description="None: the environment's admin key (BFD_ADMIN_API_KEY)")
    expires_at: Timestamp | None
