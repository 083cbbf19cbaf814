"""/v1/bridges/{id}/optimal-damping (milliseconds, from a cached response set) and .../verify (the
full time-domain simulation, all dampings in one batched run)."""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import cast

import anyio.to_thread
from fastapi import APIRouter, Depends, HTTPException, Request
from sqlalchemy.orm import Session

from app.api.admission import Lane
from app.api.cache import LruCache, ResponseSetCache, TtlCache
from app.api.deps import ClientKey, SettingsDep, Weighs, in_session
from app.api.limits import retry_after_header
from app.api.pool import OffloadPool
from app.api.schemas import (
    DaeCurve,
    ErrorOut,
    OptimalDampingIn,
    OptimalDampingOut,
    PathId,
    VerifyIn,
    VerifyOptimum,
    VerifyOut,
    VerifyResult,
)
from app.catalog import (
    beam,
    current_profile_ref,
    get_bridge,
    get_profile,
    get_vehicle,
    profile_physics,
    vehicle_model,
)
from app.errors import Invalid, NotPrecomputed
from app.inputs import ProfileIn
from app.keys import Principal
from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad
from app.physics.dae import (
    _barycentric_matrix,
    dae_curve,
    histories_at_speed,
    ramp_scale_factors,
    simulation_inputs,
)
from app.physics.profiles import ProfileError, RoadProfile, prepare_profile
from app.physics.response_codec import ResponseFormatError
from app.physics.responses import ResponseError, ResponseSet
from app.physics.vehicle import VehicleModel
from app.physics.verify import sweep_daf, verify_work
from app.precompute import CorruptedSet, covering_ranges, load_response_set, pick_set, withdraw_set
from app.settings import Settings

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1/bridges", tags=["compute"])
# what a request takes from its key's rate bucket, in plain-query units of CPU (measured: a plain
# query ~3 ms, a robust one ~40 ms, a verify 0.6-2.3 s on 2 cores)
ROBUST_QUERY_TOKENS = 10.0
VERIFY_TOKENS = 50.0
# verify_work's unit in seconds on 2 cores (the slowest measured, 180 us, and a margin), and the
# seconds of simulation that VERIFY_TOKENS pays for (the default sweep at 83 km/h: ~4.5 s estimated)
VERIFY_SECONDS_PER_UNIT = 200e-6
VERIFY_INCLUDED_S = 5.0
# how long a process may keep answering from the previous newest profile version or set list
LOOKUP_TTL_S = 2.0
MAX_SIMULATED_APPROACH_M = 1000.0
DEFAULT_SWEEP_KNS_M = [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0]


def _profile(
    request: Request, session: Session, bridge_id: str, vehicle_id: str, sent: ProfileIn | None
) -> tuple[RoadProfile, int | None]:
    """The profile sent, or the bridge's newest stored version.  Its samples are cached by row id
    (profile rows never change: an upload is a new row); which row is newest is remembered for
    `LOOKUP_TTL_S` (the uploading process forgets it at once)."""
    if sent is not None:
        return sent.raw(), None
    lookups: TtlCache = request.app.state.lookups
    ref = lookups.get(
        ("profile", bridge_id), lambda: current_profile_ref(session=session, bridge_id=bridge_id)
    )
    if ref is None:
        lookups.forget(("profile", bridge_id))
        get_bridge(session=session, bridge_id=bridge_id)  # unknown ids are 404s first
        get_vehicle(session=session, vehicle_id=vehicle_id)
        raise Invalid(
            f"profile: bridge {bridge_id!r} has no stored profile; send one in the body or "
            f"PUT /v1/bridges/{bridge_id}/profile"
        )
    profile_id, version = cast(tuple[str, int], ref)
    cache: LruCache = request.app.state.profiles
    profile = cache.get(
        profile_id, lambda: profile_physics(get_profile(session=session, profile_id=profile_id))
    )
    assert isinstance(profile, RoadProfile)
    return profile, version


