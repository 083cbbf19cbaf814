"""A stored profile's moment histories per speed node: what a query of a bridge's own profile
reads instead of the set's blocks.

For one profile, (18) summed over a block's columns gives the moment at every row and damping
node: (P, rows) float32, 25.7 KB per speed node of the default grid against a 3.0 MiB block
(`app.physics.dae.node_histories`).  That is all a query needs (`dae_curve`'s ``histories``), and
it depends on the set and the profile row only: rows never change (an upload is a new row), so
the histories of a node are made once, from its block read through the block store, and then:

* stored in the database (``profile_histories``) with the SHA-256 of the block they came from and
  their own, for every process and host and across restarts.  They are derived data: a row that
  fails its checksum or its size, or was made from another block than the set now holds, is
  deleted and made again, never served;
* kept in each process, least recently used first out, up to ``max_bytes`` (BFD_HISTORY_BYTES).

So a cold query of a stored profile reads 4 x 26 KB from the database, or nothing, and no block.
`fill` makes every node's histories ahead (after a precompute, after an upload); a query that
finds a node's missing all the same (a fill not finished, or failed) answers from the blocks as a
sent profile's does, and the process makes them in the background (`make_later`).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import threading
from collections import OrderedDict
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy import delete, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from app.physics.dae import node_histories, ramp_scale_factors
from app.physics.profile import RoadProfile
from app.physics.responses import QueryError, ResponseSet
from app.store.blockstore import BlockStore
from app.store.tables import ProfileHistoryRecord

log = logging.getLogger(__name__)


@dataclass
class HistoryCounts:
    """What a process's history store has done since it started (GET /v1/block-store)."""

    hits: int = 0  # nodes found in this process
    db_rows: int = 0  # nodes read from the database
    computed: int = 0  # nodes made from their blocks (and stored), after a query or by `fill`
    replaced: int = 0  # stored rows refused (checksum, size, or another block) and made again


