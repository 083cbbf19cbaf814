"""The host's block cache trusts nothing it did not make (app.store.cachedir, app.store.blockstore): a
directory another account planted or can write is never used; files are private and never opened
through a symbolic link; a block file is checked against the database's digest of it, never one it
carries, so a forged file is neither served nor turned into stored histories."""

from __future__ import annotations

import json
import logging
import os
import stat
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select, update

import app.store.blockstore as blockstore
import app.store.cachedir as cachedir
from app.physics.response_codec import decode_split_block, response_set_from_header
from app.physics.responses import SplitBlock
from app.settings import Settings
from app.store.cachedir import UntrustedDirectory, cache_directory, default_candidates, trusted_directory
from app.store.db import session_for
from app.store.tables import ProfileHistoryRecord, ResponseBlockRecord, ResponseSetRecord
from tests.support.seeding import seed_small_set
from tests.test_blockstore import NODES, TRUCK, H, _app, _ask, _files

NOBODY = 65534
STORED_QUERY = {"vehicle_id": TRUCK, "speed_kmh": 81.3}  # the bridge's stored profile: its histories
as_root = pytest.mark.skipif(os.geteuid() != 0, reason="another account's directory needs root to make")


def _as_nobody(*command: str) -> None:
    """``command`` run as another account of the host (the attacker)."""
    subprocess.run(list(command), user=NOBODY, group=NOBODY, extra_groups=[], cwd="/", check=True, timeout=60)


@pytest.fixture
def sticky(tmp_path):
    """A world-writable sticky directory that stands for /dev/shm or /tmp, reachable by others."""
    path = Path(tempfile.mkdtemp(prefix="bfd-test-sticky-", dir="/tmp"))
    path.chmod(0o1777)
    yield path
    subprocess.run(["rm", "-rf", str(path)], check=False, timeout=60)


def _forge(db_url: str, target: Path) -> None:
    """What the attacker did: the node's file rewritten whole and self-consistent (the store's own
    writer, so every check the file can make of itself passes) with its rows' scale times 5."""
    set_id, i = target.parent.name, int(target.name[:5])
    with session_for(Settings(database_url=db_url)) as session:
        data, sha = session.execute(
            select(ResponseBlockRecord.data, ResponseBlockRecord.sha256).where(
                ResponseBlockRecord.set_id == set_id, ResponseBlockRecord.speed_index == i
            )
        ).one()
        header = session.get(ResponseSetRecord, set_id).header
    genuine = decode_split_block(bytes(data), response_set_from_header(json.loads(header)).layout.n_coarse)
    forged = SplitBlock(
        i, genuine.speed_kmh, genuine.coarse, genuine.fine, genuine.scale * 5, genuine.entry_by_ramp
    )
    blockstore.write_block_file(target, set_id, sha, forged)


