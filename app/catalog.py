"""Bridges, their road-profile versions, and vehicles: service functions shared by the API and
the workers (keyword-only session; the caller's unit of work commits)."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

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
    """A new version of the bridge's profile (nothing is overwritten)."""
    get_bridge(session=session, bridge_id=bridge_id)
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


def current_profile(*, session: Session, bridge_id: str) -> RoadProfile | None:
    return session.scalars(
        select(RoadProfile)
        .where(RoadProfile.bridge_id == bridge_id)
        .order_by(RoadProfile.version.desc())
        .limit(1)
    ).first()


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
