"""The compute questions a client asks of a bridge, answered from stored rows and cached response
sets: the optimal damping (the DAE, milliseconds) and the plan of a verify (the full simulation
that checks it, run elsewhere).  No web here: errors are the typed ones of `app.errors`, and the
routes of `app.api.compute` only admit, charge and shape."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import cast

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.errors import Invalid, NotPrecomputed
from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad
from app.physics.dae import DaeResult, dae_at_dampings, dae_curve, simulation_inputs, stencil_nodes
from app.physics.profile import ProfileError, RoadProfile
from app.physics.response_codec import ResponseFormatError
from app.physics.responses import QueryError, ResponseSet
from app.physics.vehicle import VehicleModel
from app.physics.verify import inputs_without_set, verify_work
from app.service.catalog import current_profile, current_profile_ref, get_bridge, get_profile, get_vehicle
from app.service.precompute import covering_ranges, pick_set
from app.settings import Settings
from app.store.blockstore import BlockStore
from app.store.cache import LruCache, TtlCache
from app.store.cachedir import cache_directory
from app.store.db import session_for
from app.store.histories import HistoryStore
from app.store.rows import beam, profile_physics, vehicle_model
from app.store.sets import CorruptedSet, withdraw_set
from app.store.tables import ResponseSetRecord

log = logging.getLogger(__name__)

# how long a process may keep answering from the previous newest profile version or set list
LOOKUP_TTL_S = 2.0
PROFILE_CACHE_ITEMS = 256
# with no set covering a verify, the simulation starts at the profile's first point: this bounds
# its approach (~4 s of work)
MAX_SIMULATED_APPROACH_M = 1000.0
DEFAULT_SWEEP_KNS_M = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
# verify_work's unit in seconds on 2 cores (the slowest measured, 180 us, and a margin)
VERIFY_SECONDS_PER_UNIT = 200e-6


@dataclass(frozen=True)
class Caches:
    """What one API process remembers between requests: the response blocks (through the host's
    block store, app.store.blockstore), the stored profiles' histories (app.store.histories), profile samples
    by row id (rows never change: an upload is a new row), and for `LOOKUP_TTL_S` which profile
    row is newest and which sets are complete."""

    blocks: BlockStore
    histories: HistoryStore
    profiles: LruCache
    lookups: TtlCache

    @classmethod
    def for_settings(cls, settings: Settings) -> Caches:
        directory = cache_directory(settings.cache_dir, settings.cache_name, settings.cache_bytes)
        store = BlockStore(
            None if directory is None else directory.path,
            settings.cache_bytes,
            lambda: session_for(settings),
            max_mapped_bytes=settings.cache_mapped_bytes,
        )
        return cls(
            store, HistoryStore(settings.history_bytes), LruCache(PROFILE_CACHE_ITEMS), TtlCache(LOOKUP_TTL_S)
        )

    def forget_profile(self, bridge_id: str) -> None:
        """This process uses a bridge's new profile at once (others within `LOOKUP_TTL_S`)."""
        self.lookups.forget(("profile", bridge_id))


@dataclass(frozen=True)
class Answer:
    result: DaeResult
    response_set_id: str
    profile_version: int | None


@dataclass(frozen=True)
class PreparedQuery:
    """An optimal-damping query with everything it reads in memory: its profile decoded, and its
    blocks mapped or, for a stored profile, the profile's histories at its speed nodes.  What is
    left (`answer`) is arithmetic, for the query lane."""

    caches: Caches
    rs: ResponseSet
    profile: RoadProfile
    speed_kmh: float
    passive_damping_kns_m: float
    speed_uncertainty_kmh: float
    response_set_id: str
    profile_version: int | None
    histories: Mapping[int, np.ndarray] | None = None


@dataclass(frozen=True)
class VerifyPlan:
    """What the simulation process needs, the DAE beside each damping (None outside the set's
    range or with no set), and the simulation's estimated seconds on 2 cores."""

    vehicle: VehicleModel
    bridge: Bridge
    crossing: Crossing
    road: ProfileRoad
    dampings: list[float]
    dae: list[float | None]
    response_set_id: str | None
    profile_version: int | None
    cost_s: float
    # the DAE's minimiser over the set's damping range: the simulation brackets its refinement
    # with it (app.physics.verify.sweep_daf); None with no set
    guess_kns_m: float | None = None


