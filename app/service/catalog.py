"""Bridges, their road-profile versions, and vehicles: service functions shared by the API and
the workers (keyword-only session; the caller's unit of work commits)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer

from app.errors import Conflict, Invalid, NotFound
from app.formats.inputs import BridgeIn, BridgeLocation
from app.physics.beam import BridgeError
from app.physics.presets import PRESET_DESCRIPTIONS, PRESETS, build_vehicle
from app.physics.profile import RoadProfile
from app.physics.vehicle import VehicleError
from app.store.rows import profile_samples
from app.store.tables import BridgeRow, ProfileRow, VehicleRow


def create_bridge(*, session: Session, data: BridgeIn) -> BridgeRow:
    try:
        data.to_physics()
    except BridgeError as exc:
        raise Invalid("body", str(exc)) from None
    if data.location is not None and (problem := data.location.span_problem(data.span_m)) is not None:
        raise Invalid("body.location", problem)
    if data.external_id is not None:
        _external_id_free(session, data.external_id)
    band = data.speed_band_kmh
    bridge = BridgeRow(
        **data.model_dump(exclude={"speed_band_kmh", "location"}),
        **location_columns(data.location),
        speed_min_kmh=band.min if band else None,
        speed_max_kmh=band.max if band else None,
    )
    session.add(bridge)
    try:
        session.flush()
    except IntegrityError:  # a concurrent twin's insert won: the unique index decides (the
        # caller's unit of work rolls back)
        if data.external_id is None:
            raise
        raise _taken(data.external_id, None) from None
    return bridge


def location_columns(location: BridgeLocation | None) -> dict[str, Any]:
    names = ("start_lat", "start_lon", "end_lat", "end_lon", "road")
    if location is None:
        return dict.fromkeys(names)
    return {n: getattr(location, n) for n in names}


def _external_id_free(session: Session, external_id: str) -> None:
    holder = session.scalar(select(BridgeRow.id).where(BridgeRow.external_id == external_id))
    if holder is not None:
        raise _taken(external_id, holder)


def _taken(external_id: str, holder: str | None) -> Conflict:
    who = f"bridge {holder}" if holder else "another bridge"
    return Conflict(f"body.external_id: {external_id!r} is already {who}'s; external ids are unique")


def get_bridge(*, session: Session, bridge_id: str) -> BridgeRow:
    bridge = session.get(BridgeRow, bridge_id)
    if bridge is None:
        raise NotFound(f"bridge {bridge_id!r} not found")
    return bridge


def list_bridges(
    *, session: Session, limit: int, offset: int, name: str | None = None
) -> tuple[list[BridgeRow], int]:
    """A page of bridges, oldest first; ``name``: only those whose name holds it, in any case
    (``%`` and ``_`` in it are plain characters, not patterns; case folded by Python's
    ``str.casefold`` on both sides: the stored side is ``name_folded``, indexed, a trigram index on
    PostgreSQL)."""
    where = []
    if name:
        folded = name.casefold()
        escaped = folded.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
        where.append(BridgeRow.name_folded.like(f"%{escaped}%", escape="\\"))
    total = session.scalar(select(func.count()).select_from(BridgeRow).where(*where)) or 0
    items = session.scalars(
        select(BridgeRow)
        .where(*where)
        .order_by(BridgeRow.created_at, BridgeRow.id)
        .limit(limit)
        .offset(offset)
    )
    return list(items), total


def add_profile(*, session: Session, bridge_id: str, profile: RoadProfile, source: str) -> ProfileRow:
    """A new version of the bridge's profile (nothing is overwritten).  Uploads to one bridge run
    one after another (`_lock_bridge`): at the same time they would read the same newest version
    and collide on the unique (bridge_id, version)."""
    _lock_bridge(session, bridge_id)
    latest = session.scalar(select(func.max(ProfileRow.version)).where(ProfileRow.bridge_id == bridge_id))
    record = ProfileRow(
        bridge_id=bridge_id,
        version=(latest or 0) + 1,
        x0_m=profile.x0_m,
        dx_m=profile.dx_m,
        n_samples=int(profile.elevation_m.size),
        elevation=profile_samples(profile),
        source=source,
    )
    session.add(record)
    session.flush()
    return record


def _lock_bridge(session: Session, bridge_id: str) -> None:
    """Hold the bridge's row until the transaction ends (NotFound if there is none).

    A no-op UPDATE rather than SELECT ... FOR UPDATE: on PostgreSQL it locks the row (FOR NO KEY
    UPDATE, so inserts that refer to the bridge go on), and on SQLite, which has no row locks, it
    takes the database's write lock before this transaction reads anything.  That order matters:
    a SQLite transaction that has read cannot wait for the write lock (it gets "database is
    locked" at once), one that has not waits up to the busy timeout.
    """
    locked = session.execute(
        update(BridgeRow)
        .where(BridgeRow.id == bridge_id)
        .values(name=BridgeRow.name)
        .execution_options(synchronize_session=False)
    )
    if locked.rowcount != 1:  # type: ignore[attr-defined]
        raise NotFound(f"bridge {bridge_id!r} not found")


def current_profile(*, session: Session, bridge_id: str) -> ProfileRow | None:
    """The newest version's summary columns: its samples (up to 8 MB) are not loaded."""
    return session.scalars(
        select(ProfileRow)
        .options(defer(ProfileRow.elevation))
        .where(ProfileRow.bridge_id == bridge_id)
        .order_by(ProfileRow.version.desc())
        .limit(1)
    ).first()


def current_profiles(*, session: Session, bridge_ids: list[str]) -> dict[str, ProfileRow]:
    """`current_profile` of each bridge (those with a profile), in one query."""
    if not bridge_ids:
        return {}
    newest = (
        select(ProfileRow.bridge_id, func.max(ProfileRow.version).label("version"))
        .where(ProfileRow.bridge_id.in_(bridge_ids))
        .group_by(ProfileRow.bridge_id)
        .subquery()
    )
    records = session.scalars(
        select(ProfileRow)
        .options(defer(ProfileRow.elevation))
        .join(
            newest,
            (ProfileRow.bridge_id == newest.c.bridge_id) & (ProfileRow.version == newest.c.version),
        )
    )
    return {r.bridge_id: r for r in records}


def current_profile_ref(*, session: Session, bridge_id: str) -> tuple[str, int] | None:
    """(id, version) of the newest profile, without its samples: profile rows never change, so a
    caller may cache the samples by id."""
    row = session.execute(
        select(ProfileRow.id, ProfileRow.version)
        .where(ProfileRow.bridge_id == bridge_id)
        .order_by(ProfileRow.version.desc())
        .limit(1)
    ).first()
    return None if row is None else (row[0], row[1])


def profile_versions(*, session: Session, bridge_id: str) -> list[ProfileRow]:
    """Every stored version of the bridge's profile, newest first, without their samples."""
    get_bridge(session=session, bridge_id=bridge_id)
    return list(
        session.scalars(
            select(ProfileRow)
            .options(defer(ProfileRow.elevation))
            .where(ProfileRow.bridge_id == bridge_id)
            .order_by(ProfileRow.version.desc())
        )
    )


def profile_version(*, session: Session, bridge_id: str, version: int) -> ProfileRow:
    """One stored version; its samples (up to 8 MB) are read when ``elevation`` is first used."""
    record = session.scalars(
        select(ProfileRow)
        .options(defer(ProfileRow.elevation))
        .where(ProfileRow.bridge_id == bridge_id, ProfileRow.version == version)
    ).first()
    if record is None:
        get_bridge(session=session, bridge_id=bridge_id)  # an unknown bridge says so first
        raise NotFound(f"bridge {bridge_id!r} has no profile version {version}")
    return record


def get_profile(*, session: Session, profile_id: str) -> ProfileRow:
    record = session.get(ProfileRow, profile_id)
    if record is None:
        raise NotFound(f"profile {profile_id!r} not found")
    return record


def ensure_presets(*, session: Session) -> None:
    """Every preset is a vehicle whose id is the preset's name."""
    have = set(session.scalars(select(VehicleRow.id).where(VehicleRow.builtin)))
    for name in PRESETS:
        if name not in have:
            session.add(
                VehicleRow(id=name, name=PRESET_DESCRIPTIONS.get(name, name), preset=name, builtin=True)
            )
    session.flush()


def create_vehicle(*, session: Session, name: str, preset: str, parameters: dict[str, Any]) -> VehicleRow:
    try:
        build_vehicle(preset, parameters)
    except VehicleError as exc:
        raise Invalid("body", str(exc)) from None
    vehicle = VehicleRow(name=name, preset=preset, parameters=dict(parameters), builtin=False)
    session.add(vehicle)
    session.flush()
    return vehicle


def get_vehicle(*, session: Session, vehicle_id: str) -> VehicleRow:
    vehicle = session.get(VehicleRow, vehicle_id)
    if vehicle is None:
        raise NotFound(f"vehicle {vehicle_id!r} not found; GET /v1/vehicles lists them")
    return vehicle


def list_vehicles(*, session: Session, limit: int, offset: int) -> tuple[list[VehicleRow], int]:
    total = session.scalar(select(func.count()).select_from(VehicleRow)) or 0
    items = session.scalars(
        select(VehicleRow)
        .order_by(VehicleRow.builtin.desc(), VehicleRow.created_at, VehicleRow.id)
        .limit(limit)
        .offset(offset)
    )
    return list(items), total
