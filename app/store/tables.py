"""Database tables (SQLAlchemy 2).  Schema changes go through Alembic (``migrations/``), never
``create_all``.  Nothing is overwritten: a profile upload is a new version, a response set records
the grid it was computed on, blocks are written once per (set, speed node)."""

from __future__ import annotations

import secrets
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, validates

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


def new_id(prefix: str) -> str:
    return f"{prefix}_{secrets.token_hex(8)}"


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class BridgeRow(Base):
    __tablename__ = "bridges"

    id: Mapped[str] = mapped_column(String(40), primary_key=True, default=lambda: new_id("br"))
    name: Mapped[str] = mapped_column(String(200))
    # ``name.casefold()``, kept beside it (app.service.catalog) so a name search reads an index: a trigram
    # one on PostgreSQL (migration 0008)
    name_folded: Mapped[str] = mapped_column(String(200))
    span_m: Mapped[float] = mapped_column(Float)
    first_frequency_hz: Mapped[float | None] = mapped_column(Float, nullable=True)
    flexural_rigidity_n_m2: Mapped[float | None] = mapped_column(Float, nullable=True)
    mass_per_length_kg_m: Mapped[float] = mapped_column(Float)
    damping_ratio: Mapped[float] = mapped_column(Float)
    n_modes: Mapped[int] = mapped_column(Integer)
    # the road's speed band, km/h (both or neither): a precompute's default speed range
    speed_min_kmh: Mapped[float | None] = mapped_column(Float, nullable=True)
    speed_max_kmh: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    # the owner's inventory number (unique where given) and the deck's ends, WGS84 degrees (all
    # four or none): `bridges ahead` finds decks by an index on the start
    external_id: Mapped[str | None] = mapped_column(String(100), nullable=True, unique=True)
    start_lat: Mapped[float | None] = mapped_column(Float, nullable=True)
    start_lon: Mapped[float | None] = mapped_column(Float, nullable=True)
    end_lat: Mapped[float | None] = mapped_column(Float, nullable=True)
    end_lon: Mapped[float | None] = mapped_column(Float, nullable=True)
    road: Mapped[str | None] = mapped_column(String(200), nullable=True)

    __table_args__ = (
        Index("ix_bridges_start", "start_lat", "start_lon"),
        Index(
            "ix_bridges_name_folded",
            "name_folded",
            postgresql_using="gin",
            postgresql_ops={"name_folded": "gin_trgm_ops"},
        ),
    )

    @validates("name")
    def _fold_name(self, _key: str, name: str) -> str:
        self.name_folded = name.casefold()
        return name

    @property
    def speed_band_kmh(self) -> dict[str, float] | None:
        if self.speed_min_kmh is None or self.speed_max_kmh is None:
            return None
        return {"min": self.speed_min_kmh, "max": self.speed_max_kmh}

    @property
    def location(self) -> dict[str, object] | None:
        if self.start_lat is None:
            return None
        return {
            "start_lat": self.start_lat,
            "start_lon": self.start_lon,
            "end_lat": self.end_lat,
            "end_lon": self.end_lon,
            "road": self.road,
        }


