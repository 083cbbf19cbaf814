"""A stored profile's histories (app.store.histories): a query of the bridge's own profile gives the
answer the blocks give, makes each node's histories once for all processes (stored in the
database), reads no block once they are stored, and never serves a damaged or stale row."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import delete, select, update

from app.physics.dae import node_histories, ramp_scale_factors, speed_weights
from app.physics.synthesis import synthesize_profile
from app.store.db import session_for
from app.store.histories import HistoryStore
from app.store.sets import load_response_set
from app.store.tables import ProfileHistoryRecord, ResponseSetRecord
from tests.support.seeding import seed_small_set
from tests.test_blockstore import NODES, TRUCK, H, _app, _ask

SPEED = 81.3  # between nodes: all three of the small set's nodes


def _stored(api, bridge_id, speed_kmh=SPEED, **extra) -> dict:
    r = api.post(
        f"/v1/bridges/{bridge_id}/optimal-damping",
        headers=H,
        json={"vehicle_id": TRUCK, "speed_kmh": speed_kmh, **extra},
    )
    assert r.status_code == 200, r.text
    return r.json()


def _rows(db_url) -> list[ProfileHistoryRecord]:
    from app.settings import Settings

    with session_for(Settings(database_url=db_url)) as session:
        rows = session.scalars(select(ProfileHistoryRecord).order_by(ProfileHistoryRecord.speed_index)).all()
        session.expunge_all()
        return list(rows)


def _seed_without_histories(db_url) -> str:
    """A seeded bridge as if its histories had not been made (the worker makes them)."""
    from app.settings import Settings

    bridge_id = seed_small_set(db_url)
    with session_for(Settings(database_url=db_url)) as session:
        session.execute(delete(ProfileHistoryRecord))
    return bridge_id


def test_the_worker_makes_the_histories_of_a_finished_set(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    assert [r.speed_index for r in _rows(db_url)] == [0, 1, 2]
    with _app(db_url, tmp_path / "host") as api:
        _stored(api, bridge_id)
        counts = api.app.state.caches.histories.counts
        assert (counts.db_rows, counts.computed) == (3, 0)
        assert api.app.state.caches.blocks.counts.db_blocks == 0


def test_a_stored_profiles_answer_is_the_blocks_and_its_histories_are_made_once(db_url, tmp_path):
    bridge_id = _seed_without_histories(db_url)
    with _app(db_url, tmp_path / "host") as api:
        caches = api.app.state.caches
        # none made yet: the answer comes from the blocks, the histories are made after it
        first = _stored(api, bridge_id)
        assert caches.histories.settle()
        assert caches.histories.counts.computed == 3 and caches.blocks.counts.db_blocks == 3
        got = _stored(api, bridge_id)
        assert caches.histories.counts.hits == 3
        assert got["profile_version"] == first["profile_version"] == 1
        # the same profile sent: the blocks' two-stage query
        sent = _ask(api, bridge_id, SPEED)
        assert first == {**sent, "profile_version": 1}  # the same arithmetic on the same blocks
        np.testing.assert_allclose(got["curve"]["dae"], sent["curve"]["dae"], rtol=1e-6)
        assert got["dae"] == pytest.approx(sent["dae"], rel=1e-6)
        assert got["damping_kns_m"] == pytest.approx(sent["damping_kns_m"], abs=0.01)
        again = _stored(api, bridge_id, NODES[1])  # a node already made
        assert caches.histories.counts.computed == 3 and caches.histories.counts.hits == 4
        assert again["speed_kmh"] == NODES[1]
        assert caches.blocks.counts.db_blocks == 3
    rows = _rows(db_url)
    assert [r.speed_index for r in rows] == [0, 1, 2]
    # what is stored is (18) summed over the columns, computed here from the set decoded whole
    from app.settings import Settings

    with session_for(Settings(database_url=db_url)) as session:
        rs = load_response_set(session=session, set_id=got["response_set_id"])
    s = ramp_scale_factors(rs, synthesize_profile(22.0, roughness="B", seed=5, x0_m=-11.0))
    expected = node_histories(rs, s, np.arange(3))
    for r in rows:
        h = np.frombuffer(r.data, dtype="<f4").reshape(expected.shape[1:])
        np.testing.assert_allclose(h, expected[r.speed_index], rtol=0, atol=2e-6)


def test_another_process_answers_from_the_stored_rows_and_reads_no_block(db_url, tmp_path):
    bridge_id = _seed_without_histories(db_url)
    with _app(db_url, tmp_path / "one") as first:
        _stored(first, bridge_id)
        assert first.app.state.caches.histories.settle()
        a = _stored(first, bridge_id)
    with _app(db_url, tmp_path / "other host") as second:
        b = _stored(second, bridge_id)
        counts = second.app.state.caches.histories.counts
        assert (counts.db_rows, counts.computed) == (3, 0)
        assert second.app.state.caches.blocks.counts.db_blocks == 0
        assert second.app.state.caches.blocks.counts.files_mapped == 0
    assert a == b


@pytest.mark.parametrize("damage", ["flip", "truncate", "another block"])
def test_a_damaged_or_stale_row_is_made_again_never_served(db_url, tmp_path, damage):
    from app.settings import Settings

    bridge_id = seed_small_set(db_url)
    with _app(db_url, tmp_path / "one") as first:
        expected = _stored(first, bridge_id)
    good = {r.speed_index: (r.data, r.sha256) for r in _rows(db_url)}
    with session_for(Settings(database_url=db_url)) as session:
        data = bytearray(good[1][0])
        if damage == "flip":
            data[len(data) // 2] ^= 0x40
            change = {"data": bytes(data)}
        elif damage == "truncate":
            change = {"data": bytes(data[:-4])}
        else:  # made from other bytes than the set's block now: right size and checksum
            change = {"data": bytes(np.zeros(len(data) // 4, "<f4")), "block_sha256": "0" * 64}
            import hashlib

            change["sha256"] = hashlib.sha256(change["data"]).hexdigest()
        session.execute(
            update(ProfileHistoryRecord).where(ProfileHistoryRecord.speed_index == 1).values(**change)
        )
    with _app(db_url, tmp_path / "two") as second:
        served = _stored(second, bridge_id)  # from the blocks: a refused row is never served
        assert second.app.state.caches.histories.settle()
        counts = second.app.state.caches.histories.counts
        assert (counts.replaced, counts.db_rows, counts.computed) == (1, 2, 1)
        assert second.app.state.caches.blocks.counts.db_blocks == 3
        got = _stored(second, bridge_id)
    assert served["dae"] == pytest.approx(expected["dae"], rel=1e-6)
    assert got == expected
    assert {r.speed_index: (r.data, r.sha256) for r in _rows(db_url)} == good  # stored again


def test_a_new_profile_version_gets_its_own_histories(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    rough = synthesize_profile(22.0, roughness="D", seed=9, x0_m=-11.0)
    with _app(db_url, tmp_path / "host") as api:
        before = _stored(api, bridge_id)
        r = api.put(
            f"/v1/bridges/{bridge_id}/profile",
            headers=H,
            json={"x0_m": rough.x0_m, "dx_m": rough.dx_m, "elevation_m": rough.elevation_m.tolist()},
        )
        assert r.status_code in (200, 201), r.text
        # made after the answer (a background task), before any query of the new version
        assert len(_rows(db_url)) == 6
        made = api.app.state.caches.histories.counts.computed
        after = _stored(api, bridge_id)
        assert api.app.state.caches.histories.counts.computed == made
        assert after["profile_version"] == 2 and after["dae"] > before["dae"] + 0.05
        sent = api.post(
            f"/v1/bridges/{bridge_id}/optimal-damping",
            headers=H,
            json={
                "vehicle_id": TRUCK,
                "speed_kmh": SPEED,
                "profile": {
                    "x0_m": rough.x0_m,
                    "dx_m": rough.dx_m,
                    "elevation_m": rough.elevation_m.tolist(),
                },
            },
        ).json()
        assert after["dae"] == pytest.approx(sent["dae"], rel=1e-6)
    assert len({r.profile_id for r in _rows(db_url)}) == 2


def test_a_robust_query_of_a_stored_profile_reads_the_bands_histories(db_url, tmp_path):
    bridge_id = _seed_without_histories(db_url)
    with _app(db_url, tmp_path / "host") as api:
        _stored(api, bridge_id, 81.0, speed_uncertainty_kmh=0.5)
        assert api.app.state.caches.histories.settle()
        assert api.app.state.caches.histories.counts.computed == 3
        got = _stored(api, bridge_id, 81.0, speed_uncertainty_kmh=0.5)
        assert api.app.state.caches.histories.counts.hits == 3
        sent = _ask(api, bridge_id, 81.0, speed_uncertainty_kmh=0.5)
    assert got["speed_band_kmh"] == [80.5, 81.5]
    np.testing.assert_allclose(got["curve"]["dae"], sent["curve"]["dae"], rtol=1e-6)


def test_fill_makes_every_node_and_a_store_keeps_at_most_its_bound(db_url, tmp_path):
    bridge_id = _seed_without_histories(db_url)
    with _app(db_url, tmp_path / "host") as api:
        caches = api.app.state.caches
        with session_for(api.app.state.settings) as session:
            set_id = session.scalars(select(ResponseSetRecord.id)).one()
            rs = caches.blocks.response_set(session, set_id)
            from app.service.catalog import current_profile
            from app.store.rows import profile_physics

            row = current_profile(session=session, bridge_id=bridge_id)
            profile = profile_physics(row)
            one = rs.grid.n_dampings * rs.layout.n_rows * 4
            small = HistoryStore(max_bytes=int(1.5 * one))
            assert small.fill(session, caches.blocks, rs, set_id, row.id, profile) == 3
            assert small.kept_bytes == one  # the bound holds one node's
            assert small.fill(session, caches.blocks, rs, set_id, row.id, profile) == 0  # all stored
            kept = small.ensure(session, caches.blocks, rs, set_id, row.id, [0, 1, 2])
            assert small.counts.db_rows == 2 and small.kept_bytes <= 1.5 * one
    assert [r.speed_index for r in _rows(db_url)] == [0, 1, 2]
    idx, w = speed_weights(rs, SPEED)
    assert kept is not None and sorted(kept) == sorted(idx.tolist())


def test_a_warm_stored_profile_query_runs_without_a_thread_hop_and_answers_the_same(
    db_url, tmp_path, monkeypatch
):
    """The thin path (app.api.compute): with its lookups and histories in memory a stored
    profile's query is prepared and answered on the event loop; anything missing sends it to a
    thread with a real session, the same code, the same answer."""
    import anyio.to_thread

    import app.api.compute as compute

    bridge_id = seed_small_set(db_url)
    hops: list[str] = []
    run_sync = anyio.to_thread.run_sync

    async def counted(fn, *args, **kwargs):
        hops.append(getattr(fn, "__name__", type(fn).__name__))
        return await run_sync(fn, *args, **kwargs)

    monkeypatch.setattr(compute.anyio.to_thread, "run_sync", counted)
    with _app(db_url, tmp_path / "host") as api:
        caches = api.app.state.caches
        cold = _stored(api, bridge_id)
        assert hops, "a cold query reads the database in a thread"
        hops.clear()
        warm = _stored(api, bridge_id)
        assert hops == []
        assert warm == cold
        assert caches.histories.counts.hits == 3
        caches.lookups.clear()  # as after LOOKUP_TTL_S: the lookups are read again, in a thread
        again = _stored(api, bridge_id)
        assert len(hops) == 1 and again == cold
        assert caches.histories.counts.hits == 6
        hops.clear()
        # a robust query's arithmetic (~10x a plain one) stays off the event loop
        _stored(api, bridge_id, 81.0, speed_uncertainty_kmh=0.5)
        assert hops == ["answer"]
        hops.clear()
        sent = _ask(api, bridge_id, SPEED)  # a sent profile reads blocks: always in threads
        assert len(hops) == 2
    np.testing.assert_allclose(warm["curve"]["dae"], sent["curve"]["dae"], rtol=1e-6)


def test_memory_only_work_stops_before_the_database_and_leaves_no_trace(db_url, tmp_path):
    from app.service.queries import prepare_optimal_damping
    from app.store.db import MEMORY_ONLY, NeedsDatabase

    bridge_id = seed_small_set(db_url)
    with pytest.raises(NeedsDatabase):
        MEMORY_ONLY.execute(select(ResponseSetRecord))
    with _app(db_url, tmp_path / "host") as api:
        caches = api.app.state.caches
        ask = dict(
            caches=caches,
            bridge_id=bridge_id,
            vehicle_id=TRUCK,
            profile=None,
            speed_kmh=SPEED,
            passive_damping_kns_m=15.0,
        )
        with pytest.raises(NeedsDatabase):
            prepare_optimal_damping(MEMORY_ONLY, **ask)
        # nothing half-loaded was remembered: the real query reads what a first query reads
        assert caches.histories.counts.hits == 0 and caches.blocks.counts.headers == 0
        expected = _stored(api, bridge_id)
        prepared = prepare_optimal_damping(MEMORY_ONLY, **ask)
        assert prepared.histories is not None and sorted(prepared.histories) == [0, 1, 2]
        assert prepared.response_set_id == expected["response_set_id"]