def road_profile(
    session: Session, caches: Caches, bridge_id: str, vehicle_id: str, sent: RoadProfile | None
) -> tuple[RoadProfile, int | None, str | None]:
    """The profile sent, or the bridge's newest stored version (and its version number and row
    id)."""
    if sent is not None:
        return sent, None, None
    ref = caches.lookups.get(
        ("profile", bridge_id), lambda: current_profile_ref(session=session, bridge_id=bridge_id)
    )
    if ref is None:
        caches.forget_profile(bridge_id)
        get_bridge(session=session, bridge_id=bridge_id)  # unknown ids are 404s first
        get_vehicle(session=session, vehicle_id=vehicle_id)
        raise Invalid(
            "profile",
            f"bridge {bridge_id!r} has no stored profile; send one in the body or "
            f"PUT /v1/bridges/{bridge_id}/profile",
        )
    profile_id, version = cast(tuple[str, int], ref)
    profile = caches.profiles.get(
        profile_id, lambda: profile_physics(get_profile(session=session, profile_id=profile_id))
    )
    assert isinstance(profile, RoadProfile)
    return profile, version, profile_id


def covering_set(
    session: Session,
    caches: Caches,
    bridge_id: str,
    vehicle_id: str,
    speed_kmh: float,
    speed_uncertainty_kmh: float = 0.0,
) -> str:
    """The newest complete set covering the speed (band); a set finished elsewhere is used within
    `LOOKUP_TTL_S`, and never half of one."""
    ranges = caches.lookups.get(
        ("sets", bridge_id, vehicle_id),
        lambda: covering_ranges(session=session, bridge_id=bridge_id, vehicle_id=vehicle_id),
    )
    try:
        return pick_set(ranges, bridge_id, vehicle_id, speed_kmh, speed_uncertainty_kmh)  # type: ignore[arg-type]
    except NotPrecomputed:
        caches.lookups.forget(("sets", bridge_id, vehicle_id))
        get_bridge(session=session, bridge_id=bridge_id)  # an unknown id is a 404, not a 409
        get_vehicle(session=session, vehicle_id=vehicle_id)
        raise


def response_set(
    session: Session, caches: Caches, set_id: str, speed_kmh: float, speed_uncertainty_kmh: float = 0.0
) -> ResponseSet:
    """The set, with the blocks of the query's speed stencil mapped.  A block that fails its
    checksum is never used: the set is withdrawn (its bad block deleted, the set marked
    incomplete), logged, and `ResponseFormatError` raised."""
    with _withdrawing(caches):
        rs = caches.blocks.response_set(session, set_id)
        try:
            nodes = stencil_nodes(rs, speed_kmh, speed_uncertainty_kmh)
        except QueryError as exc:
            raise Invalid(exc.argument, str(exc)) from None
        blocks = caches.blocks.ensure(session, set_id, nodes.tolist())
    return caches.blocks.pinned(rs, set_id, blocks)


@contextmanager
def _withdrawing(caches: Caches) -> Iterator[None]:
    try:
        yield
    except CorruptedSet as exc:
        log.error("withdrawing a corrupted response set: %s", exc)
        with caches.blocks.open_session() as session:
            withdraw_set(session=session, set_id=exc.set_id, speed_index=exc.speed_index)
        caches.lookups.clear()
        raise ResponseFormatError(f"{exc}; the set is withdrawn: request its precompute again") from None


def prepare_optimal_damping(
    session: Session,
    caches: Caches,
    bridge_id: str,
    vehicle_id: str,
    profile: RoadProfile | None,
    speed_kmh: float,
    *,
    passive_damping_kns_m: float,
    speed_uncertainty_kmh: float = 0.0,
) -> PreparedQuery:
    """The lookups and the reads of an optimal-damping query: outside the query lane, so a cold
    block (read from the database) never holds up the queries whose blocks are mapped."""
    road, version, profile_id = road_profile(session, caches, bridge_id, vehicle_id, profile)
    set_id = covering_set(session, caches, bridge_id, vehicle_id, speed_kmh, speed_uncertainty_kmh)
    found = None
    if profile_id is not None:
        found = stored_histories(session, caches, set_id, profile_id, road, speed_kmh, speed_uncertainty_kmh)
    if found is not None:
        rs, histories = found
    else:
        rs, histories = response_set(session, caches, set_id, speed_kmh, speed_uncertainty_kmh), None
    return PreparedQuery(
        caches, rs, road, speed_kmh, passive_damping_kns_m, speed_uncertainty_kmh, set_id, version, histories
    )


def stored_histories(
    session: Session,
    caches: Caches,
    set_id: str,
    profile_id: str,
    profile: RoadProfile,
    speed_kmh: float,
    speed_uncertainty_kmh: float = 0.0,
) -> tuple[ResponseSet, dict[int, np.ndarray]] | None:
    """The set (no block mapped) and the stored profile's histories at the query's speed nodes,
    or None when some are not made yet: they are then made in the background, and the query reads
    the blocks (`response_set`)."""
    rs = caches.blocks.response_set(session, set_id)
    try:
        nodes = stencil_nodes(rs, speed_kmh, speed_uncertainty_kmh).tolist()
    except QueryError as exc:
        raise Invalid(exc.argument, str(exc)) from None
    histories = caches.histories.ensure(session, caches.blocks, rs, set_id, profile_id, nodes)
    if histories is None:
        caches.histories.make_later(caches.blocks, rs, set_id, profile_id, profile, nodes)
        return None
    return rs, histories


