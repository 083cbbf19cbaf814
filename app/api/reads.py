"""The reads the API hands to its read process (app.api.pool, `kind="read"`): a page of bridges
and a stored profile's outline, each made in one session and answered as JSON bytes.  In a module
of their own, with what they need and no more: the read process imports this module before its
first read (app.api.main's preload), and the routers' modules would bring the physics and the
query code with them (2.5 s of CPU at every start against 1.3 s)."""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from app.api.mapping import bridge_public
from app.api.schemas import BridgePublic, Page, ProfileOutline
from app.formats.outline import outline_indices
from app.service.catalog import current_profiles, get_profile, list_bridges
from app.settings import Settings
from app.store.db import within_session


def bridges_page(settings: Settings, limit: int, offset: int, name: str | None) -> bytes:
    """A page of bridges with their newest profile versions, as JSON."""

    def page(session: Session) -> bytes:
        items, total = list_bridges(session=session, limit=limit, offset=offset, name=name)
        profiles = current_profiles(session=session, bridge_ids=[b.id for b in items])
        public = [bridge_public(b, profiles.get(b.id)) for b in items]
        page = Page[BridgePublic](items=public, total=total, limit=limit, offset=offset)
        return page.model_dump_json().encode()

    return within_session(settings, page)


def drawn_outline(settings: Settings, profile_id: str, points: int) -> bytes:
    """A stored version's outline, as JSON."""

    def draw(session: Session) -> bytes:
        row = get_profile(session=session, profile_id=profile_id)
        elevation = np.frombuffer(row.elevation, dtype="<f8")
        keep = outline_indices(elevation, points)
        outline = ProfileOutline(
            version=row.version,
            x0_m=row.x0_m,
            end_m=row.end_m,
            n_samples=row.n_samples,
            x_m=(row.x0_m + keep * row.dx_m).tolist(),
            elevation_m=elevation[keep].tolist(),
        )
        return outline.model_dump_json().encode()

    return within_session(settings, draw)