def _set_id(
    request: Request,
    session: Session,
    bridge_id: str,
    vehicle_id: str,
    speed_kmh: float,
    speed_uncertainty_kmh: float = 0.0,
) -> str:
    """The newest complete set covering the speed; the sets of a bridge and vehicle are remembered
    for `LOOKUP_TTL_S`, so a new set is used within that time (and never half of one)."""
    lookups: TtlCache = request.app.state.lookups
    ranges = lookups.get(
        ("sets", bridge_id, vehicle_id),
        lambda: covering_ranges(session=session, bridge_id=bridge_id, vehicle_id=vehicle_id),
    )
    try:
        return pick_set(ranges, bridge_id, vehicle_id, speed_kmh, speed_uncertainty_kmh)  # type: ignore[arg-type]
    except NotPrecomputed:
        lookups.forget(("sets", bridge_id, vehicle_id))
        get_bridge(session=session, bridge_id=bridge_id)  # an unknown id is a 404, not a 409
        get_vehicle(session=session, vehicle_id=vehicle_id)
        raise


def _response_set(request: Request, session: Session, set_id: str) -> ResponseSet:
    """The decoded set.  One that fails its checksums is never used: it is withdrawn (its bad
    block deleted, the set marked incomplete), logged, and the request answered 503."""
    cache: ResponseSetCache = request.app.state.cache
    try:
        return cache.get(
            set_id, lambda: load_response_set(session=session, set_id=set_id, max_bytes=cache.max_bytes)
        )
    except CorruptedSet as exc:
        log.error("withdrawing a corrupted response set: %s", exc)
        session.rollback()
        withdraw_set(session=session, set_id=exc.set_id, speed_index=exc.speed_index)
        session.commit()
        request.app.state.lookups.clear()
        raise ResponseFormatError(f"{exc}; the set is withdrawn: request its precompute again") from None


def lanes(settings: Settings) -> dict[str, Lane]:
    """The compute lanes of one API process.  Queries run one at a time: numpy work in concurrent
    threads of one process only shares a core and lengthens every request (measured: p50 16 ms at
    240 requests/s with 40 threads, see benchmarks/README.md).  Verify has its own slots (the
    simulation processes), so a simulation never holds up a query, and one request per key in
    progress or waiting."""
    return {
        "query": Lane(
            "optimal-damping",
            slots=1,
            max_waiting=settings.query_queue,
            max_per_key=settings.query_queue_per_key,
            deadline_s=settings.query_deadline_s,
        ),
        "verify": Lane(
            "verify",
            slots=settings.verify_processes,
            max_waiting=settings.verify_queue,
            max_per_key=1,
            deadline_s=settings.verify_deadline_s,
            retry_after_s=2,
        ),
    }


def _fair_key(principal: Principal) -> str:
    return principal.key_id or "admin"


def _gone(request: Request) -> Callable[[], Awaitable[None]]:
    """Returns once the client has disconnected (the body is read by now, so the next message is
    the disconnect, or the end of the response)."""

    async def wait() -> None:
        while (await request.receive())["type"] != "http.disconnect":
            pass

    return wait


def _charge(request: Request, tokens: float, what: str) -> None:
    """Take more from the key's bucket once the body says what the request costs."""
    settings: Settings = request.app.state.settings
    wait = request.app.state.rate.retry_after_s(request.state.bucket, tokens)
    if wait > 0:
        raise HTTPException(
            status_code=429,
            detail=f"rate limit of {settings.rate_limit_per_s:g} requests/s exceeded ({what} counts "
            f"{tokens:g} more); retry in {wait:.2f} s",
            headers={"Retry-After": retry_after_header(wait)},
        )