def answer(query: PreparedQuery) -> Answer:
    """The DAE curve and its minimum (`app.physics.dae.dae_curve`): no database, no decoding."""
    with _withdrawing(query.caches):
        try:
            result = dae_curve(
                query.rs,
                query.profile,
                query.speed_kmh,
                passive_damping_kns_m=query.passive_damping_kns_m,
                speed_uncertainty_kmh=query.speed_uncertainty_kmh,
                histories=query.histories,
            )
        except QueryError as exc:
            raise Invalid(exc.argument, str(exc)) from None
    return Answer(result, query.response_set_id, query.profile_version)


def verify_plan(
    session: Session,
    caches: Caches,
    bridge_id: str,
    vehicle_id: str,
    profile: RoadProfile | None,
    speed_kmh: float,
    damping_kns_m: list[float] | None,
    *,
    max_s: float,
) -> VerifyPlan:
    """The simulation that checks the DAE: the set's own crossing and road where a set covers the
    speed (so the DAF and the DAE stand for the same thing), else the profile from its first
    point.  A plan estimated over ``max_s`` seconds is refused, naming what would shorten it."""
    bridge = get_bridge(session=session, bridge_id=bridge_id)
    vehicle, deck = vehicle_model(get_vehicle(session=session, vehicle_id=vehicle_id)), beam(bridge)
    road_in, version, _ = road_profile(session, caches, bridge_id, vehicle_id, profile)
    dampings = sorted(set(damping_kns_m or DEFAULT_SWEEP_KNS_M))
    try:
        set_id: str | None = covering_set(session, caches, bridge_id, vehicle_id, speed_kmh)
    except NotPrecomputed:
        set_id = None
    dae: list[float | None] = [None] * len(dampings)
    guess: float | None = None
    try:
        if set_id is not None:
            rs = response_set(session, caches, set_id, speed_kmh)
            crossing, road = simulation_inputs(vehicle, deck, rs, road_in, speed_kmh)
            g = rs.grid
            inside = [c for c in dampings if g.damping_min_kns_m <= c <= g.damping_max_kns_m]
            with _withdrawing(caches):
                if inside:
                    values = dae_at_dampings(rs, road_in, speed_kmh, inside)
                    lookup = dict(zip(inside, values.tolist(), strict=True))
                    dae = [lookup.get(c) for c in dampings]
                curve = dae_curve(rs, road_in, speed_kmh, passive_damping_kns_m=g.damping_min_kns_m)
                guess = curve.optimal_damping_kns_m
        else:
            crossing, road = inputs_without_set(road_in, deck.span_m, speed_kmh, MAX_SIMULATED_APPROACH_M)
    except QueryError as exc:
        raise Invalid(exc.argument, str(exc)) from None
    except ProfileError as exc:
        raise Invalid("profile", str(exc)) from None
    cost_s = verify_work(vehicle, deck, crossing, len(dampings)) * VERIFY_SECONDS_PER_UNIT
    if cost_s > max_s:
        raise Invalid(
            "body",
            f"this verify would take about {cost_s:.0f} s ({len(dampings)} dampings at "
            f"{speed_kmh:g} km/h from x = {crossing.start_x_m:g} m), more than the "
            f"{max_s:g} s allowed (BFD_VERIFY_MAX_S): send fewer damping_kns_m, a "
            "higher speed_kmh or a profile that starts nearer the deck",
        )
    return VerifyPlan(vehicle, deck, crossing, road, dampings, dae, set_id, version, cost_s, guess)


def fill_histories(caches: Caches, session: Session, bridge_id: str, set_ids: list[str] | None = None) -> int:
    """Make every node's histories of the bridge's newest stored profile for these complete sets
    (default: all of the bridge's), so that no query of that profile waits for a block: after a
    precompute finishes, after an upload.  Best effort, as the histories are derived: a set that
    cannot be read or that the profile does not cover is logged and left to the queries (which
    answer or refuse it themselves).  Returns how many nodes were made."""
    row = current_profile(session=session, bridge_id=bridge_id)
    if row is None:
        return 0
    if set_ids is None:
        set_ids = list(
            session.scalars(
                select(ResponseSetRecord.id).where(
                    ResponseSetRecord.bridge_id == bridge_id, ResponseSetRecord.complete
                )
            )
        )
    profile = caches.profiles.get(
        row.id, lambda: profile_physics(get_profile(session=session, profile_id=row.id))
    )
    assert isinstance(profile, RoadProfile)
    made = 0
    for set_id in set_ids:
        try:
            with _withdrawing(caches):
                rs = caches.blocks.response_set(session, set_id)
                made += caches.histories.fill(session, caches.blocks, rs, set_id, row.id, profile)
        except (QueryError, ResponseFormatError) as exc:
            log.warning("histories of set %s for bridge %s's profile not made: %s", set_id, bridge_id, exc)
    return made