class ProfileRow(Base):
    """One uploaded version of a bridge's road profile; the bridge's profile is its newest version."""

    __tablename__ = "road_profiles"
    __table_args__ = (UniqueConstraint("bridge_id", "version"),)

    id: Mapped[str] = mapped_column(String(40), primary_key=True, default=lambda: new_id("pr"))
    bridge_id: Mapped[str] = mapped_column(ForeignKey("bridges.id", ondelete="CASCADE"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    x0_m: Mapped[float] = mapped_column(Float)
    dx_m: Mapped[float] = mapped_column(Float)
    n_samples: Mapped[int] = mapped_column(Integer)
    # little-endian float64 elevations, metres, positive up
    elevation: Mapped[bytes] = mapped_column(LargeBinary)
    source: Mapped[str] = mapped_column(String(20))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    @property
    def end_m(self) -> float:
        """Position of the last sample, m."""
        return self.x0_m + self.dx_m * (self.n_samples - 1)


class VehicleRow(Base):
    """A preset (id = the preset's name) or a preset with parameters overridden."""

    __tablename__ = "vehicles"

    id: Mapped[str] = mapped_column(String(60), primary_key=True, default=lambda: new_id("veh"))
    name: Mapped[str] = mapped_column(String(200))
    preset: Mapped[str] = mapped_column(String(60))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    builtin: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class ResponseSetRecord(Base):
    """A response set: its grid and header; its blocks are rows of `response_blocks`."""

    __tablename__ = "response_sets"

    id: Mapped[str] = mapped_column(String(40), primary_key=True, default=lambda: new_id("rs"))
    bridge_id: Mapped[str] = mapped_column(ForeignKey("bridges.id", ondelete="CASCADE"), index=True)
    vehicle_id: Mapped[str] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"), index=True)
    grid: Mapped[dict[str, Any]] = mapped_column(JSON)
    # app.physics.response_codec.set_header as JSON: what decoding the blocks needs
    header: Mapped[str] = mapped_column(Text)
    model_fingerprint: Mapped[str] = mapped_column(String(64))
    n_blocks: Mapped[int] = mapped_column(Integer)
    complete: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    completed_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class ResponseBlockRecord(Base):
    """One speed node of a set, as `app.physics.response_codec.encode_block` bytes."""

    __tablename__ = "response_blocks"
    __table_args__ = (UniqueConstraint("set_id", "speed_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    set_id: Mapped[str] = mapped_column(ForeignKey("response_sets.id", ondelete="CASCADE"), index=True)
    speed_index: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    sha256: Mapped[str] = mapped_column(String(64))
    # SHA-256 of the block's file payload in a host's cache (app.store.blockstore): a mapped file is
    # checked against this, never against a digest the file carries.  NULL until a process has
    # made the file from ``data`` checked against ``sha256`` (rows stored before migration 0008)
    file_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class ProfileHistoryRecord(Base):
    """One speed node of a set summed over its columns for one stored profile: the (P, rows)
    float32 histories a query of that profile reads (app.store.histories).  Derived data, made again
    from ``block_sha256``'s block whenever it is missing, damaged or made from another block."""

    __tablename__ = "profile_histories"
    __table_args__ = (UniqueConstraint("set_id", "profile_id", "speed_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    set_id: Mapped[str] = mapped_column(ForeignKey("response_sets.id", ondelete="CASCADE"), index=True)
    profile_id: Mapped[str] = mapped_column(ForeignKey("road_profiles.id", ondelete="CASCADE"), index=True)
    speed_index: Mapped[int] = mapped_column(Integer)
    block_sha256: Mapped[str] = mapped_column(String(64))
    data: Mapped[bytes] = mapped_column(LargeBinary)
    sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Job(Base):
    """A precompute job.  ``request_key`` identifies what it computes: at most one queued or running
    job per key (a partial unique index), so a repeated request gets the existing job."""

    __tablename__ = "jobs"
    __table_args__ = (
        Index(
            "uq_jobs_active_request",
            "request_key",
            unique=True,
            sqlite_where=text("state IN ('queued', 'running')"),
            postgresql_where=text("state IN ('queued', 'running')"),
        ),
        Index("ix_jobs_state_created", "state", "created_at"),
        Index("ix_jobs_api_key_state", "api_key_id", "state"),
    )

    id: Mapped[str] = mapped_column(String(40), primary_key=True, default=lambda: new_id("job"))
    request_key: Mapped[str] = mapped_column(String(64))
    set_id: Mapped[str] = mapped_column(ForeignKey("response_sets.id", ondelete="CASCADE"), index=True)
    # queued, running, done, failed or cancelled
    state: Mapped[str] = mapped_column(String(10), default="queued")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    worker: Mapped[str | None] = mapped_column(String(200), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    # the key that queued it (None: the command line, the environment's admin key, or before 0008)
    api_key_id: Mapped[str | None] = mapped_column(String(40), nullable=True)


class ApiKey(Base):
    """An API key, stored as its SHA-256 (the key itself is shown once, at creation)."""

    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(40), primary_key=True, default=lambda: new_id("key"))
    name: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(10))
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(12))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    # updated when a process looks the key up, so at most every KEY_CACHE_S per process
    last_used_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    expires_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    # admin-role keys: `app.service.keys.issuer_of` the environment's admin key that created them
    issuer: Mapped[str | None] = mapped_column(String(16), nullable=True)


class CampaignRow(Base):
    """A bulk precompute: one job per bridge and vehicle, grouped (app.service.campaigns)."""

    __tablename__ = "campaigns"

    id: Mapped[str] = mapped_column(String(40), primary_key=True, default=lambda: new_id("cp"))
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    api_key_id: Mapped[str | None] = mapped_column(String(40), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class CampaignJobRow(Base):
    """A campaign's job for one bridge and vehicle (a job may serve several campaigns)."""

    __tablename__ = "campaign_jobs"
    __table_args__ = (UniqueConstraint("campaign_id", "bridge_id", "vehicle_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    campaign_id: Mapped[str] = mapped_column(ForeignKey("campaigns.id", ondelete="CASCADE"), index=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    bridge_id: Mapped[str] = mapped_column(String(40))
    vehicle_id: Mapped[str] = mapped_column(String(60))