@router.post(
    "/{bridge_id}/optimal-damping",
    response_model=OptimalDampingOut,
    summary="The drive-axle damping that minimises the bridge's DAE, in milliseconds",
    responses={
        409: {
            "model": ErrorOut,
            "description": "no finished precompute covers the request; the body says what to request",
        }
    },
)
async def optimal_damping(
    bridge_id: PathId, body: OptimalDampingIn, request: Request, settings: SettingsDep, principal: ClientKey
) -> OptimalDampingOut:
    if body.speed_uncertainty_kmh > 0:
        _charge(request, ROBUST_QUERY_TOKENS - 1, "a robust query")
    lane: Lane = request.app.state.lanes["query"]
    async with lane.turn(_fair_key(principal), _gone(request)):
        return await anyio.to_thread.run_sync(
            in_session(settings, _optimal_damping), bridge_id, body, request
        )


def _optimal_damping(
    bridge_id: str, body: OptimalDampingIn, request: Request, session: Session
) -> OptimalDampingOut:
    profile, version = _profile(request, session, bridge_id, body.vehicle_id, body.profile)
    set_id = _set_id(request, session, bridge_id, body.vehicle_id, body.speed_kmh, body.speed_uncertainty_kmh)
    rs = _response_set(request, session, set_id)
    try:
        result = dae_curve(
            rs,
            profile,
            body.speed_kmh,
            passive_damping_kns_m=body.passive_damping_kns_m,
            speed_uncertainty_kmh=body.speed_uncertainty_kmh,
        )
    except ResponseError as exc:
        raise _as_http(exc) from None
    return OptimalDampingOut(
        damping_kns_m=result.optimal_damping_kns_m,
        dae=result.dae_optimal,
        passive_damping_kns_m=result.passive_damping_kns_m,
        dae_passive=result.dae_passive,
        speed_kmh=result.speed_kmh,
        speed_band_kmh=result.speed_band_kmh,
        at_bound=result.at_bound,
        peak_in_window=result.peak_in_window,
        curve=DaeCurve(damping_kns_m=result.damping_kns_m.tolist(), dae=result.dae.tolist()),
        response_set_id=set_id,
        profile_version=version,
    )


def _as_http(exc: ResponseError) -> Exception:
    """The DAE's refusals, named by field (the speed band is checked before, by the set's pick)."""
    message = str(exc)
    for prefix, field in (
        ("speed band", "speed_uncertainty_kmh"),
        ("passive_damping", "passive_damping_kns_m"),
    ):
        if message.startswith(prefix):
            return Invalid(f"{field}: {message}")
    return Invalid(f"profile: {message}")


@router.post(
    "/{bridge_id}/verify",
    response_model=VerifyOut,
    summary="Full time-domain simulation at the given dampings, with the DAE beside each DAF",
    description="At most one verify per key is in progress or waiting in each API process (429 "
    "past it); a verify counts as 50 requests against the key's rate limit.",
    dependencies=[Depends(Weighs(VERIFY_TOKENS))],
)
async def verify(
    bridge_id: PathId, body: VerifyIn, request: Request, settings: SettingsDep, principal: ClientKey
) -> VerifyOut:
    lane: Lane = request.app.state.lanes["verify"]
    pool: OffloadPool = request.app.state.pool
    async with lane.turn(_fair_key(principal), _gone(request)):
        plan = await anyio.to_thread.run_sync(in_session(settings, _verify_plan), bridge_id, body, request)
        sweep = await pool.run(sweep_daf, plan.vehicle, plan.bridge, plan.crossing, plan.road, plan.dampings)
    return VerifyOut(
        results=[
            VerifyResult(damping_kns_m=c, daf=f, dae=d)
            for c, f, d in zip(sweep.damping_kns_m, sweep.daf, plan.dae, strict=True)
        ],
        optimum=VerifyOptimum(damping_kns_m=sweep.optimal_damping_kns_m, daf=sweep.optimal_daf),
        m0_nm=sweep.m0_nm,
        speed_kmh=body.speed_kmh,
        response_set_id=plan.set_id,
        profile_version=plan.profile_version,
    )


