"""Queries the tests make of the stored sets that the service itself makes otherwise (through
its caches, `app.service.queries.covering_set`)."""

from __future__ import annotations

from sqlalchemy.orm import Session


def set_for_speed(*, session: Session, bridge_id: str, vehicle_id: str, speed_kmh: float) -> str:
    """The id of the newest complete set covering the speed, or NotPrecomputed saying what to request."""
    from app.service.precompute import covering_ranges, pick_set

    ranges = covering_ranges(session=session, bridge_id=bridge_id, vehicle_id=vehicle_id)
    return pick_set(ranges, bridge_id, vehicle_id, speed_kmh)