def test_a_forged_block_file_is_never_served(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as api:
        store = api.app.state.caches.blocks
        genuine = {speed: _ask(api, bridge_id, speed) for speed in NODES}
        target = _files(host)[1]
        _forge(db_url, target)
        store.forget()  # as a process that starts now
        for speed in NODES:
            assert _ask(api, bridge_id, speed) == genuine[speed]
        assert store.counts.files_replaced == 1 and store.counts.db_blocks == 4
    with _app(db_url, host) as other:  # another process of the host maps the file made again
        assert _ask(other, bridge_id, NODES[1]) == genuine[NODES[1]]
        assert other.app.state.caches.blocks.counts.db_blocks == 0


def test_histories_are_made_only_from_checked_block_bytes(db_url, tmp_path):
    """The attack's lasting harm: a profile's histories stored in the database from a forged
    block would outlive a clean cache.  Here every block file is forged before any history exists."""
    from sqlalchemy import delete

    bridge_id = seed_small_set(db_url)
    with session_for(Settings(database_url=db_url)) as session:
        session.execute(delete(ProfileHistoryRecord))
    host = tmp_path / "host"
    with _app(db_url, host) as api:
        store, histories = api.app.state.caches.blocks, api.app.state.caches.histories
        sent = _ask(api, bridge_id, 81.3)  # a sent profile (the stored one's samples): blocks only
        for target in _files(host):
            _forge(db_url, target)
        store.forget()
        r = api.post(
            f"/v1/bridges/{bridge_id}/optimal-damping",
            headers=H,
            json={"vehicle_id": TRUCK, "speed_kmh": 81.3},
        )
        assert r.status_code == 200, r.text
        assert histories.settle() and histories.counts.computed == 3
    with _app(db_url, tmp_path / "clean") as fresh:  # a clean cache: the stored rows alone
        r = fresh.post(
            f"/v1/bridges/{bridge_id}/optimal-damping",
            headers=H,
            json={"vehicle_id": TRUCK, "speed_kmh": 81.3},
        )
        assert r.status_code == 200, r.text
        assert fresh.app.state.caches.histories.counts.db_rows == 3
        assert fresh.app.state.caches.blocks.counts.db_blocks == 0
        got = r.json()
        np.testing.assert_allclose(got["curve"]["dae"], sent["curve"]["dae"], rtol=1e-6)
        assert got["dae"] == pytest.approx(sent["dae"], rel=1e-6)


def test_a_block_whose_file_digest_the_database_lacks_is_read_from_the_database(db_url, tmp_path):
    """Rows stored before file digests existed: a file already there is not trusted; the block is
    read and checked once, its file made again and the digest stored for every other process."""
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as api:
        good = _ask(api, bridge_id, 81.3)
    with session_for(Settings(database_url=db_url)) as session:
        stored = session.scalars(
            select(ResponseBlockRecord.file_sha256).order_by(ResponseBlockRecord.speed_index)
        ).all()
        assert len(stored) == 3 and all(stored)  # the first process stored them
        session.execute(update(ResponseBlockRecord).values(file_sha256=None))
    with _app(db_url, host) as api:
        assert _ask(api, bridge_id, 81.3) == good
        assert api.app.state.caches.blocks.counts.db_blocks == 3
    with session_for(Settings(database_url=db_url)) as session:
        assert (
            session.scalars(
                select(ResponseBlockRecord.file_sha256).order_by(ResponseBlockRecord.speed_index)
            ).all()
            == stored
        )
    with _app(db_url, host) as api:
        assert _ask(api, bridge_id, 81.3) == good
        assert api.app.state.caches.blocks.counts.db_blocks == 0


def test_the_cache_is_private_and_its_files_are_never_opened_through_a_link(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as api:
        _ask(api, bridge_id, 81.3)
    directories = [host, *(p for p in host.rglob("*") if p.is_dir())]
    files = [p for p in host.rglob("*") if p.is_file()]
    assert len(directories) == 2 and {p.suffix for p in files} == {".blk", ".lock"}
    assert {stat.S_IMODE(p.lstat().st_mode) for p in directories} == {0o700}
    assert {stat.S_IMODE(p.lstat().st_mode) for p in files} == {0o600}
    # a lock's name made a link to a place elsewhere: nothing is made there
    lock = next(p for p in files if p.suffix == ".lock")
    lock.unlink()
    elsewhere = tmp_path / "elsewhere"
    lock.symlink_to(elsewhere)
    with blockstore._host_lock(lock):
        pass
    assert not elsewhere.exists()
    # a block file's name made a link to a sound file: refused, not followed
    block = next(p for p in files if p.suffix == ".blk")
    real = tmp_path / "real.blk"
    block.rename(real)
    block.symlink_to(real)
    with pytest.raises(OSError):
        blockstore.map_block_file(block, block.parent.name, int(block.name[:5]), "x", "y")
    block.unlink()
    real.rename(block)
    block.chmod(0o644)  # readable by others: not a file this service made
    with pytest.raises(blockstore.ResponseFormatError, match="private"):
        blockstore.map_block_file(block, block.parent.name, int(block.name[:5]), "x", "y")


@pytest.mark.parametrize(
    "planted",
    [pytest.param("by another account", marks=as_root), "writable by others", "a symbolic link"],
)
def test_a_planted_default_directory_is_refused_and_the_next_place_taken(
    sticky, tmp_path, monkeypatch, caplog, planted
):
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache-home"))
    monkeypatch.setattr(cachedir, "SHM", sticky)
    uid = os.geteuid()
    place = sticky / f"bfd-blocks-{uid}" / "db1"
    assert default_candidates("db1", 1)[0] == place  # the place anyone can compute
    if planted == "by another account":
        _as_nobody("mkdir", "-m", "700", "-p", str(place))
    elif planted == "writable by others":
        place.mkdir(parents=True)
        place.chmod(0o777)
    else:  # the per-user directory itself a link to a place of the attacker's choosing
        (tmp_path / "elsewhere").mkdir(mode=0o700)
        _link(tmp_path / "elsewhere", place.parent)
    with caplog.at_level(logging.WARNING, logger="app.store.cachedir"):
        chosen = cache_directory(None, "db1", 1)
    assert chosen is not None and chosen.path == tmp_path / "cache-home" / "bfd-blocks" / "db1"
    assert f"not using {place}" in caplog.text
    assert not (tmp_path / "elsewhere" / "db1").exists()
    assert stat.S_IMODE(chosen.path.stat().st_mode) == 0o700 and chosen.path.stat().st_uid == uid


@as_root
def test_a_configured_directory_is_checked_the_same_way(sticky, tmp_path, db_url, caplog):
    """BFD_CACHE_DIR under a directory another account owns: refused, the blocks kept in memory,
    and the answers the same."""
    _as_nobody("mkdir", "-m", "755", str(sticky / "theirs"))
    with caplog.at_level(logging.WARNING):
        assert cache_directory(str(sticky / "theirs" / "cache"), "db1", 1) is None
    assert "owned by uid 65534" in caplog.text
    bridge_id = seed_small_set(db_url)
    with _app(db_url, tmp_path / "host") as api:
        good = _ask(api, bridge_id, 81.3)
    with _app(db_url, sticky / "theirs" / "cache") as api:
        assert _ask(api, bridge_id, 81.3) == good
        store = api.app.state.caches.blocks
        assert store.counts.files_unwritten == store.counts.db_blocks == 3
        assert api.get("/v1/block-store", headers=H).json()["directory_bytes"] == 0
    assert not (sticky / "theirs" / "cache").exists()


def _link(target: Path, at: Path) -> None:
    """A symbolic link ``at`` -> ``target`` made by another account (by this one when not root)."""
    if os.geteuid() == 0:
        _as_nobody("ln", "-s", str(target), str(at))
    else:
        at.symlink_to(target)


def test_a_link_of_another_accounts_anywhere_on_the_path_is_refused_and_nothing_made(
    sticky, tmp_path, monkeypatch
):
    victim = tmp_path / "victim"  # a directory of this service's, or / itself
    victim.mkdir(mode=0o700)
    _link(victim, sticky / "link")
    for path in (sticky / "link", sticky / "link" / "cache", sticky / "link" / "a" / "b"):
        with pytest.raises(UntrustedDirectory, match="symbolic link of uid"):
            trusted_directory(path)
    assert list(victim.iterdir()) == []
    monkeypatch.setattr(cachedir, "SHM", tmp_path / "no-shm")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(sticky / "link"))  # a runtime directory the attacker names
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache-home"))
    chosen = cache_directory(None, "db1", 1)
    assert chosen is not None and chosen.path.is_relative_to(tmp_path / "cache-home")
    assert list(victim.iterdir()) == []


@as_root
def test_roots_links_are_followed_and_the_target_checked_from_the_top(tmp_path, sticky):
    (tmp_path / "real").mkdir()
    (tmp_path / "via").symlink_to(tmp_path / "real")  # root's, as /var/run -> /run
    assert trusted_directory(tmp_path / "via" / "cache").path == tmp_path / "real" / "cache"
    (tmp_path / "to-theirs").symlink_to(sticky / "theirs")
    _as_nobody("mkdir", "-m", "755", str(sticky / "theirs"))
    with pytest.raises(UntrustedDirectory, match="owned by uid 65534"):
        trusted_directory(tmp_path / "to-theirs" / "cache")


@as_root
def test_every_directory_up_to_the_root_is_checked(sticky):
    """A directory of root's inside another account's can be renamed away by that account: the
    walk does not stop at the first directory root owns."""
    _as_nobody("mkdir", "-m", "755", str(sticky / "theirs"))
    (sticky / "theirs" / "roots").mkdir(mode=0o755)
    with pytest.raises(UntrustedDirectory, match="owned by uid 65534"):
        trusted_directory(sticky / "theirs" / "roots" / "cache")
    assert not (sticky / "theirs" / "roots" / "cache").exists()


def test_a_name_that_changes_under_the_check_is_a_refusal_not_an_error(tmp_path, monkeypatch):
    """A link that another account makes and removes again, over and over: whatever the walk
    meets, it answers with a refusal (it was a FileNotFoundError that stopped the service)."""
    (tmp_path / "flicker").symlink_to(tmp_path)
    real_lstat = os.lstat

    def vanished(path, *args, **kwargs):
        if kwargs.get("dir_fd") is not None:
            raise FileNotFoundError(2, "No such file or directory", str(path))
        return real_lstat(path, *args, **kwargs)

    monkeypatch.setattr(os, "lstat", vanished)
    with pytest.raises(UntrustedDirectory):
        trusted_directory(tmp_path / "flicker" / "cache")


def test_the_directory_rules(tmp_path, sticky):
    made = trusted_directory(tmp_path / "a" / "b")  # missing parents made 0700 too
    assert made.path == tmp_path / "a" / "b"
    assert {stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "a", tmp_path / "a" / "b")} == {0o700}
    (tmp_path / "wide").mkdir(mode=0o755)
    (tmp_path / "wide").chmod(0o755)
    trusted_directory(tmp_path / "wide")  # ours and not writable by others: narrowed to 0700
    assert stat.S_IMODE((tmp_path / "wide").stat().st_mode) == 0o700
    open_parent = tmp_path / "open"
    open_parent.mkdir()
    open_parent.chmod(0o777)  # anyone could rename the cache away and put another in its place
    with pytest.raises(UntrustedDirectory, match="writable by others and not sticky"):
        trusted_directory(open_parent / "cache")
    (tmp_path / "group").mkdir()
    (tmp_path / "group").chmod(0o770)
    with pytest.raises(UntrustedDirectory, match="writable by its group"):
        trusted_directory(tmp_path / "group")
    (tmp_path / "file").write_text("")
    with pytest.raises(UntrustedDirectory, match="not a directory"):
        trusted_directory(tmp_path / "file")
    with pytest.raises(UntrustedDirectory, match="not a directory"):
        trusted_directory(tmp_path / "file" / "cache")
    assert trusted_directory(sticky / "mine").path == sticky / "mine"  # sticky parents are fine


