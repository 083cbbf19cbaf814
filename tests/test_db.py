"""Schema, catalog and precompute bookkeeping on SQLite and PostgreSQL (the `db_url` fixture)."""

import os
import subprocess
import sys
import threading
from datetime import timedelta

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import select, update

from app.errors import Invalid, NotFound, NotPrecomputed
from app.formats.inputs import BridgeIn
from app.physics.profile import RoadProfile as PhysicsProfile
from app.physics.responses import ResponseGrid
from app.service.catalog import add_profile, create_bridge, create_vehicle, current_profile
from app.service.precompute import claim_job, request_precompute
from app.store.db import get_engine, session_scope
from app.store.migrate import current_revision, head_revision, upgrade
from app.store.rows import profile_physics
from app.store.tables import Base, Job, ProfileRow, utcnow
from tests.support.queries import set_for_speed

PAPER = BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0)
GRID = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)


def test_migrations_build_exactly_the_models(empty_db_url):
    upgrade(empty_db_url)
    assert current_revision(empty_db_url) == head_revision() == "0008"
    with get_engine(empty_db_url).connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert diff == [], diff
    upgrade(empty_db_url)  # a second upgrade is a no-op


def test_bfd_db_upgrade_from_another_directory(tmp_path):
    url = f"sqlite:///{tmp_path / 'x.sqlite3'}"
    env = {**os.environ, "BFD_DATABASE_URL": url}
    for _ in range(2):
        out = subprocess.run(
            [sys.executable, "-m", "app.cli", "db", "upgrade"],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
    assert current_revision(url) == head_revision()


def _bridge(url):
    with session_scope(url) as session:
        return create_bridge(session=session, data=PAPER).id


def test_profile_uploads_are_versions(db_url):
    bridge_id = _bridge(db_url)
    for k in range(3):
        with session_scope(db_url) as session:
            add_profile(
                session=session,
                bridge_id=bridge_id,
                profile=PhysicsProfile(-10.0, 0.1, np.full(201, k)),
                source="json",
            )
    with session_scope(db_url) as session:
        versions = session.scalars(select(ProfileRow.version).where(ProfileRow.bridge_id == bridge_id)).all()
        assert sorted(versions) == [1, 2, 3]
        latest = current_profile(session=session, bridge_id=bridge_id)
        assert latest is not None and latest.version == 3
        assert np.all(profile_physics(latest).elevation_m == 2.0)
    with session_scope(db_url) as session, pytest.raises(NotFound, match="bridge 'nope' not found"):
        add_profile(session=session, bridge_id="nope", profile=PhysicsProfile(0, 0.1, [0, 0]), source="json")


def test_custom_vehicle_is_checked(db_url):
    with session_scope(db_url) as session:
        v = create_vehicle(
            session=session, name="light", preset="sprung-mass", parameters={"mass_kg": 3000.0}
        )
        assert v.id.startswith("veh_")
    with session_scope(db_url) as session, pytest.raises(Invalid, match="not a parameter"):
        create_vehicle(session=session, name="bad", preset="sprung-mass", parameters={"wheels": 3.0})


def test_precompute_request_returns_the_active_job(db_url):
    bridge_id = _bridge(db_url)
    with session_scope(db_url) as session:
        first = request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=GRID
        )
    with session_scope(db_url) as session:
        again = request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=GRID
        )
        other = request_precompute(
            session=session,
            bridge_id=bridge_id,
            vehicle_id="harris2007-5axle",
            grid=ResponseGrid(
                speed_min_kmh=80.0, speed_max_kmh=83.0, n_speeds=3, n_dampings=3, approach_m=10.0
            ),
        )
    assert again.id == first.id and other.id != first.id


def test_racing_requests_get_one_job(db_url):
    bridge_id = _bridge(db_url)
    ids, errors = [], []
    barrier = threading.Barrier(4)

    def request():
        try:
            barrier.wait()
            with session_scope(db_url) as session:
                job = request_precompute(
                    session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=GRID
                )
                ids.append(job.id)
        except Exception as exc:  # collected: a lost race must not be an error
            errors.append(exc)

    threads = [threading.Thread(target=request) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(set(ids)) == 1
    with session_scope(db_url) as session:
        assert len(session.scalars(select(Job)).all()) == 1


def test_claims_are_exclusive_and_stale_jobs_are_taken_over(db_url):
    bridge_id = _bridge(db_url)
    with session_scope(db_url) as session:
        job_id = request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=GRID
        ).id
    with session_scope(db_url) as session:
        first = claim_job(session=session, worker="a", lease_s=60)
    with session_scope(db_url) as session:
        second = claim_job(session=session, worker="b", lease_s=60)
    assert first is not None and first.id == job_id and first.attempts == 1 and second is None
    with session_scope(db_url) as session:  # worker a dies: its heartbeat ages past the lease
        session.execute(update(Job).values(heartbeat_at=utcnow() - timedelta(seconds=120)))
    with session_scope(db_url) as session:
        taken = claim_job(session=session, worker="b", lease_s=60)
        assert taken is not None and taken.id == job_id and taken.worker == "b" and taken.attempts == 2


def test_no_covering_set_says_what_to_precompute(db_url):
    bridge_id = _bridge(db_url)
    with session_scope(db_url) as session, pytest.raises(NotPrecomputed) as info:
        set_for_speed(session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", speed_kmh=83.4)
    assert info.value.detail["precompute"]["path"] == f"/v1/bridges/{bridge_id}/precompute"
    assert info.value.detail["precompute"]["body"]["vehicle_id"] == "harris2007-5axle"
