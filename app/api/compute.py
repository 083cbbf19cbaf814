"""/v1/bridges/{id}/optimal-damping (milliseconds, from a cached response set) and .../verify (the
full time-domain simulation, all dampings in one batched run)."""

from __future__ import annotations

from functools import partial

import anyio.to_thread
from fastapi import APIRouter, Depends, Request

from app.api.admission import Lane, client_gone, fair_key
from app.api.deps import ClientKey, SettingsDep, Weighs
from app.api.limits import charge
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
from app.physics.verify import sweep_daf
from app.service.keys import Principal
from app.service.queries import answer as answer_query
from app.service.queries import prepare_optimal_damping, verify_plan
from app.settings import Settings
from app.store.db import MEMORY_ONLY, NeedsDatabase, within_session

router = APIRouter(prefix="/v1/bridges", tags=["compute"])
# what a request takes from its key's rate bucket, in plain-query units of CPU (measured: a plain
# query ~3 ms, a robust one ~40 ms, a verify 0.6-2.3 s on 2 cores)
ROBUST_QUERY_TOKENS = 10.0
# the band (+/- km/h) that ROBUST_QUERY_TOKENS pays for; a wider one costs in proportion: the band's
# speeds and the nodes they read grow with it (measured: +/-1 km/h 3-21 ms, +/-30 km/h 46-192 ms,
# and a key flooding +/-30 at a flat 10 tokens took another key's p99 from 8 to 186 ms)
ROBUST_INCLUDED_KMH = 5.0
VERIFY_TOKENS = 50.0
# the seconds of simulation that VERIFY_TOKENS pays for (the default sweep at 83 km/h: ~4.5 s
# estimated)
VERIFY_INCLUDED_S = 5.0


def lanes(settings: Settings) -> dict[str, Lane]:
    """The lanes of one API process: compute, and the client reads.  Queries run one at a time:
    numpy work in concurrent threads of one process only shares a core and lengthens every
    request (measured: p50 16 ms at 240 requests/s with 40 threads, see benchmarks/README.md).
    Verify has its own slots (the simulation processes), so a simulation never holds up a query,
    and one request per key in progress or waiting."""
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
        # the client reads (app.api.admission.read_turn): one at a time, with the queries' bounds
        "read": Lane(
            "read",
            slots=1,
            max_waiting=settings.query_queue,
            max_per_key=settings.query_queue_per_key,
            deadline_s=settings.query_deadline_s,
        ),
    }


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
        charge(request, query_tokens(body.speed_uncertainty_kmh), "a robust query")
    return await answer_one(request, settings, principal, bridge_id, body)


def query_tokens(speed_uncertainty_kmh: float) -> float:
    """What an optimal-damping query takes from its key's budget: 1, or for a robust one
    `ROBUST_QUERY_TOKENS` per `ROBUST_INCLUDED_KMH` of its band (at least that)."""
    if speed_uncertainty_kmh <= 0:
        return 1.0
    return ROBUST_QUERY_TOKENS * max(1.0, speed_uncertainty_kmh / ROBUST_INCLUDED_KMH)


async def answer_one(
    request: Request, settings: Settings, principal: Principal, bridge_id: str, body: OptimalDampingIn
) -> OptimalDampingOut:
    """One optimal-damping question, its key charged already: the single call's and each item of
    a batch (app.api.fleet)."""
    caches = request.app.state.caches
    sent = body.profile.raw() if body.profile is not None else None
    query = partial(
        prepare_optimal_damping,
        caches=caches,
        bridge_id=bridge_id,
        vehicle_id=body.vehicle_id,
        profile=sent,
        speed_kmh=body.speed_kmh,
        passive_damping_kns_m=body.passive_damping_kns_m,
        speed_uncertainty_kmh=body.speed_uncertainty_kmh,
    )
    prepared = None
    if sent is None:
        # a stored profile's query usually finds its lookups and histories in this process's
        # memory: then it is prepared here, in microseconds, without a thread hop (each costs a
        # GIL hand-off; they were most of a request's CPU outside the query, benchmarks/README.md)
        try:
            prepared = query(session=MEMORY_ONLY)
        except NeedsDatabase:
            pass
    if prepared is None:
        # the lookups and any cold block read run before the lane: a query waits in it only for
        # arithmetic on mapped blocks, never behind another bridge's database read
        prepared = await anyio.to_thread.run_sync(partial(within_session, settings, query))
    lane: Lane = request.app.state.lanes["query"]
    async with lane.turn(fair_key(principal), client_gone(request)):
        if prepared.histories is not None and not prepared.speed_uncertainty_kmh:
            # a stored profile at one speed: ~0.3 ms of arithmetic on a few rows, less than a hand-off
            answer = answer_query(prepared)
        else:
            answer = await anyio.to_thread.run_sync(answer_query, prepared)
    result = answer.result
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
        response_set_id=answer.response_set_id,
        profile_version=answer.profile_version,
    )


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
    async with lane.turn(fair_key(principal), client_gone(request)):
        plan = await anyio.to_thread.run_sync(
            partial(
                within_session,
                settings,
                verify_plan,
                request.app.state.caches,
                bridge_id,
                body.vehicle_id,
                body.profile.raw() if body.profile is not None else None,
                body.speed_kmh,
                body.damping_kns_m,
                max_s=settings.verify_max_s,
            )
        )
        if plan.cost_s > VERIFY_INCLUDED_S:  # the route's weight covers a usual verify
            charge(request, plan.cost_s * VERIFY_TOKENS / VERIFY_INCLUDED_S, "this verify")
        sweep = await pool.run(
            sweep_daf, plan.vehicle, plan.bridge, plan.crossing, plan.road, plan.dampings, plan.guess_kns_m
        )
    return VerifyOut(
        results=[
            VerifyResult(damping_kns_m=c, daf=f, dae=d)
            for c, f, d in zip(sweep.damping_kns_m, sweep.daf, plan.dae, strict=True)
        ],
        optimum=VerifyOptimum(damping_kns_m=sweep.optimal_damping_kns_m, daf=sweep.optimal_daf),
        m0_nm=sweep.m0_nm,
        speed_kmh=body.speed_kmh,
        response_set_id=plan.response_set_id,
        profile_version=plan.profile_version,
    )
