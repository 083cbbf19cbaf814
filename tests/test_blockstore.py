"""The block store (app.store.blockstore): a query reads only its speed stencil's blocks; processes of a
host share the block files; a damaged, foreign or lost file is made again from the database and
never served; two requests for one missing block read it once; a cold read does not hold up a
query whose blocks are mapped."""

from __future__ import annotations

import hashlib
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

import app.store.blockstore as blockstore
from app.api.main import create_app
from app.physics.response_codec import ResponseFormatError, decode_block, decode_split_block, encode_block
from app.physics.responses import ResponseBlock, SplitBlock
from app.settings import Settings
from app.store.blockstore import SUFFIX, map_block_file, write_block_file
from app.store.db import session_for
from app.store.sets import load_response_set
from tests.support.seeding import live_grid, seed_small_set, seeded_profile_body
from tests.support.servers import LIVE_ADMIN

H = {"X-API-Key": LIVE_ADMIN}
TRUCK = "harris2007-5axle"
NODES = [float(v) for v in live_grid().speed_nodes_kmh()]  # 80, 80.9975, 82 km/h


def _app(db_url: str, cache_dir: Path, **settings) -> TestClient:
    return TestClient(
        create_app(
            Settings(
                database_url=db_url,
                admin_api_key=LIVE_ADMIN,
                cache_dir=str(cache_dir),
                rate_limit_per_s=0,
                **settings,
            )
        )
    )


# the profile seed_small_set stores, sent in the body: a sent profile's query reads blocks (a
# stored profile's reads its histories, app.store.histories: tests/test_histories.py)
SENT_BODY = seeded_profile_body()


def _ask(api: TestClient, bridge_id: str, speed_kmh: float, **extra) -> dict:
    r = api.post(
        f"/v1/bridges/{bridge_id}/optimal-damping",
        headers=H,
        json={"vehicle_id": TRUCK, "speed_kmh": speed_kmh, "profile": SENT_BODY, **extra},
    )
    assert r.status_code == 200, r.text
    return r.json()


def _files(directory: Path) -> list[Path]:
    return sorted(directory.rglob(f"*{SUFFIX}"))


def test_a_block_file_round_trips_and_refuses_what_it_is_not(tmp_path):
    rng = np.random.default_rng(3)
    block = SplitBlock(
        2,
        81.5,
        rng.integers(-32767, 32767, size=(3, 7, 5)).astype(np.int16),  # 210 bytes: the next is aligned
        rng.integers(-32767, 32767, size=(3, 9, 5)).astype(np.int16),
        rng.uniform(1e-5, 1e-4, size=(3, 5)).astype(np.float32),
        rng.normal(size=(3, 4, 6)).astype(np.float32),
    )
    path = tmp_path / "s" / f"00002-{'ab' * 8}{SUFFIX}"
    size, file_sha256 = write_block_file(path, "s", "ab" * 32, block)
    assert size == path.stat().st_size and not [p for p in path.parent.iterdir() if p != path]
    assert file_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    back, identity = map_block_file(path, "s", 2, "ab" * 32, file_sha256)
    assert identity[2] == size
    for name in ("coarse", "fine", "scale", "entry_by_ramp"):
        np.testing.assert_array_equal(getattr(back, name), getattr(block, name))
        assert getattr(back, name).dtype == getattr(block, name).dtype
    assert (back.speed_index, back.speed_kmh) == (2, 81.5) and not back.fine.flags.writeable
    with pytest.raises(ResponseFormatError, match="another block"):
        map_block_file(path, "s", 2, "cd" * 32, file_sha256)  # made from other stored bytes
    with pytest.raises(ResponseFormatError, match="another block"):
        map_block_file(path, "other-set", 2, "ab" * 32, file_sha256)
    with pytest.raises(ResponseFormatError, match="database's digest"):
        map_block_file(path, "s", 2, "ab" * 32, None)  # nothing to check it against: refused
    data = bytearray(path.read_bytes())
    data[-(32 + 3)] ^= 0x10  # one bit of the entry array (288 bytes, then 32 of padding)
    path.write_bytes(bytes(data))
    with pytest.raises(ResponseFormatError, match="database's digest"):
        map_block_file(path, "s", 2, "ab" * 32, file_sha256)
    damaged, _ = map_block_file(
        path, "s", 2, "ab" * 32, file_sha256, checked_before=lambda _: True
    )  # as asked
    assert not np.array_equal(damaged.entry, block.entry)
    path.write_bytes(bytes(data[:-8]))
    with pytest.raises(ResponseFormatError, match="bytes"):
        map_block_file(path, "s", 2, "ab" * 32, file_sha256, checked_before=lambda _: True)
    with pytest.raises(FileNotFoundError):
        map_block_file(tmp_path / "none.blk", "s", 2, "ab" * 32, file_sha256)


