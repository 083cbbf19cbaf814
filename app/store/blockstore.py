"""The response blocks a query reads, one speed node at a time, shared by the API processes of a
host.

A query reads the 1-4 blocks of its speed stencil (more for a speed band), never a whole set.  A
block comes from the database once per host: its stored bytes are checked against their SHA-256
(a mismatch is a `CorruptedSet`: the set is withdrawn) and written, as stored, to a file of the
host's cache directory; every process then maps that file read-only, so the OS page cache (or the
tmpfs) holds one copy for all of them and a query decodes nothing.

Files.  ``<dir>/<set id>/<speed index>-<first 16 hex of the block's SHA-256>.blk``: a header (magic,
length, JSON: set, node, speed, each array's dtype and shape) and the payload, the arrays of
`app.physics.responses.SplitBlock` (coarse and fine rows row-major, int16 as stored, their scales,
the entry states ramp-major), each 64-byte aligned: 3.0 MiB for a block that decodes to 5.7 MiB.
A file is written to a temporary name and renamed into place, so a reader sees a whole file or
none.  Its name carries the stored block's digest, so a file made from other bytes (a block
recomputed by a resumed job) is never taken for this one.

Trust.  The directory is this service user's own, 0700, checked before use (app.store.cachedir); its
files are made 0600 and opened with ``O_NOFOLLOW`` (blocks, locks, temporary files), and a file
not owned by this user, or readable by others, is refused.  Nothing in a file vouches for
itself: the SHA-256 of the whole file is kept in the database beside the block
(``response_blocks.file_sha256``), written by the process that made the file from the block's
stored bytes after checking those against their own SHA-256.  Each process checks a file against
that digest when it first maps it (read with read(), not through the mapping: the check must not
make the block resident in this process), and a file that fails is deleted and made again from the
database: never served.  A block whose file digest the database does not hold yet is read from the
database, checked, and its file made (and the digest stored) by this process.  So every block a
query reads, and every history made from one (app.store.histories), comes from bytes this process
checked against a digest from the database.  A lost directory is rebuilt under the same checks.

Bounds.  ``max_bytes`` (BFD_CACHE_BYTES) bounds the block files of the directory, all processes
together (least recently used files deleted first; a process touches a file's mtime when it maps
it and at most every `TOUCH_EVERY_S` while it reads it).  ``max_mapped_bytes``
(BFD_CACHE_MAPPED_BYTES) bounds what each process keeps mapped, so its share of the page cache (its
PSS) stays bounded however many bridges it serves; a block let go is mapped again from its file in
tens of microseconds.  A mapped file that another process deleted stays valid for the process that
maps it until that process lets it go (Linux keeps the inode).  A process checks a file once per
file (device, inode, size) and digest: files are only ever replaced whole, under a new inode.

Concurrency.  Two requests for the same missing block load it once (a lock per block, taken in
node order so that requests for overlapping stencils cannot deadlock, and a file lock beside the
block's file, so that two processes of a host do not both read it); loads from the database
run at most `LOADS_AT_ONCE` at a time per process, and never inside the query lane, so a cold
bridge does not hold up the queries to blocks already mapped.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import hmac
import json
import logging
import math
import mmap
import os
import secrets
import stat
import struct
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager, ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from app.physics.response_codec import (
    ResponseFormatError,
    check_block_fits,
    decode_split_block,
    response_set_from_header,
)
from app.physics.responses import (
    AnyBlock,
    BlockSource,
    ResponseGrid,
    ResponseLayout,
    ResponseSet,
    SplitBlock,
)
from app.store.cachedir import CacheDirectory, UntrustedDirectory, trusted_directory
from app.store.sets import CorruptedSet, SetTooLarge, intact
from app.store.tables import ResponseBlockRecord, ResponseSetRecord

log = logging.getLogger(__name__)

# 1: the decoded float32 block; 2: coarse rows float32, damping-major; 3: a CRC-32 in the header
# (files of any are refused, then replaced).  A new format makes files whose digests differ from
# the database's: the first process to read each block stores the new digest (`_load`)
MAGIC = b"BFDBLK4\n"
_LENGTH = struct.Struct("<Q")
ALIGN = 64
SUFFIX = ".blk"
TOUCH_EVERY_S = 30.0
# a temporary block file older than this was left by a writer that was killed (a block is written
# in milliseconds)
STALE_TEMPORARY_S = 600.0
RESCAN_EVERY_S = 5.0
# a scan that finds the directory over its bound deletes down to this fraction of it: with the
# cache full, every block written would otherwise scan (and stat) the whole directory again
# (measured: directory scans were a tenth of a cold read's CPU with 1100 files)
EVICT_TO = 0.9
LOADS_AT_ONCE = 2
# set headers (grid, layout, block digests) a process remembers: a few kB each
HEADERS_KEPT = 4096
# files a process remembers as checked (a few hundred bytes each)
CHECKED_KEPT = 100_000

Opener = Callable[[], AbstractContextManager[Session]]


def _align(n: int) -> int:
    return -(-n // ALIGN) * ALIGN


_ARRAYS = ("coarse", "fine", "scale", "entry_by_ramp")
_OPEN_READ = os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC
_OPEN_NEW = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC


def block_file_bytes(block: SplitBlock) -> int:
    """The payload of a block's file (its header adds under 1 kB)."""
    return sum(_align(getattr(block, name).nbytes) for name in _ARRAYS)