def test_a_lost_directory_is_made_again_and_a_replaced_one_is_checked(db_url, tmp_path):
    bridge_id = seed_small_set(db_url)
    host = tmp_path / "host"
    with _app(db_url, host) as api:
        store = api.app.state.caches.blocks
        good = _ask(api, bridge_id, 81.3)
        subprocess.run(["rm", "-rf", str(host)], check=True, timeout=60)
        host.mkdir(mode=0o777)  # made again meanwhile, open to anyone
        host.chmod(0o777)
        store.forget()
        assert _ask(api, bridge_id, 81.3) == good
        assert store.counts.files_unwritten == 3 and not _files(host)  # not written there
        subprocess.run(["rm", "-rf", str(host)], check=True, timeout=60)
        store.forget()
        assert _ask(api, bridge_id, 81.3) == good
        assert len(_files(host)) == 3 and stat.S_IMODE(host.stat().st_mode) == 0o700


def test_the_default_places_are_per_user_and_a_runtime_directory_comes_first(monkeypatch, tmp_path):
    monkeypatch.delenv("BFD_CACHE_DIR", raising=False)
    uid = os.geteuid()
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "run"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache-home"))
    home = tmp_path / "cache-home" / "bfd-blocks" / "db1"
    shm = tmp_path / "shm"
    shm.mkdir()
    room = os.statvfs(shm).f_bavail * os.statvfs(shm).f_frsize
    elsewhere = Path(tempfile.gettempdir()) / f"bfd-blocks-{uid}" / "db1"
    assert default_candidates("db1", room // 2, shm) == [
        tmp_path / "run" / "bfd-blocks" / "db1",
        shm / f"bfd-blocks-{uid}" / "db1",
        home,
        elsewhere,
    ]
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert default_candidates("db1", room * 2, shm) == [home, elsewhere]  # no room: not in memory
    assert default_candidates("db1", 1, tmp_path / "no-such-shm") == [home, elsewhere]
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    assert (
        default_candidates("db1", 1, tmp_path / "no-such-shm")[0]
        == tmp_path / "h" / ".cache" / "bfd-blocks" / "db1"
    )
    # a cache that filled its tmpfs stays where it is (it would be made again elsewhere)
    (shm / f"bfd-blocks-{uid}" / "db1").mkdir(parents=True)
    assert default_candidates("db1", room * 2, shm)[0] == shm / f"bfd-blocks-{uid}" / "db1"
    a, b = (Settings(database_url=f"sqlite:///{n}.sqlite3").cache_name for n in "ab")
    assert a != b and len(a) == 16


