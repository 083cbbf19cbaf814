"""Stored rows (app.store.tables) as the physics package's objects, and back.  Field lists are read
off the classes, not written out: the beam's parameters are its dataclass's fields
(`app.physics.beam.Bridge.from_attributes`)."""

from __future__ import annotations

import numpy as np

from app.physics.beam import Bridge
from app.physics.presets import build_vehicle
from app.physics.profile import RoadProfile
from app.physics.vehicle import VehicleModel
from app.store.tables import BridgeRow, ProfileRow, VehicleRow


def beam(row: BridgeRow) -> Bridge:
    return Bridge.from_attributes(row)


def vehicle_model(row: VehicleRow) -> VehicleModel:
    return build_vehicle(row.preset, row.parameters)


def profile_physics(row: ProfileRow) -> RoadProfile:
    return RoadProfile(row.x0_m, row.dx_m, np.frombuffer(row.elevation, dtype="<f8"))


def profile_samples(profile: RoadProfile) -> bytes:
    """How a profile row stores its elevations: little-endian float64, metres, positive up."""
    return np.ascontiguousarray(profile.elevation_m, dtype="<f8").tobytes()