@pytest.mark.parametrize("codec", ["int16", "float32"])
def test_a_split_block_gives_the_decoded_blocks_rows_times_a_vector(codec):
    rng = np.random.default_rng(8)
    moment = rng.normal(size=(4, 30, 11)).astype(np.float32) * rng.uniform(0.1, 10, size=(1, 1, 11))
    stored = encode_block(
        ResponseBlock(1, 70.0, moment.astype(np.float32), np.zeros((4, 3, 2), np.float32)), codec
    )
    whole, split = decode_block(stored), decode_split_block(stored, 12)
    as_stored = np.int16 if codec == "int16" else np.float32
    assert split.coarse.dtype == as_stored and split.fine.dtype == as_stored  # nothing decoded
    z = rng.normal(size=(4, 11)).astype(np.float32)
    for rows in (
        slice(None),
        slice(0, 12),
        slice(3, 9),
        slice(12, 30),
        slice(20, 25),
        slice(10, 15),
        slice(5, 5),
    ):
        expected = np.einsum("prc,pc->pr", whole.moment[:, rows].astype(np.float64), z)
        got = split.rows_dot(rows, z)
        assert got.shape == expected.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, expected, rtol=2e-5, atol=2e-5 * np.abs(expected).max(initial=1.0))
        np.testing.assert_allclose(
            whole.rows_dot(rows, z), expected, rtol=2e-5, atol=2e-5 * np.abs(expected).max(initial=1.0)
        )
    with pytest.raises(ValueError, match="contiguous"):
        split.rows_dot(slice(0, 30, 2), z)
    with pytest.raises(ResponseFormatError, match="coarse"):
        decode_split_block(stored, 31)