@as_root
def test_the_shared_place_of_earlier_builds_is_removed_when_it_is_ours_only(sticky, monkeypatch):
    from app.store.cachedir import retire_shared_default

    def retire(name: str) -> None:
        monkeypatch.setattr(cachedir, "_retired", False)  # once per process, so: a process each
        retire_shared_default(name, sticky)

    (sticky / "bfd-blocks" / "mine" / "s").mkdir(parents=True)
    (sticky / "bfd-blocks" / "mine" / "s" / "00000-x.blk").write_bytes(b"old")
    _as_nobody("mkdir", "-m", "700", str(sticky / "theirs"))
    (sticky / "bfd-blocks" / "link").symlink_to(sticky / "theirs")
    retire("mine")
    retire("link")
    assert not (sticky / "bfd-blocks" / "mine").exists()
    assert (sticky / "theirs").is_dir() and (sticky / "bfd-blocks" / "link").is_symlink()
    # the shared directory itself another account's link to this user's live cache: left alone
    subprocess.run(["rm", "-rf", str(sticky / "bfd-blocks")], check=True, timeout=60)
    live = sticky / "bfd-blocks-0" / "db1"
    live.mkdir(parents=True)
    (live / "00000-x.blk").write_bytes(b"live")
    _as_nobody("ln", "-s", str(sticky / "bfd-blocks-0"), str(sticky / "bfd-blocks"))
    retire("db1")
    assert (live / "00000-x.blk").read_bytes() == b"live"


