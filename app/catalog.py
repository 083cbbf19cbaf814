"""Bridges, their road-profile versions, and vehicles: service functions shared by the API and
the workers (keyword-only session; the caller's unit of work commits)."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, defer

from app.errors import Invalid, NotFound
from app.inputs import BridgeIn
from app.models import Bridge, RoadProfile, Vehicle
from app.physics.beam import Bridge as BeamBridge
from app.physics.beam import BridgeError
from app.physics.presets import PRESET_DESCRIPTIONS, PRESETS, build_vehicle
from app.physics.profiles import RoadProfile as PhysicsProfile
from app.physics.vehicle import VehicleError, VehicleModel


def create_bridge(*, session: Session, data: BridgeIn) -> Bridge:
    try:
        data.to_physics()
    except BridgeError as exc:
        raise Invalid(str(exc)) from None
    bridge = Bridge(**data.model_dump())
    session.add(bridge)
    session.flush()
    return bridge


def get_bridge(*, session: Session, bridge_id: str) -> Bridge:
    bridge = session.get(Bridge, bridge_id)
    if bridge is None:
        raise NotFound(f"bridge {bridge_id!r} not found")
    return bridge


def list_bridges(*, session: Session, limit: int, offset: int) -> tuple[list[Bridge], int]:
    total = session.scalar(select(func.count()).select_from(Bridge)) or 0
    items = session.scalars(select(Bridge).order_by(Bridge.created_at, Bridge.id).limit(limit).offset(offset))
    return list(items), total


def beam(bridge: Bridge) -> BeamBridge:
    return BeamBridge(
        span_m=bridge.span_m,
        mass_per_length_kg_m=bridge.mass_per_length_kg_m,
        damping_ratio=bridge.damping_ratio,
        n_modes=bridge.n_modes,
        first_frequency_hz=bridge.first_frequency_hz,
        flexural_rigidity_n_m2=bridge.flexural_rigidity_n_m2,
    )


def add_profile(*, session: Session, bridge_id: str, profile: PhysicsProfile, source: str) -> RoadProfile:
    """A new version of the bridge's profile (nothing is overwritten).  Uploads to one bridge run
    one after another (`_lock_bridge`): at the same time they would read the same newest version
    and collide on the unique (bridge_id, version)."""
    _lock_bridge(session, bridge_id)
    latest = session.scalar(select(func.max(RoadProfile.version)).where(RoadProfile.bridge_id == bridge_id))
    record = RoadProfile(
        bridge_id=bridge_id,
        version=(latest or 0) + 1,
        x0_m=profile.x0_m,
        dx_m=profile.dx_m,
        n_samples=int(profile.elevation_m.size),
        elevation=np.ascontiguousarray(profile.elevation_m, dtype="<f8").tobytes(),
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
        update(Bridge)
        .where(Bridge.id == bridge_id)
        .values(name=Bridge.name)
        .execution_options(synchronize_session=False)
    )
    if locked.rowcount != 1:  # type: ignore[attr-defined]
        raise NotFound(f"bridge {bridge_id!r} not found")


def current_profile(*, session: Session, bridge_id: str) -> RoadProfile | None:
    """The newest version's summary columns: its samples (up to 8 MB) are not loaded."""
    return session.scalars(
        select(RoadProfile)
        .options(defer(RoadProfile.elevation))
        .where(RoadProfile.bridge_id == bridge_id)
        .order_by(RoadProfile.version.desc())
        .limit(1)
    ).first()


def current_profiles(*, session: Session, bridge_ids: list[str]) -> dict[str, RoadProfile]:
    """`current_profile` of each bridge (those with a profile), in one query."""
    if not bridge_ids:
        return {}
    newest = (
        select(RoadProfile.bridge_id, func.max(RoadProfile.version).label("version"))
        .where(RoadProfile.bridge_id.in_(bridge_ids))
        .group_by(RoadProfile.bridge_id)
        .subquery()
    )
    records = session.scalars(
        select(RoadProfile)
        .options(defer(RoadProfile.elevation))
        .join(
            newest,
            (RoadProfile.bridge_id == newest.c.bridge_id) & (RoadProfile.version == newest.c.version),
        )
    )
    return {r.bridge_id: r for r in records}


def current_profile_ref(*, session: Session, bridge_id: str) -> tuple[str, int] | None:
    """(id, version) of the newest profile, without its samples: profile rows never change, so a
    caller may cache the samples by id."""
    row = session.execute(
        select(RoadProfile.id, RoadProfile.version)
        .where(RoadProfile.bridge_id == bridge_id)
        .order_by(RoadProfile.version.desc())
        .limit(1)
    ).first()
    return None if row is None else (row[0], row[1])


def get_profile(*, session: Session, profile_id: str) -> RoadProfile:
    record = session.get(RoadProfile, profile_id)
    if record is None:
        raise NotFound(f"profile {profile_id!r} not found")
    return record


def profile_physics(record: RoadProfile) -> PhysicsProfile:
    return PhysicsProfile(record.x0_m, record.dx_m, np.frombuffer(record.elevation, dtype="<f8"))


def ensure_presets(*, session: Session) -> None:
    """Every preset is a vehicle whose id is the preset's name."""
    have = set(session.scalars(select(Vehicle.id).where(Vehicle.builtin)))
    for name in PRESETS:
        if name not in have:
            session.add(Vehicle(id=name, name=PRESET_DESCRIPTIONS.get(name, name), preset=name, builtin=True))
    session.flush()


def create_vehicle(*, session: Session, name: str, preset: str, parameters: dict[str, Any]) -> Vehicle:
    try:
        build_vehicle(preset, parameters)
    except VehicleError as exc:
        raise Invalid(str(exc)) from None
    vehicle = Vehicle(name=name, preset=preset, parameters=dict(parameters), builtin=False)
    session.add(vehicle)
    session.flush()
    return vehicle


def get_vehicle(*, session: Session, vehicle_id: str) -> Vehicle:
    vehicle = session.get(Vehicle, vehicle_id)
    if vehicle is None:
        raise NotFound(f"vehicle {vehicle_id!r} not found; GET /v1/vehicles lists them")
    return vehicle


def list_vehicles(*, session: Session, limit: int, offset: int) -> tuple[list[Vehicle], int]:
    total = session.scalar(select(func.count()).select_from(Vehicle)) or 0
    items = session.scalars(
        select(Vehicle)
        .order_by(Vehicle.builtin.desc(), Vehicle.created_at, Vehicle.id)
        .limit(limit)
        .offset(offset)
    )
    return list(items), total


def vehicle_model(vehicle: Vehicle) -> VehicleModel:
    return build_vehicle(vehicle.preset, vehicle.parameters)