@dataclass
class HistoryStore:
    """The histories of stored profiles for the queries of one process (module docstring)."""

    max_bytes: int
    counts: HistoryCounts = field(default_factory=HistoryCounts)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        # (set, profile, node) -> (the block's SHA-256 they came from, histories)
        self._kept: OrderedDict[tuple[str, str, int], tuple[str, np.ndarray]] = OrderedDict()
        self._bytes = 0
        # background making (`make_later`): nodes on their way, tasks not finished
        self._pending: set[tuple[str, str, int]] = set()
        self._queued = 0
        self._idle = threading.Event()
        self._idle.set()
        self._maker = ThreadPoolExecutor(1, thread_name_prefix="bfd-histories")

    @property
    def kept_bytes(self) -> int:
        return self._bytes

    def ensure(
        self,
        session: Session,
        blocks: BlockStore,
        rs: ResponseSet,
        set_id: str,
        profile_id: str,
        speed_indices: Iterable[int],
    ) -> dict[int, np.ndarray] | None:
        """The histories of these nodes for the profile, kept or stored; None if any node's are
        neither (the query then reads blocks, and `make_later` makes them).  ``rs`` is the set as
        `BlockStore.response_set` gives it."""
        digests = blocks.block_digests(session, set_id)
        wanted = sorted({int(i) for i in speed_indices})
        found: dict[int, np.ndarray] = {}
        with self._lock:
            for i in wanted:
                kept = self._kept.get((set_id, profile_id, i))
                if kept is not None and kept[0] == digests.get(i):
                    self._kept.move_to_end((set_id, profile_id, i))
                    found[i] = kept[1]
        hits = len(found)
        missing = [i for i in wanted if i not in found]
        if missing:
            stored = self._from_database(session, rs, set_id, profile_id, missing, digests)
            found.update(stored)
            if len(found) < len(wanted):
                return None
        with self._lock:  # counted once the lookup has succeeded: an attempt from memory alone may not
            self.counts.hits += hits
        return found

    def make_later(
        self,
        blocks: BlockStore,
        rs: ResponseSet,
        set_id: str,
        profile_id: str,
        profile: RoadProfile,
        speed_indices: Iterable[int],
    ) -> None:
        """Make and store these nodes' histories in this process's background thread, after the
        query that found them missing has answered from its blocks, so that the request does not
        wait for their arithmetic and their write (done once for every host).  Measured in one
        session (benchmarks/network.py --only cold, one cold query at a time): p50 100 ms made in
        the request, 108 ms made here, 108.5 ms not made at all; the queries there are the
        block reads' cost.  A node already on its way is not asked twice; past `MAX_PENDING`
        nodes the rest are left to later queries."""
        with self._lock:
            todo = [
                i
                for i in sorted({int(i) for i in speed_indices})
                if (set_id, profile_id, i) not in self._pending and (set_id, profile_id, i) not in self._kept
            ]
            if not todo or len(self._pending) + len(todo) > MAX_PENDING:
                return
            self._pending.update((set_id, profile_id, i) for i in todo)
            self._idle.clear()
            self._queued += 1
        self._maker.submit(self._make, blocks, rs, set_id, profile_id, profile, todo)

    def settle(self, timeout_s: float = 60.0) -> bool:
        """Wait until the background thread has made what it was given (tests, benchmarks)."""
        return self._idle.wait(timeout_s)

    def _make(
        self,
        blocks: BlockStore,
        rs: ResponseSet,
        set_id: str,
        profile_id: str,
        profile: RoadProfile,
        speed_indices: list[int],
    ) -> None:
        try:
            with blocks.open_session() as session:
                digests = blocks.block_digests(session, set_id)
                have = _stored_nodes(session, set_id, profile_id)
                todo = [i for i in speed_indices if i not in have]  # another process may have
                if todo:
                    session.commit()  # no connection held while the blocks load
                    self._compute(session, blocks, rs, set_id, profile_id, profile, todo, digests)
        except QueryError as exc:  # the profile does not cover the set: the query said so (422)
            log.info("histories of set %s, profile %s not made: %s", set_id, profile_id, exc)
        except Exception:  # derived data, made again by a later query; a bad block is the queries' to report
            log.exception("histories of set %s, profile %s not made", set_id, profile_id)
        finally:
            with self._lock:
                self._pending.difference_update((set_id, profile_id, i) for i in speed_indices)
                self._queued -= 1
                if self._queued == 0:
                    self._idle.set()

    def fill(
        self,
        session: Session,
        blocks: BlockStore,
        rs: ResponseSet,
        set_id: str,
        profile_id: str,
        profile: RoadProfile,
    ) -> int:
        """Make and store the histories of every node not stored yet, a few blocks at a time (so
        that at most that many are mapped at once for it); returns how many were made."""
        digests = blocks.block_digests(session, set_id)
        have = _stored_nodes(session, set_id, profile_id)
        todo = [i for i in range(rs.grid.n_speeds) if i not in have]
        made = 0
        for start in range(0, len(todo), FILL_BLOCKS_AT_ONCE):
            part = todo[start : start + FILL_BLOCKS_AT_ONCE]
            made += len(self._compute(session, blocks, rs, set_id, profile_id, profile, part, digests))
        return made

    # ---- inside ----

    def _from_database(
        self,
        session: Session,
        rs: ResponseSet,
        set_id: str,
        profile_id: str,
        speed_indices: list[int],
        digests: dict[int, str],
    ) -> dict[int, np.ndarray]:
        shape = (rs.grid.n_dampings, rs.layout.n_rows)
        rows = session.execute(
            select(
                ProfileHistoryRecord.id,
                ProfileHistoryRecord.speed_index,
                ProfileHistoryRecord.block_sha256,
                ProfileHistoryRecord.data,
                ProfileHistoryRecord.sha256,
            ).where(
                ProfileHistoryRecord.set_id == set_id,
                ProfileHistoryRecord.profile_id == profile_id,
                ProfileHistoryRecord.speed_index.in_(speed_indices),
            )
        ).all()
        out: dict[int, np.ndarray] = {}
        refused: list[int] = []
        for row_id, i, block_sha, data, sha in rows:
            data = bytes(data)
            if block_sha != digests.get(int(i)):
                refused.append(row_id)  # made from a block the set no longer holds
                continue
            if len(data) != 4 * shape[0] * shape[1] or not hmac.compare_digest(_digest(data), sha):
                log.warning("replacing damaged histories: set %s, profile %s, node %d", set_id, profile_id, i)
                refused.append(row_id)
                continue
            out[int(i)] = self._keep(set_id, profile_id, int(i), block_sha, _array(data, shape))
        if refused:
            with self._lock:
                self.counts.replaced += len(refused)
            session.execute(delete(ProfileHistoryRecord).where(ProfileHistoryRecord.id.in_(refused)))
            session.commit()
        with self._lock:
            self.counts.db_rows += len(out)
        return out

    def _compute(
        self,
        session: Session,
        blocks: BlockStore,
        rs: ResponseSet,
        set_id: str,
        profile_id: str,
        profile: RoadProfile,
        speed_indices: list[int],
        digests: dict[int, str],
    ) -> dict[int, np.ndarray]:
        s = ramp_scale_factors(rs, profile)  # the coverage check first: no block read for nothing
        pinned = blocks.pinned(rs, set_id, blocks.ensure(session, set_id, speed_indices))
        made = node_histories(pinned, s, np.asarray(speed_indices))
        out = {}
        values = []
        for i, h in zip(speed_indices, made, strict=True):
            data = np.ascontiguousarray(h, dtype="<f4").tobytes()
            values.append(
                {
                    "set_id": set_id,
                    "profile_id": profile_id,
                    "speed_index": i,
                    "block_sha256": digests[i],
                    "data": data,
                    "sha256": _digest(data),
                }
            )
            out[i] = self._keep(set_id, profile_id, i, digests[i], _array(data, h.shape))
        dialect = postgresql if session.connection().dialect.name == "postgresql" else sqlite
        try:
            # another process may have stored the same node meanwhile: the same bytes, either stays
            session.execute(dialect.insert(ProfileHistoryRecord).values(values).on_conflict_do_nothing())
            session.commit()
        except SQLAlchemyError as exc:  # derived data: an unstored node is made again next time
            session.rollback()
            log.warning("histories of set %s, profile %s not stored: %s", set_id, profile_id, exc)
        with self._lock:
            self.counts.computed += len(out)
        return out

    def _keep(self, set_id: str, profile_id: str, i: int, block_sha: str, h: np.ndarray) -> np.ndarray:
        key = (set_id, profile_id, i)
        with self._lock:
            old = self._kept.pop(key, None)
            if old is not None:
                self._bytes -= old[1].nbytes
            self._kept[key] = (block_sha, h)
            self._bytes += h.nbytes
            while len(self._kept) > 1 and self._bytes > self.max_bytes:
                _, (_, gone) = self._kept.popitem(last=False)
                self._bytes -= gone.nbytes
        return h


# nodes whose blocks `HistoryStore.fill` maps at once
FILL_BLOCKS_AT_ONCE = 4
# nodes a process makes in the background at most waiting at once (`HistoryStore.make_later`)
MAX_PENDING = 256


def _stored_nodes(session: Session, set_id: str, profile_id: str) -> set[int]:
    """The speed nodes whose histories of this set and profile are stored."""
    return set(
        session.scalars(
            select(ProfileHistoryRecord.speed_index).where(
                ProfileHistoryRecord.set_id == set_id, ProfileHistoryRecord.profile_id == profile_id
            )
        )
    )


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _array(data: bytes, shape: tuple[int, int]) -> np.ndarray:
    """Read-only float32 (P, rows) over the bytes (no copy)."""
    return np.frombuffer(data, dtype="<f4").reshape(shape)