@dataclass(frozen=True)
class _VerifyPlan:
    """What the simulation process needs, and the DAE beside each damping (None outside the set)."""

    vehicle: VehicleModel
    bridge: Bridge
    crossing: Crossing
    road: ProfileRoad
    dampings: list[float]
    dae: list[float | None]
    set_id: str | None
    profile_version: int | None


def _verify_plan(bridge_id: str, body: VerifyIn, request: Request, session: Session) -> _VerifyPlan:
    bridge = get_bridge(session=session, bridge_id=bridge_id)
    vehicle_record = get_vehicle(session=session, vehicle_id=body.vehicle_id)
    profile, version = _profile(request, session, bridge_id, body.vehicle_id, body.profile)
    dampings = sorted(set(body.damping_kns_m or DEFAULT_SWEEP_KNS_M))
    vehicle, deck = vehicle_model(vehicle_record), beam(bridge)
    try:
        set_id: str | None = _set_id(request, session, bridge_id, body.vehicle_id, body.speed_kmh)
    except NotPrecomputed:
        set_id = None
    dae: list[float | None] = [None] * len(dampings)
    try:
        if set_id is not None:
            rs = _response_set(request, session, set_id)
            g = rs.grid
            crossing, road = simulation_inputs(vehicle, deck, rs, profile, body.speed_kmh)
            inside = [c for c in dampings if g.damping_min_kns_m <= c <= g.damping_max_kns_m]
            if inside:
                H = histories_at_speed(rs, ramp_scale_factors(rs, profile), body.speed_kmh)
                values = (_barycentric_matrix(rs, inside) @ H).max(axis=1)
                lookup = dict(zip(inside, values.tolist(), strict=True))
                dae = [lookup.get(c) for c in dampings]
        else:
            knots = prepare_profile(profile, filter_base_m=None)
            road = ProfileRoad.from_arrays(knots.x0_m, knots.dx_m, knots.elevation_m)
            if knots.x0_m > 0 or knots.end_m < bridge.span_m - 1e-9:
                raise Invalid(
                    f"profile: must cover x from <= 0 m to {bridge.span_m:g} m (the deck); "
                    f"it covers {knots.x0_m:g} m to {knots.end_m:g} m"
                )
            if knots.x0_m < -MAX_SIMULATED_APPROACH_M:
                # the truck starts at the profile's first point: this bounds the work (~4 s)
                raise Invalid(
                    f"profile: starts {-knots.x0_m:g} m before the deck; with no precompute covering "
                    f"the request the simulation starts there, and at most {MAX_SIMULATED_APPROACH_M:g} m "
                    "is accepted"
                )
            crossing = Crossing(body.speed_kmh, start_x_m=knots.x0_m)
    except (ResponseError, ProfileError) as exc:
        raise Invalid(f"profile: {exc}") from None
    cost_s = verify_work(vehicle, deck, crossing, len(dampings)) * VERIFY_SECONDS_PER_UNIT
    settings: Settings = request.app.state.settings
    if cost_s > settings.verify_max_s:
        raise Invalid(
            f"body: this verify would take about {cost_s:.0f} s ({len(dampings)} dampings at "
            f"{body.speed_kmh:g} km/h from x = {crossing.start_x_m:g} m), more than the "
            f"{settings.verify_max_s:g} s allowed (BFD_VERIFY_MAX_S): send fewer damping_kns_m, a "
            "higher speed_kmh or a profile that starts nearer the deck"
        )
    if cost_s > VERIFY_INCLUDED_S:  # the route's weight covers a usual verify; a longer one pays more
        _charge(request, (cost_s - VERIFY_INCLUDED_S) * VERIFY_TOKENS / VERIFY_INCLUDED_S, "this verify")
    return _VerifyPlan(vehicle, deck, crossing, road, dampings, dae, set_id, version)