def planned_file_bytes(layout: ResponseLayout, grid: ResponseGrid) -> int:
    """`block_file_bytes` of a set's blocks stored with the int16 codec (the workers' own)."""
    p, c = grid.n_dampings, layout.n_columns
    fine_rows = layout.n_rows - layout.n_coarse
    return (
        _align(2 * p * layout.n_coarse * c)
        + _align(2 * p * fine_rows * c)
        + _align(4 * p * c)
        + _align(4 * p * layout.n_ramps * layout.n_state)
    )


def write_block_file(path: Path, set_id: str, sha256: str, block: SplitBlock) -> tuple[int, str]:
    """Write ``block`` to ``path`` atomically (a temporary file made 0600, then renamed), in a
    directory ``path.parent`` made 0700 if missing; the file's size in bytes and the SHA-256 of all
    its bytes (what a reader checks it against: `map_block_file`)."""
    arrays = [getattr(block, name) for name in _ARRAYS]
    pads = [b"\0" * (_align(a.nbytes) - a.nbytes) for a in arrays]
    pieces = [np.ascontiguousarray(a).data for a in arrays]
    header = json.dumps(
        {
            "set_id": set_id,
            "speed_index": block.speed_index,
            "speed_kmh": block.speed_kmh,
            "sha256": sha256,
            "arrays": [[name, a.dtype.str, list(a.shape)] for name, a in zip(_ARRAYS, arrays, strict=True)],
        }
    ).encode()
    head = MAGIC + _LENGTH.pack(len(header)) + header
    head += b"\0" * (_align(len(head)) - len(head))
    private_subdirectory(path.parent)
    digest = hashlib.sha256(head)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    try:
        with os.fdopen(os.open(temporary, _OPEN_NEW, 0o600), "wb") as out:
            out.write(head)
            for piece, pad in zip(pieces, pads, strict=True):
                out.write(piece)
                out.write(pad)
                digest.update(piece)
                digest.update(pad)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    size = len(head) + sum(a.nbytes + len(pad) for a, pad in zip(arrays, pads, strict=True))
    return size, digest.hexdigest()


