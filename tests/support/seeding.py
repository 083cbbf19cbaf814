"""Databases filled for a test: the paper bridge with a small finished response set, and the
in-process Dask that runs the queued jobs (the same task functions as the worker processes)."""

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


def live_grid() -> Any:
    """The small grid of the live tests: 80-82 km/h, 3 speeds, 3 dampings, 10 m approach."""
    from app.physics.responses import ResponseGrid

    return ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)


@contextmanager
def in_process_dask(threads: int = 2) -> Iterator[Any]:
    """A Dask client on one worker in this process: the tasks are the functions the worker
    processes run."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(processes=False, n_workers=1, threads_per_worker=threads, dashboard_address=None)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def run_jobs(db_url: str, threads: int = 2) -> None:
    """Run every queued job to its end, on an in-process Dask, as ``bfd worker`` would."""
    from app.settings import Settings
    from workers.runner import run

    with in_process_dask(threads) as client:
        run(Settings(database_url=db_url, worker_poll_s=0.05), client=client, until_idle=True)


def seeded_profile_body() -> dict[str, Any]:
    """The profile `seed_small_set` stores, as a request body's ``profile``: a query that sends it
    reads the set's blocks (one that sends none reads the stored profile's histories)."""
    from app.physics.synthesis import synthesize_profile

    p = synthesize_profile(22.0, roughness="B", seed=5, x0_m=-11.0)
    return {"x0_m": p.x0_m, "dx_m": p.dx_m, "elevation_m": p.elevation_m.tolist()}


def seed_small_set(db_url: str, grid: Any = None) -> str:
    """The paper bridge with a class-B profile and a finished small response set; its id."""
    from app.formats.inputs import BridgeIn
    from app.physics.synthesis import synthesize_profile
    from app.service.catalog import add_profile, create_bridge
    from app.service.precompute import request_precompute
    from app.store.db import session_scope

    with session_scope(db_url) as session:
        bridge = create_bridge(
            session=session,
            data=BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0),
        )
        add_profile(
            session=session,
            bridge_id=bridge.id,
            profile=synthesize_profile(22.0, roughness="B", seed=5, x0_m=-11.0),
            source="json",
        )
        request_precompute(
            session=session, bridge_id=bridge.id, vehicle_id="harris2007-5axle", grid=grid or live_grid()
        )
        bridge_id = bridge.id
    run_jobs(db_url)
    return bridge_id