def test_without_a_directory_a_block_is_never_twice_in_memory(db_url, tmp_path):
    """Kept in memory (no trusted directory), a block that the process's bound let go while a query
    still holds it is taken back, not read again as another copy."""
    bridge_id = seed_small_set(db_url)
    (tmp_path / "a-file").write_text("")
    with _app(db_url, tmp_path / "a-file" / "cache", cache_mapped_bytes=1) as api:
        store = api.app.state.caches.blocks
        set_id = _set_id(db_url)
        with session_for(api.app.state.settings) as session:
            held = store.ensure(session, set_id, [0, 1, 2])  # a query holding all three
            assert len(store._maps) == 1 and store.counts.db_blocks == 3
            again = store.ensure(session, set_id, [0, 1, 2])
        assert store.counts.db_blocks == 3
        assert all(again[i] is held[i] for i in range(3))
        del held, again
        _ask(api, bridge_id, 81.3)
        assert store.counts.db_blocks > 3  # let go and no longer held: read again, as it should


def _set_id(db_url: str) -> str:
    with session_for(Settings(database_url=db_url)) as session:
        return session.scalars(select(ResponseSetRecord.id)).one()


def test_half_written_files_of_a_killed_writer_are_counted_and_removed(tmp_path):
    from app.store.blockstore import BlockStore

    store = BlockStore(tmp_path / "host", 2**30, lambda: None)  # type: ignore[arg-type,return-value]
    (tmp_path / "host" / "s").mkdir(mode=0o700)
    old = tmp_path / "host" / "s" / ".00001-abcd.blk.4242.0123abcd"
    new = tmp_path / "host" / "s" / ".00002-abcd.blk.4243.0123abcd"
    for path in (old, new):
        path.write_bytes(b"x" * 1000)
    os.utime(old, (0, 0))
    assert store.directory_bytes() == 2000  # they hold bytes: counted
    store._evict_files(keep=new, incoming=0)
    assert not old.exists() and new.exists() and store.counts.temporaries_removed == 1


def test_a_new_sqlite_database_is_readable_by_its_owner_alone(tmp_path):
    from app.store.migrate import upgrade

    upgrade(f"sqlite:///{tmp_path / 'bfd.sqlite3'}")
    made = [p for p in tmp_path.iterdir() if p.name.startswith("bfd.sqlite3")]
    assert made and {stat.S_IMODE(p.stat().st_mode) for p in made} == {0o600}, made
