"""Bridges by place: a bridge's location, and the bridges ahead of a truck.  Service
functions (keyword-only session; the caller's unit of work commits); the geometry is
`app.formats.geo`'s."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import and_, or_, select
from sqlalchemy.orm import Session

from app.errors import Invalid
from app.formats.geo import CORRIDOR_HALF_WIDTH_M, corridor_box, decks_ahead
from app.formats.inputs import BridgeLocation
from app.service.catalog import get_bridge, location_columns
from app.store.tables import BridgeRow

MAX_AHEAD_M = 10_000.0
# the longest deck BridgeIn admits (span_m <= 200) and a margin for surveyed ends: a deck that
# meets the corridor has its start within this of it
MAX_DECK_M = 300.0


@dataclass(frozen=True)
class Ahead:
    bridge: BridgeRow
    distance_m: float  # great circle, truck to the deck's nearer end
    along_deck: bool  # the heading runs from the deck's start to its end (within 90 degrees)


def set_location(*, session: Session, bridge_id: str, location: BridgeLocation) -> BridgeRow:
    bridge = get_bridge(session=session, bridge_id=bridge_id)
    problem = location.span_problem(bridge.span_m)
    if problem is not None:
        raise Invalid("body", problem)
    for name, value in location_columns(location).items():
        setattr(bridge, name, value)
    session.flush()
    return bridge


def bridges_ahead(
    *,
    session: Session,
    lat: float,
    lon: float,
    heading_deg: float,
    distance_m: float,
    limit: int | None = None,
) -> list[Ahead]:
    """The bridges whose deck has a part within `CORRIDOR_HALF_WIDTH_M` of the straight line from
    (lat, lon) along the heading, up to ``distance_m`` (at most `MAX_AHEAD_M`), nearest first; the
    nearest ``limit`` of them only, when given (their rows alone are read).
    The index on the deck's start serves the bounding box; the corridor test is `app.formats.geo`'s."""
    if not 0 < distance_m <= MAX_AHEAD_M:
        raise Invalid("distance_m", f"must be in (0, {MAX_AHEAD_M:g}] m, got {distance_m:g}")
    lat_lo, lat_hi, lon_ranges = corridor_box(
        lat, lon, heading_deg, distance_m, CORRIDOR_HALF_WIDTH_M + MAX_DECK_M
    )
    in_box = and_(
        BridgeRow.start_lat.between(lat_lo, lat_hi),
        or_(*(BridgeRow.start_lon.between(lo, hi) for lo, hi in lon_ranges)),
    )
    # the coordinates first (plain tuples), the rows only of the decks ahead
    candidates = session.execute(
        select(
            BridgeRow.id, BridgeRow.start_lat, BridgeRow.start_lon, BridgeRow.end_lat, BridgeRow.end_lon
        ).where(in_box)
    ).all()
    if not candidates:
        return []
    coords = np.array([c[1:] for c in candidates], dtype=float)
    inside, nearer, forward = decks_ahead(lat, lon, heading_deg, distance_m, *coords.T)
    hits = {
        c[0]: (float(d), bool(f))
        for c, ok, d, f in zip(candidates, inside, nearer, forward, strict=True)
        if ok
    }
    if not hits:
        return []
    if limit is not None:
        hits = dict(sorted(hits.items(), key=lambda h: (h[1][0], h[0]))[:limit])
    rows = session.scalars(select(BridgeRow).where(BridgeRow.id.in_(hits)))
    found = [Ahead(b, *hits[b.id]) for b in rows]
    return sorted(found, key=lambda a: (a.distance_m, a.bridge.id))
