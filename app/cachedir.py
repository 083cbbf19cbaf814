"""The host's block-cache directory, and whether this process may trust it.

Queries read the block files of this directory without checking them against the database
every time (app.blockstore), so no other account of the host may put bytes there, replace a name,
or read what is there.  A directory is trusted only when:

* it is a real directory (``lstat``: no symbolic link) owned by this process's user, and neither
  group- nor world-writable; this process made it with mode 0700, or narrows one of its own to
  0700;
* every directory above it, its path resolved first, is owned by this user or by root, and is not
  writable by others unless it is sticky (``/tmp``, ``/dev/shm``: there others can make names but
  not rename or delete this user's).  The walk stops at the first root-owned one: what is above a
  root-owned directory that others cannot write can only be changed by root.

A directory that fails is never used: the default place is tried in its next candidate (with a
warning in the log), and when none is trusted, or ``BFD_CACHE_DIR`` names one that is not, the
process keeps the blocks it reads in its own memory (the answers are the same; the host just
shares no files).
"""

from __future__ import annotations

import logging
import os
import shutil
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

SHM = Path("/dev/shm")


class UntrustedDirectory(Exception):
    """A cache directory this process must not use; the message says why."""


@dataclass(frozen=True)
class CacheDirectory:
    """A trusted directory (``path``, resolved) and its identity when it was checked, so that a
    directory removed and made again by someone else is noticed (`still_trusted`)."""

    path: Path
    device: int
    inode: int

    def still_trusted(self) -> bool:
        """The same directory, ours, 0700: an ``lstat``, for every cold read and write of a file."""
        try:
            st = os.lstat(self.path)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) == (self.device, self.inode) and _own_private_directory(st)


def _own_private_directory(st: os.stat_result) -> bool:
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid() and stat.S_IMODE(st.st_mode) & 0o077 == 0


def trusted_directory(path: Path) -> CacheDirectory:
    """``path`` made (mode 0700, with any missing parents 0700) or checked, as the module docstring
    says; `UntrustedDirectory` if it cannot be made or must not be used."""
    path = Path(os.path.abspath(path))
    leaf = Path(os.path.realpath(path.parent)) / path.name
    _check_ancestors(leaf.parent)  # nothing is made in a place others control
    missing = []
    at = leaf
    while not os.path.lexists(at):
        missing.append(at)
        at = at.parent
    for directory in reversed(missing):
        try:
            os.mkdir(directory, 0o700)
        except FileExistsError:
            pass  # made by another process a moment ago: checked below like any other
        except OSError as exc:
            raise UntrustedDirectory(f"{directory} cannot be made: {exc.strerror}") from None
    # again once the directories are made: one planted meanwhile above the leaf is seen
    _check_ancestors(leaf.parent)
    try:
        st = os.lstat(leaf)
    except OSError as exc:
        raise UntrustedDirectory(f"{leaf} cannot be read: {exc.strerror}") from None
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise UntrustedDirectory(f"{leaf} is not a directory (a symbolic link or a file)")
    if st.st_uid != os.geteuid():
        raise UntrustedDirectory(f"{leaf} is owned by uid {st.st_uid}, not this service's {os.geteuid()}")
    if stat.S_IMODE(st.st_mode) & 0o022:
        raise UntrustedDirectory(
            f"{leaf} is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):o})"
        )
    if stat.S_IMODE(st.st_mode) & 0o077:
        os.chmod(leaf, 0o700, follow_symlinks=False)  # ours: nobody else need read it
    return CacheDirectory(leaf, st.st_dev, st.st_ino)


def _check_ancestors(parent: Path) -> None:
    for directory in (parent, *parent.parents):
        try:
            st = os.lstat(directory)
        except FileNotFoundError:
            continue  # made below, by this process, 0700
        except OSError as exc:
            raise UntrustedDirectory(f"{directory} cannot be read: {exc.strerror}") from None
        if st.st_uid not in (0, os.geteuid()):
            raise UntrustedDirectory(
                f"{directory} is owned by uid {st.st_uid}, neither root nor this service"
            )
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o022 and not mode & stat.S_ISVTX:
            raise UntrustedDirectory(f"{directory} is writable by others and not sticky (mode {mode:o})")
        if st.st_uid == 0:
            return


def default_candidates(name: str, needed_bytes: int, shm: Path | None = None) -> list[Path]:
    """Where a host's blocks go by default, best first: a tmpfs (``$XDG_RUNTIME_DIR``, the user's
    own; else ``shm``, when it holds this cache already or has room for ``needed_bytes``), else the
    system's temporary directory.  Names under shared places carry the user's id, so another
    account's directory is never this one's.  Block files are written at every cold read and made
    again from the database when lost, so a disk buys them nothing: measured on this project's
    2-core machine, writing a 5.7 MiB block took 10 ms to ext4 and 1.8 ms to tmpfs
    (benchmarks/network.py --only profile).  Docker's /dev/shm is 64 MiB unless the container says
    otherwise: too small, so not taken."""
    shm = SHM if shm is None else shm
    uid = os.geteuid()
    candidates = []
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isabs(runtime):
        candidates.append(Path(runtime) / "bfd-blocks" / name)
    in_memory = shm / f"bfd-blocks-{uid}" / name
    try:
        room = os.statvfs(shm)
    except OSError:
        room = None
    if in_memory.is_dir() or (
        room is not None and os.access(shm, os.W_OK) and room.f_bavail * room.f_frsize >= needed_bytes
    ):
        candidates.append(in_memory)
    candidates.append(Path(tempfile.gettempdir()) / f"bfd-blocks-{uid}" / name)
    return candidates


def retire_shared_default(name: str, shm: Path | None = None) -> None:
    """Remove the cache that builds before per-user names kept in ``shm/bfd-blocks/name`` (up to
    BFD_CACHE_BYTES of a tmpfs, that is memory, never read again), when it is this user's own
    directory; anyone else's, or a link, is left alone."""
    old = (SHM if shm is None else shm) / "bfd-blocks" / name
    try:
        st = os.lstat(old)
    except OSError:
        return
    if stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid():
        log.warning("block cache: removing %s, the shared place of earlier builds", old)
        shutil.rmtree(old, ignore_errors=True)  # its fd-based walk follows no link


def cache_directory(configured: str | None, name: str, needed_bytes: int) -> CacheDirectory | None:
    """The trusted directory for a host's blocks: ``configured`` (BFD_CACHE_DIR) if given, else
    the first trusted of `default_candidates`; None (blocks kept in the process's memory) when
    none is, each refusal logged with its reason."""
    if not configured:
        retire_shared_default(name)
    for candidate in [Path(configured)] if configured else default_candidates(name, needed_bytes):
        try:
            return trusted_directory(candidate)
        except UntrustedDirectory as exc:
            log.warning("block cache: not using %s: %s", candidate, exc)
    log.warning("block cache: no trusted directory; this process keeps the blocks it reads in memory")
    return None