def private_subdirectory(path: Path) -> None:
    """``path`` a directory of this user's, 0700, no symbolic link: made so if missing (its parent
    must exist: the store's root, itself checked); OSError if it is anything else."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or stat.S_IMODE(st.st_mode) & 0o077:
        raise OSError(errno.EPERM, "not a private directory of this service's", str(path))


# what a file's arrays may be: anything else is not a file this build wrote
_DTYPES = {"coarse": {"<i2", "<f4"}, "fine": {"<i2", "<f4"}, "scale": {"<f4"}, "entry_by_ramp": {"<f4"}}


def map_block_file(
    path: Path,
    set_id: str,
    speed_index: int,
    sha256: str,
    file_sha256: str | None,
    checked_before: Callable[[tuple[int, int, int]], bool] = lambda _: False,
) -> tuple[SplitBlock, tuple[int, int, int]]:
    """The block in ``path``, its arrays read-only views of the mapped file, and the file's
    identity (device, inode, size); `ResponseFormatError` if the file is not that block, whole and
    unchanged: not a regular file of this user's readable by it alone, its header or shapes not as
    written, or its bytes' SHA-256 not ``file_sha256`` (the database's: `write_block_file` returns
    it; None: nothing to check it against, refused) unless ``checked_before(identity)``;
    FileNotFoundError if there is none."""
    fd = os.open(path, _OPEN_READ)
    try:
        st = os.fstat(fd)
        size, identity = st.st_size, (st.st_dev, st.st_ino, st.st_size)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or stat.S_IMODE(st.st_mode) & 0o077:
            raise ResponseFormatError(f"block file {path.name} is not a private file of this service's")
        if size < len(MAGIC) + _LENGTH.size:
            raise ResponseFormatError(f"block file {path.name} is truncated ({size} bytes)")
        if not checked_before(identity):
            if file_sha256 is None or not hmac.compare_digest(_file_sha256(fd), file_sha256):
                raise ResponseFormatError(
                    f"block file {path.name} does not match the database's digest of it"
                )
        view = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
    finally:
        os.close(fd)
    if view[: len(MAGIC)] != MAGIC:
        raise ResponseFormatError(f"block file {path.name} is not a block file of this build")
    (n,) = _LENGTH.unpack_from(view, len(MAGIC))
    start = len(MAGIC) + _LENGTH.size
    try:
        header = json.loads(view[start : start + n])
        specs = [(str(name), str(dtype), [int(v) for v in shape]) for name, dtype, shape in header["arrays"]]
        speed_kmh = float(header["speed_kmh"])
        same = (header["set_id"], int(header["speed_index"]), header["sha256"]) == (
            set_id,
            speed_index,
            sha256,
        )
        if [name for name, _, _ in specs] != list(_ARRAYS) or any(
            dtype not in _DTYPES[name] or len(shape) != (2 if name == "scale" else 3) or min(shape) < 0
            for name, dtype, shape in specs
        ):
            raise ValueError("arrays not as written")
    except (ValueError, KeyError, TypeError) as exc:
        raise ResponseFormatError(f"block file {path.name} has a bad header: {exc!r}") from None
    if not same:
        raise ResponseFormatError(f"block file {path.name} holds another block")
    offset = _align(start + n)
    arrays, at = {}, offset
    for name, dtype, shape in specs:
        count = math.prod(shape)
        nbytes = count * np.dtype(dtype).itemsize
        if at + nbytes > size:
            raise ResponseFormatError(f"block file {path.name} is {size} bytes, its header says otherwise")
        arrays[name] = np.frombuffer(view, dtype, count, at).reshape(shape)
        at += _align(nbytes)
    if size != at:
        raise ResponseFormatError(f"block file {path.name} is {size} bytes, its header says otherwise")
    return SplitBlock(speed_index, speed_kmh, **arrays), identity


def _file_sha256(fd: int) -> str:
    """SHA-256 of the open file, read with pread() and not through a mapping: the check must not
    make the whole block resident in this process (its PSS), only in the page cache, where every
    process shares it; and it reads the file that is then mapped, not whatever a path names."""
    digest, at = hashlib.sha256(), 0
    while chunk := os.pread(fd, 1 << 20, at):
        digest.update(chunk)
        at += len(chunk)
    return digest.hexdigest()


@dataclass(frozen=True)
class _Header:
    rs: ResponseSet  # no blocks: grid, layout, M0, fingerprint, and the query helpers' cache
    digests: dict[int, str]  # speed index -> the stored block's SHA-256
    # speed index -> its file's SHA-256, as the database holds it or this process made it (None: not
    # known yet); changed under the store's lock
    file_digests: dict[int, str | None]
    block_bytes: int


@dataclass
class StoreCounts:
    """What a store did, for tests and benchmarks."""

    db_blocks: int = 0  # blocks read from the database (each once per host, unless evicted)
    files_mapped: int = 0  # block files mapped by this process
    files_replaced: int = 0  # files found damaged or foreign, deleted and made again
    files_evicted: int = 0  # files this process deleted to keep the directory in its bound
    headers: int = 0  # set headers read from the database
    waits: int = 0  # requests that found their block being loaded by another and waited
    files_unwritten: int = 0  # blocks kept in this process's memory: their file could not be written
    scans: int = 0  # scans of the directory to keep it within its bound
    temporaries_removed: int = 0  # files a writer left half-written (killed), removed by a scan


@dataclass
class _Mapped:
    block: SplitBlock
    path: Path | None  # None: decoded in this process's memory (its file could not be written)
    nbytes: int
    touched: float


@dataclass
class BlockStore:
    """Blocks of complete sets for the queries of one process, through the host's cache directory
    (module docstring).  ``open_session`` opens a unit of work on the database (for a block read
    outside a request's session).  ``directory`` is checked (app.store.cachedir) before use, and again
    (an lstat) before each cold read or write of a file; one that fails is not used (logged)."""

    directory: Path | None  # None: no shared files, each block kept in this process's memory
    max_bytes: int
    open_session: Opener
    # what this process keeps mapped: its share of the page cache (PSS) is at most this
    max_mapped_bytes: int = 512 * 2**20
    clock: Callable[[], float] = time.monotonic
    counts: StoreCounts = field(default_factory=StoreCounts)

    def __post_init__(self) -> None:
        self._root: CacheDirectory | None = None
        if self.directory is not None:
            self.directory = Path(os.path.abspath(self.directory))
            self._root = self._trust(self.directory)
        self._lock = threading.Lock()
        self._maps: OrderedDict[tuple[str, int], _Mapped] = OrderedDict()
        # blocks let go by `_maps` (its bound) that a query still holds: taken back rather than
        # read again, so a block is never twice in this process (decoded blocks, kept in memory
        # when there is no directory, would otherwise be copied once per request that reads them)
        self._alive: weakref.WeakValueDictionary[tuple[str, int], SplitBlock] = weakref.WeakValueDictionary()
        self._files_of: weakref.WeakKeyDictionary[SplitBlock, Path | None] = weakref.WeakKeyDictionary()
        self._mapped_bytes = 0
        self._headers: OrderedDict[str, _Header] = OrderedDict()
        self._loading: dict[tuple[str, int], threading.Lock] = {}
        self._loads = threading.BoundedSemaphore(LOADS_AT_ONCE)
        self._pool = ThreadPoolExecutor(LOADS_AT_ONCE, thread_name_prefix="bfd-block-load")
        self._estimate = 0  # bytes of the directory: the last scan, plus this process's writes since
        self._scanned_at = -math.inf
        # files this process has checked whole: ((device, inode, size), the digest) -> path.  A file
        # is written once and renamed into place, so another inode is another file, checked again
        self._checked: OrderedDict[tuple[tuple[int, int, int], str], Path] = OrderedDict()

    # ---- what the queries use ----

    def response_set(self, session: Session, set_id: str) -> ResponseSet:
        """The set, reading its blocks from this store when a query needs them."""
        header = self._header(session, set_id)
        return header.rs.with_blocks(_StoredBlocks(self, set_id, header.rs.grid.n_speeds))

    def ensure(self, session: Session, set_id: str, speed_indices: Iterable[int]) -> dict[int, SplitBlock]:
        """Map the blocks of these speed nodes, reading what no file holds from the database: before
        a query runs, so that it then reads memory only.  Returns them: a query that holds them
        reads them even if this process lets them go meanwhile (its mapped bound)."""
        header = self._header(session, set_id)
        wanted = sorted({int(i) for i in speed_indices})
        if len(wanted) * header.block_bytes > self.max_bytes:
            raise SetTooLarge(
                f"a query of response set {set_id} reads {len(wanted)} blocks of "
                f"{header.block_bytes / 2**20:.1f} MiB, more than the {self.max_bytes / 2**20:.1f} MiB "
                "of BFD_CACHE_BYTES: raise it"
            )
        # each block is held here from the moment it is found: this process's bound may let go of
        # it again before the last is loaded
        found: dict[int, SplitBlock] = {}
        for i in wanted:
            if (hit := self._hit(set_id, i)) is not None:
                found[i] = hit
        missing = [i for i in wanted if i not in found]
        if missing:
            with ExitStack() as held:
                for i in missing:  # in node order: two requests never hold each other's next lock
                    self._hold(held, set_id, i)
                still = []
                for i in missing:
                    block = self._hit(set_id, i) or self._from_file(header, set_id, i)
                    if block is None:
                        still.append(i)
                    else:
                        found[i] = block
                if still:
                    # the caller's connection goes back to the pool first: requests waiting here
                    # for loads that each open their own must not hold every connection (seen: 16
                    # cold requests held the pool's 15 and waited 30 s for one)
                    session.commit()
                    found.update(self._from_database(session, header, set_id, still))
        return found

    def block_digests(self, session: Session, set_id: str) -> dict[int, str]:
        """The SHA-256 of each stored block of the set, by speed node."""
        return self._header(session, set_id).digests

    def pinned(self, rs: ResponseSet, set_id: str, blocks: dict[int, SplitBlock]) -> ResponseSet:
        """``rs`` (from `response_set`) reading ``blocks`` (from `ensure`) without a lookup, and
        any other node from this store."""
        return rs.with_blocks(_StoredBlocks(self, set_id, rs.grid.n_speeds, blocks))

    def block(self, set_id: str, speed_index: int) -> SplitBlock:
        """Node ``speed_index``'s block: mapped already (nearly always: `ensure` ran), else read."""
        key = (set_id, speed_index)
        with self._lock:
            mapped = self._maps.get(key)
            if mapped is not None:
                self._maps.move_to_end(key)
        if mapped is None:
            with self.open_session() as session:
                return self.ensure(session, set_id, [speed_index])[speed_index]
        now = self.clock()
        if now - mapped.touched > TOUCH_EVERY_S and mapped.path is not None:
            mapped.touched = now
            _touch(mapped.path)
        return mapped.block

    def forget(self) -> None:
        """Let go of every mapping, header and check of this process, as if it started now (the
        files stay)."""
        with self._lock:
            self._maps.clear()
            self._alive.clear()
            self._mapped_bytes = 0
            self._headers.clear()
            self._checked.clear()

    @property
    def mapped_bytes(self) -> int:
        return self._mapped_bytes

    def directory_bytes(self) -> int:
        return sum(size for _, size, _, _ in self._files())

    @staticmethod
    def _trust(directory: Path) -> CacheDirectory | None:
        try:
            return trusted_directory(directory)
        except UntrustedDirectory as exc:
            log.warning("block cache: not using %s, keeping blocks in memory: %s", directory, exc)
            return None

    def _root_ok(self) -> bool:
        """The directory is still the trusted one, or was lost and is made again (trusted).  A
        refusal is logged when the directory stops being trusted, not at every cold read after."""
        root = self._root
        if root is not None and root.still_trusted():
            return True
        if self.directory is None:
            return False
        try:
            again: CacheDirectory | None = trusted_directory(self.directory)
        except UntrustedDirectory as exc:
            again = None
            if root is not None:
                log.warning("block cache: not using %s, keeping blocks in memory: %s", self.directory, exc)
        with self._lock:
            self._root = again
        return again is not None

    # ---- inside ----

    def _header(self, session: Session, set_id: str) -> _Header:
        with self._lock:
            header = self._headers.get(set_id)
            if header is not None:
                self._headers.move_to_end(set_id)
                return header
        record = session.get(ResponseSetRecord, set_id)
        if record is None:
            raise ResponseFormatError(f"response set {set_id} is gone")
        rs = response_set_from_header(json.loads(record.header))
        rows = session.execute(
            select(
                ResponseBlockRecord.speed_index, ResponseBlockRecord.sha256, ResponseBlockRecord.file_sha256
            ).where(ResponseBlockRecord.set_id == set_id)
        ).all()
        header = _Header(
            rs,
            {int(i): str(d) for i, d, _ in rows},
            {int(i): f for i, _, f in rows},
            planned_file_bytes(rs.layout, rs.grid),
        )
        with self._lock:
            self.counts.headers += 1
            self._headers[set_id] = header
            while len(self._headers) > HEADERS_KEPT:
                self._headers.popitem(last=False)
        return header

    def _hit(self, set_id: str, speed_index: int) -> SplitBlock | None:
        """The block if this process has it: mapped, or let go by its bound but still held by a
        query (then kept again)."""
        with self._lock:
            key = (set_id, speed_index)
            mapped = self._maps.get(key)
            if mapped is not None:
                self._maps.move_to_end(key)
                return mapped.block
            held = self._alive.get(key)
            if held is None:
                return None
            path = self._files_of.get(held)
        self._keep(set_id, speed_index, held, path)
        return held

    def _hold(self, held: ExitStack, set_id: str, speed_index: int) -> None:
        key = (set_id, speed_index)
        with self._lock:
            gate = self._loading.setdefault(key, threading.Lock())
        if not gate.acquire(blocking=False):
            with self._lock:
                self.counts.waits += 1
            gate.acquire()
        held.callback(self._release, key, gate)

    def _release(self, key: tuple[str, int], gate: threading.Lock) -> None:
        with self._lock:
            if self._loading.get(key) is gate:
                del self._loading[key]
        gate.release()

    def _path(self, set_id: str, speed_index: int, sha256: str) -> Path:
        assert self.directory is not None
        return self.directory / set_id / f"{speed_index:05d}-{sha256[:16]}{SUFFIX}"

    def _from_file(self, header: _Header, set_id: str, speed_index: int) -> SplitBlock | None:
        """The node's block mapped from its file, if there is one that matches the database's
        digest of it."""
        digest = header.digests.get(speed_index)
        if digest is None:
            raise CorruptedSet(
                f"response set {set_id}, speed node {speed_index}: no stored block", set_id, speed_index
            )
        with self._lock:
            expected = header.file_digests.get(speed_index)
        if expected is None or not self._root_ok():  # nothing to check a file against: none is used
            return None
        path = self._path(set_id, speed_index, digest)
        try:
            block, identity = map_block_file(
                path,
                set_id,
                speed_index,
                digest,
                expected,
                checked_before=lambda identity: self._checked_before((identity, expected)),
            )
            check_block_fits(header.rs, block)
        except (FileNotFoundError, NotADirectoryError):
            return None
        except (ResponseFormatError, OSError, ValueError) as exc:
            log.warning("replacing a damaged block file: %s", exc)
            with self._lock:
                self.counts.files_replaced += 1
            path.unlink(missing_ok=True)
            return None
        _touch(path)
        self._remember_checked((identity, expected), path)
        self._keep(set_id, speed_index, block, path)
        return block

    def _from_database(
        self, session: Session, header: _Header, set_id: str, speed_indices: list[int]
    ) -> dict[int, SplitBlock]:
        """Read, check and write the blocks; several at once on `LOADS_AT_ONCE` threads, each
        with its own session (the hashing, decoding and writing release the GIL), so a cold
        query's four blocks take about two blocks' time on an idle host."""
        if len(speed_indices) == 1:
            return {speed_indices[0]: self._load(session, header, set_id, speed_indices[0])}

        def load_alone(i: int) -> SplitBlock:
            with self.open_session() as own:
                return self._load(own, header, set_id, i)

        futures = {i: self._pool.submit(load_alone, i) for i in speed_indices}
        return {i: future.result() for i, future in futures.items()}  # the first failure is the request's

    def _load(self, session: Session, header: _Header, set_id: str, i: int) -> SplitBlock:
        on_disk = self.directory is not None and self._root_ok()
        lock_path = self._path(set_id, i, header.digests.get(i, "")).with_suffix(".lock") if on_disk else None
        with self._loads, _host_lock(lock_path) if lock_path else _no_lock():
            # another process of the host may have written it (and stored its digest) while this
            # one waited for the lock
            if on_disk:
                self._refresh_file_digest(session, header, set_id, i)
                if (mapped_now := self._from_file(header, set_id, i)) is not None:
                    return mapped_now
            rows = _stored_blocks(session, set_id, [i])
            data, digest = (rows[0][1], rows[0][2]) if rows else (b"", "")
            try:
                if not rows:
                    raise ResponseFormatError("the stored block is gone")
                if digest != header.digests.get(i) or not intact(data, digest):
                    raise ResponseFormatError("its bytes do not match the SHA-256 stored with them")
                block = decode_split_block(data, header.rs.layout.n_coarse, check_payload=False)
                check_block_fits(header.rs, block)
            except ResponseFormatError as exc:
                raise CorruptedSet(f"response set {set_id}, speed node {i}: {exc}", set_id, i) from None
            del data
            with self._lock:
                self.counts.db_blocks += 1
            if not on_disk:  # said once, when the directory was refused
                return self._in_memory(set_id, i, block, None)
            path = self._path(set_id, i, digest)
            _drop_other_versions(path)
            try:
                size, file_digest = write_block_file(path, set_id, digest, block)
            except OSError as exc:
                # a full or read-only directory costs this process memory, not the answer
                return self._in_memory(set_id, i, block, f"its file cannot be written: {exc}")
            self._know_file_digest(header, set_id, i, digest, file_digest)
            self._evict_files(keep=path, incoming=size)
            # written from checked bytes a moment ago, by this process: no need to read it back
            mapped, identity = map_block_file(
                path, set_id, i, digest, file_digest, checked_before=lambda _: True
            )
            self._remember_checked((identity, file_digest), path)
            self._keep(set_id, i, mapped, path)
            return mapped

    def _in_memory(self, set_id: str, i: int, block: SplitBlock, why: str | None) -> SplitBlock:
        if why is not None:
            log.warning("serving block %s/%d from memory: %s", set_id, i, why)
        with self._lock:
            self.counts.files_unwritten += 1
        self._keep(set_id, i, block, None)
        return block

    def _refresh_file_digest(self, session: Session, header: _Header, set_id: str, i: int) -> None:
        """The node's file digest from the database when this process does not know it yet (another
        process may have made the file and stored it since this process read the set's header)."""
        with self._lock:
            if header.file_digests.get(i) is not None:
                return
        found = session.scalar(
            select(ResponseBlockRecord.file_sha256).where(
                ResponseBlockRecord.set_id == set_id, ResponseBlockRecord.speed_index == i
            )
        )
        if found is not None:
            with self._lock:
                header.file_digests[i] = str(found)

    def _know_file_digest(self, header: _Header, set_id: str, i: int, sha256: str, file_digest: str) -> None:
        """Keep the digest of a file this process made, and store it for the other processes (once
        per block and file format: a file made by another build gives another digest)."""
        with self._lock:
            known = header.file_digests.get(i)
            header.file_digests[i] = file_digest
        if known == file_digest:
            return
        try:
            with self.open_session() as own:
                own.execute(
                    update(ResponseBlockRecord)
                    .where(
                        ResponseBlockRecord.set_id == set_id,
                        ResponseBlockRecord.speed_index == i,
                        ResponseBlockRecord.sha256 == sha256,
                    )
                    .values(file_sha256=file_digest)
                )
        except SQLAlchemyError as exc:  # the other processes read the block from the database once more
            log.warning("block %s/%d: its file's digest not stored: %s", set_id, i, exc)

    def _checked_before(self, key: tuple[tuple[int, int, int], str]) -> bool:
        with self._lock:
            return key in self._checked

    def _remember_checked(self, key: tuple[tuple[int, int, int], str], path: Path) -> None:
        with self._lock:
            self._checked[key] = path
            self._checked.move_to_end(key)
            while len(self._checked) > CHECKED_KEPT:
                self._checked.popitem(last=False)

    def _keep(self, set_id: str, speed_index: int, block: SplitBlock, path: Path | None) -> None:
        nbytes = block_file_bytes(block)
        with self._lock:
            self.counts.files_mapped += 1
            key = (set_id, speed_index)
            old = self._maps.pop(key, None)
            if old is not None:
                self._mapped_bytes -= old.nbytes
            self._maps[key] = _Mapped(block, path, nbytes, self.clock())
            self._alive[key] = block
            self._files_of[block] = path
            self._mapped_bytes += nbytes
            while len(self._maps) > 1 and self._mapped_bytes > min(self.max_bytes, self.max_mapped_bytes):
                _, gone = self._maps.popitem(last=False)
                self._mapped_bytes -= gone.nbytes

    def _files(self) -> Iterator[tuple[Path, int, float, bool]]:
        """(path, size, mtime, temporary) of every block file of the directory, and of every
        temporary file a writer left (``.<name>.<pid>.<random>``: a process killed mid-write)."""
        if self._root is None:
            return
        try:
            sets = list(os.scandir(self._root.path))
        except OSError:  # none yet, or not a directory at all
            return
        for entry in sets:
            if not entry.is_dir(follow_symlinks=False):
                continue
            try:
                files = list(os.scandir(entry.path))
            except FileNotFoundError:
                continue
            for f in files:
                temporary = f.name.startswith(".") and SUFFIX + "." in f.name
                if temporary or f.name.endswith(SUFFIX):
                    try:
                        st = f.stat(follow_symlinks=False)
                    except FileNotFoundError:
                        continue
                    yield Path(f.path), st.st_size, st.st_mtime, temporary

    def _evict_files(self, keep: Path, incoming: int) -> None:
        """Delete the least recently used files until the directory is within ``max_bytes`` (down
        to `EVICT_TO` of it, once over).  The directory is scanned when this process's running
        estimate (its last scan plus what it wrote since) passes the bound, or `RESCAN_EVERY_S`
        after the last scan: other processes' writes are seen within that time."""
        now = self.clock()
        with self._lock:
            self._estimate += incoming
            due = self._estimate > self.max_bytes or now - self._scanned_at > RESCAN_EVERY_S
            if due:
                self._scanned_at = now
        if not due:
            return
        found = list(self._files())
        total = sum(size for _, size, _, _ in found)
        stale = time.time() - STALE_TEMPORARY_S  # file times are wall-clock times
        for path, size, mtime, temporary in found:
            if temporary and mtime < stale:
                path.unlink(missing_ok=True)
                total -= size
                with self._lock:
                    self.counts.temporaries_removed += 1
        files = sorted(
            ((p, size, mtime) for p, size, mtime, temporary in found if not temporary), key=lambda f: f[2]
        )
        with self._lock:
            self.counts.scans += 1
        target = self.max_bytes * EVICT_TO if total > self.max_bytes else self.max_bytes
        for path, size, _ in files:
            if total <= target:
                break
            if path == keep:
                continue
            path.unlink(missing_ok=True)
            total -= size
            with self._lock:
                self.counts.files_evicted += 1
        with self._lock:
            self._estimate = total


class _StoredBlocks(BlockSource):
    def __init__(
        self, store: BlockStore, set_id: str, n_speeds: int, pinned: dict[int, SplitBlock] | None = None
    ) -> None:
        self._store, self._set_id, self._n, self._pinned = store, set_id, n_speeds, pinned or {}

    @property
    def n_speeds(self) -> int:
        return self._n

    def block(self, speed_index: int) -> AnyBlock:
        found = self._pinned.get(speed_index)
        return found if found is not None else self._store.block(self._set_id, speed_index)


def _stored_blocks(session: Session, set_id: str, speed_indices: list[int]) -> list[tuple[int, bytes, str]]:
    """(speed index, bytes, SHA-256) of the set's stored blocks at these nodes.  On PostgreSQL in
    binary form: as text, each byte of a bytea travels as two hex digits and is decoded again
    (measured: 32 ms against 11 ms per 3 MiB block)."""
    connection = session.connection()
    if connection.dialect.name == "postgresql":
        raw: Any = connection.connection.dbapi_connection  # psycopg's own connection
        with raw.cursor(binary=True) as cursor:
            cursor.execute(
                "SELECT speed_index, data, sha256 FROM response_blocks "
                "WHERE set_id = %s AND speed_index = ANY(%s)",
                (set_id, speed_indices),
            )
            return [(int(i), bytes(d), str(h)) for i, d, h in cursor.fetchall()]
    query = select(
        ResponseBlockRecord.speed_index, ResponseBlockRecord.data, ResponseBlockRecord.sha256
    ).where(ResponseBlockRecord.set_id == set_id, ResponseBlockRecord.speed_index.in_(speed_indices))
    return [(int(i), bytes(d), str(h)) for i, d, h in session.execute(query).all()]


@contextmanager
def _host_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` among the processes of a host (flock: per open file, so the
    threads of one process, already serialised per block by the store, do not share it).  Made
    0600, never through a symbolic link."""
    try:
        private_subdirectory(path.parent)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    except OSError as exc:  # no file to share then (see `BlockStore._load`): nothing to lock
        log.warning("no host lock for %s: %s", path.name, exc)
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextmanager
def _no_lock() -> Iterator[None]:
    yield


def _touch(path: Path) -> None:
    try:
        os.utime(path, follow_symlinks=False)
    except FileNotFoundError:
        pass


def _drop_other_versions(path: Path) -> None:
    """Files of the same node made from other stored bytes: never read again."""
    prefix = path.name.split("-", 1)[0] + "-"
    try:
        for other in path.parent.iterdir():
            if other.name.startswith(prefix) and other.name != path.name and other.suffix == SUFFIX:
                other.unlink(missing_ok=True)
    except OSError:  # no directory (yet, or at all): nothing to drop
        pass