def test_a_query_reads_its_stencil_only_and_the_answer_is_the_whole_sets(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    with _app(db_url, tmp_path / "host") as api:
        store = api.app.state.caches.blocks
        at_node = _ask(api, bridge_id, NODES[2])
        assert store.counts.db_blocks == 1 and len(_files(tmp_path / "host")) == 1
        between = _ask(api, bridge_id, 81.3)
        # cubic Lagrange needs 4 nodes, the set has 3: all of them, the one already mapped reused
        assert store.counts.db_blocks == 3 and store.counts.files_mapped == 3
        shown = api.get("/v1/block-store", headers=H).json()
        assert shown["counts"]["db_blocks"] == 3 and shown["directory_bytes"] == store.directory_bytes() > 0
        assert shown["mapped_bytes"] == store.mapped_bytes and shown["directory"] == str(tmp_path / "host")
    # the same numbers as the engine on the set decoded whole, apart from the store
    from app.physics.dae import dae_curve
    from app.service.queries import road_profile

    with session_for(api.app.state.settings) as session:
        rs = load_response_set(session=session, set_id=at_node["response_set_id"])
        caches = api.app.state.caches
        profile, _, _ = road_profile(session, caches, bridge_id, TRUCK, None)
    for speed, got in ((NODES[2], at_node), (81.3, between)):
        expected = dae_curve(rs, profile, speed)
        # the fine rows stay int16 with their scale in the query's vector: float32 rounding apart
        np.testing.assert_allclose(got["curve"]["dae"], expected.dae, rtol=1e-6)
        assert got["dae"] == pytest.approx(expected.dae_optimal, rel=1e-6)
        assert got["damping_kns_m"] == pytest.approx(expected.optimal_damping_kns_m, abs=0.01)


def test_processes_of_a_host_share_the_files_and_a_second_reads_no_block(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as first, _app(db_url, host) as second:
        a = _ask(first, bridge_id, 81.3)
        b = _ask(second, bridge_id, 81.3)
        assert a == b
        assert first.app.state.caches.blocks.counts.db_blocks == 3
        assert second.app.state.caches.blocks.counts.db_blocks == 0  # mapped the first's files
        assert second.app.state.caches.blocks.counts.files_mapped == 3


@pytest.mark.parametrize("damage", ["flip", "truncate", "foreign", "lost directory"])
def test_a_damaged_foreign_or_lost_file_is_made_again_never_served(db_url, tmp_path, damage):
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as api:
        store = api.app.state.caches.blocks
        good = {speed: _ask(api, bridge_id, speed) for speed in NODES}
        files = _files(host)
        assert len(files) == 3 and store.counts.db_blocks == 3
        target = files[1]  # node 1's file
        if damage == "flip":
            data = bytearray(target.read_bytes())
            data[len(data) // 2] ^= 0x01
            target.write_bytes(bytes(data))
        elif damage == "truncate":
            target.write_bytes(target.read_bytes()[:-100])
        elif damage == "foreign":  # another node's whole, sound file under this node's name
            shutil.copyfile(files[0], target)
        else:
            shutil.rmtree(host)
        store.forget()  # as a process that starts now: it maps the files again
        for speed in NODES:
            assert _ask(api, bridge_id, speed) == good[speed]
        replaced, reread = (0, 3) if damage == "lost directory" else (1, 1)
        assert (store.counts.files_replaced, store.counts.db_blocks - 3) == (replaced, reread)
        assert len(_files(host)) == 3
        for path in _files(host):  # every file is sound again
            map_block_file(path, path.parent.name, int(path.name[:5]), *_digests_of(api, path))


def _digests_of(api: TestClient, path: Path) -> tuple[str, str]:
    """The database's SHA-256 of the stored block whose file ``path`` is, and of the file."""
    from sqlalchemy import select

    from app.store.tables import ResponseBlockRecord

    with session_for(api.app.state.settings) as session:
        sha, file_sha = session.execute(
            select(ResponseBlockRecord.sha256, ResponseBlockRecord.file_sha256).where(
                ResponseBlockRecord.set_id == path.parent.name,
                ResponseBlockRecord.speed_index == int(path.name[:5]),
            )
        ).one()
        return sha, file_sha


def test_requests_for_one_missing_block_read_it_once(db_url, tmp_path, monkeypatch):
    bridge_id = seed_small_set(db_url)
    n = 6
    with _app(db_url, tmp_path / "host") as api:
        store = api.app.state.caches.blocks
        decode = blockstore.decode_split_block
        all_waiting = threading.Event()

        def slow_decode(data, *args, **options):
            # hold the first reader until every other request waits on the block's lock
            assert all_waiting.wait(30), f"only {store.counts.waits} requests waited"
            return decode(data, *args, **options)

        monkeypatch.setattr(blockstore, "decode_split_block", slow_decode)
        results: list[dict] = []
        errors: list[BaseException] = []

        def ask() -> None:
            try:
                results.append(_ask(api, bridge_id, NODES[0]))
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=ask) for _ in range(n)]
        for t in threads:
            t.start()
        _wait(lambda: store.counts.waits == n - 1)
        all_waiting.set()
        for t in threads:
            t.join(60)
        assert not errors and len(results) == n and all(r == results[0] for r in results)
        assert store.counts.db_blocks == 1 and store.counts.waits == n - 1


def test_a_cold_read_does_not_hold_up_a_query_whose_blocks_are_mapped(db_url, tmp_path, monkeypatch):
    hot = seed_small_set(db_url)
    cold = seed_small_set(db_url)
    with _app(db_url, tmp_path / "host") as api:
        store = api.app.state.caches.blocks
        expected = _ask(api, hot, NODES[0])  # the hot bridge's block is mapped
        decode = blockstore.decode_split_block
        reading, release = threading.Event(), threading.Event()

        def stuck_decode(data, *args, **options):
            reading.set()
            assert release.wait(60)
            return decode(data, *args, **options)

        monkeypatch.setattr(blockstore, "decode_split_block", stuck_decode)
        cold_answer: list[dict] = []
        reader = threading.Thread(target=lambda: cold_answer.append(_ask(api, cold, NODES[0])))
        reader.start()
        try:
            assert reading.wait(30)  # the cold query is inside its database read now
            # while it is stuck there, the hot bridge is answered, and from memory
            for _ in range(3):
                assert _ask(api, hot, NODES[0]) == expected
            assert store.counts.db_blocks == 1 and reader.is_alive()
        finally:
            release.set()
            reader.join(60)
        assert cold_answer and store.counts.db_blocks == 2


def test_a_query_whose_blocks_exceed_the_cache_is_refused_before_any_read(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    with _app(db_url, tmp_path / "probe") as probe:
        _ask(probe, bridge_id, NODES[0])
        one = probe.app.state.caches.blocks.directory_bytes()
    with _app(db_url, tmp_path / "host", cache_bytes=int(2.5 * one)) as api:
        assert _ask(api, bridge_id, NODES[0])  # one block fits
        r = api.post(
            f"/v1/bridges/{bridge_id}/optimal-damping",
            headers=H,
            json={"vehicle_id": TRUCK, "speed_kmh": 81.3, "profile": SENT_BODY},  # three blocks do not
        )
        assert r.status_code == 503 and "BFD_CACHE_BYTES" in r.json()["detail"], r.text
        assert api.app.state.caches.blocks.counts.db_blocks == 1


def _wait(condition, timeout_s: float = 30.0) -> None:
    from tests.support.servers import wait_until

    wait_until(condition, timeout_s=timeout_s, what="the condition")


def test_a_process_maps_at_most_its_bound_and_maps_a_file_again_without_the_database(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    with _app(db_url, tmp_path / "probe") as probe:
        _ask(probe, bridge_id, NODES[0])
        one = probe.app.state.caches.blocks.mapped_bytes
    with _app(db_url, tmp_path / "host", cache_mapped_bytes=int(1.5 * one)) as api:
        store = api.app.state.caches.blocks
        first = {speed: _ask(api, bridge_id, speed) for speed in NODES}
        assert store.mapped_bytes <= 1.5 * one and store.directory_bytes() > 2.5 * one  # files stay
        assert _ask(api, bridge_id, NODES[0]) == first[NODES[0]]  # let go, mapped again
        assert (store.counts.db_blocks, store.counts.files_mapped) == (3, 4)


def test_a_query_reads_the_blocks_it_was_given_even_once_the_process_let_them_go(db_url, tmp_path):
    from app.physics.dae import dae_curve
    from app.service.queries import response_set, road_profile

    bridge_id = seed_small_set(db_url)
    with _app(db_url, tmp_path / "host") as api:
        expected = _ask(api, bridge_id, 81.3)
        caches = api.app.state.caches
        store = caches.blocks
        with session_for(api.app.state.settings) as session:
            rs = response_set(session, caches, expected["response_set_id"], 81.3)
            profile, _, _ = road_profile(session, caches, bridge_id, TRUCK, None)
        store.forget()  # every mapping let go, as the process's bound would
        shutil.rmtree(tmp_path / "host")  # and no file to map again
        counts = (store.counts.db_blocks, store.counts.files_mapped)
        got = dae_curve(rs, profile, 81.3)  # in the query lane: no lookup, no read
        assert (store.counts.db_blocks, store.counts.files_mapped) == counts
        assert got.dae.tolist() == expected["curve"]["dae"]


def test_a_request_waiting_for_its_loads_holds_no_connection_they_need(db_url, tmp_path):
    """A pool of one connection, held by the request's session (it has read something): the loads
    of its blocks, each on its own session, need that connection.  Without giving it back first
    this waited out the pool's timeout (and, under load, every request held one)."""
    from contextlib import contextmanager

    from sqlalchemy import create_engine, select
    from sqlalchemy.orm import sessionmaker

    from app.store.tables import ResponseSetRecord

    seed_small_set(db_url)
    engine = create_engine(db_url, pool_size=1, max_overflow=0, pool_timeout=3)
    factory = sessionmaker(engine)

    @contextmanager
    def opener():
        with factory() as session, session.begin():
            yield session

    store = blockstore.BlockStore(tmp_path / "host", 2**30, opener)
    with factory() as session:
        set_id = session.scalars(select(ResponseSetRecord.id)).one()  # the connection is now held
        blocks = store.ensure(session, set_id, [0, 1, 2])
    assert sorted(blocks) == [0, 1, 2] and store.counts.db_blocks == 3
    engine.dispose()


def test_two_processes_of_a_host_read_a_missing_block_once(db_url, tmp_path, monkeypatch):
    """Two stores over one directory open their own lock files, as two processes would."""
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as first, _app(db_url, host) as second:
        decode, lock = blockstore.decode_split_block, blockstore._host_lock
        entered, release = [], threading.Event()

        def held_decode(data, *args, **options):
            assert release.wait(60)
            return decode(data, *args, **options)

        def counted_lock(path):
            entered.append(path)
            return lock(path)

        monkeypatch.setattr(blockstore, "decode_split_block", held_decode)
        monkeypatch.setattr(blockstore, "_host_lock", counted_lock)
        answers: list[dict] = []
        threads = [
            threading.Thread(target=lambda a=a: answers.append(_ask(a, bridge_id, NODES[0])))
            for a in (first, second)
        ]
        threads[0].start()
        _wait(lambda: len(entered) == 1)  # the first holds the block's lock, reading it
        threads[1].start()
        _wait(lambda: len(entered) == 2)  # the second waits on that lock
        release.set()
        for t in threads:
            t.join(60)
        assert len(answers) == 2 and answers[0] == answers[1]
        reads = [a.app.state.caches.blocks.counts.db_blocks for a in (first, second)]
        assert sorted(reads) == [0, 1], reads  # the second mapped the file the first wrote


def test_a_full_cache_is_not_scanned_again_at_every_block_written(tmp_path):
    from app.store.blockstore import EVICT_TO, BlockStore

    rng = np.random.default_rng(4)

    def block(i: int) -> SplitBlock:
        return SplitBlock(
            i,
            80.0,
            rng.integers(-9, 9, size=(2, 8, 8)).astype(np.int16),
            rng.integers(-9, 9, size=(2, 24, 8)).astype(np.int16),
            np.ones((2, 8), np.float32),
            np.zeros((2, 4, 2), np.float32),
        )

    size, _ = write_block_file(tmp_path / "probe.blk", "s", "ab" * 32, block(0))
    now = [0.0]
    store = BlockStore(tmp_path / "host", 20 * size, lambda: None, clock=lambda: now[0])  # type: ignore[arg-type,return-value]
    for i in range(200):
        path = tmp_path / "host" / "s" / f"{i:05d}-{'ab' * 8}{SUFFIX}"
        write_block_file(path, "s", "ab" * 32, block(i))
        store._evict_files(keep=path, incoming=size)
        assert store.directory_bytes() <= store.max_bytes
    # over the bound, a scan deletes down to EVICT_TO of it: one scan per ~2 files written here,
    # not one per file; and the newest files are the ones kept
    assert store.counts.scans <= 200 / ((1 - EVICT_TO) * 20) + 2
    kept = sorted(int(p.name[:5]) for p in _files(tmp_path / "host"))
    assert kept[-1] == 199 and len(kept) >= EVICT_TO * 20 and kept == list(range(kept[0], 200))


def test_a_cache_directory_that_cannot_be_written_costs_memory_not_the_answer(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    (tmp_path / "a-file").write_text("not a directory")
    with _app(db_url, tmp_path / "a-file" / "cache") as api:
        store = api.app.state.caches.blocks
        first = _ask(api, bridge_id, 81.3)
        assert store.counts.files_unwritten == store.counts.db_blocks == 3
        again = _ask(api, bridge_id, 81.3)
        assert store.counts.db_blocks == 3 and again == first  # from this process's memory
        assert store.mapped_bytes > 0
        shown = api.get("/v1/block-store", headers=H)
        assert shown.status_code == 200 and shown.json()["counts"]["files_unwritten"] == 3
    with _app(db_url, tmp_path / "host") as api:
        assert _ask(api, bridge_id, 81.3) == first
