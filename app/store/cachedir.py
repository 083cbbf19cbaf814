"""The host's block-cache directory, and whether this process may trust it.

Queries read the block files of this directory without checking them against the database
every time (app.store.blockstore), so no other account of the host may put bytes there, replace a name,
or read what is there.  A directory is trusted only when:

* it is a real directory (``lstat``: no symbolic link) owned by this process's user, and neither
  group- nor world-writable; this process made it with mode 0700, or narrows one of its own to
  0700;
* every directory above it, from ``/`` down, is owned by this user or by root, and is not writable
  by others unless it is sticky (``/tmp``, ``/dev/shm``: there others can make names but not
  rename or delete this user's); the walk opens each with ``O_NOFOLLOW`` before it looks inside,
  and follows no link but root's (`trusted_directory`).

A directory that fails is never used: the default place is tried in its next candidate (with a
warning in the log), and when none is trusted, or ``BFD_CACHE_DIR`` names one that is not, the
process keeps the blocks it reads in its own memory (the answers are the same; the host just
shares no files).
"""

from __future__ import annotations

import errno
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


_DIRECTORY = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
# root's links followed along one path at most (/var/run -> /run, and the like)
MAX_LINKS = 8


def trusted_directory(path: Path) -> CacheDirectory:
    """``path`` made (mode 0700, with any missing parents 0700) or checked, as the module docstring
    says; `UntrustedDirectory` if it cannot be made or must not be used.

    The path is walked from ``/`` one directory at a time, each opened relative to the last with
    ``O_NOFOLLOW`` and checked by ``fstat`` before the next is looked up or made in it, so nothing
    is resolved first and checked after: a link is followed only when root owns it (only root
    can have made it, in a directory checked already), and the walk starts again from ``/`` at its
    target.  Every directory on the way, ``/`` included, must be root's or this user's and not
    writable by others unless sticky; the last must be this user's, writable by nobody else."""
    try:
        return _walk(path)
    except OSError as exc:  # a name that changed under the walk: refused, never an error of the caller's
        raise UntrustedDirectory(f"{path} changed while it was checked: {exc}") from None


def _walk(path: Path) -> CacheDirectory:
    parts = list(Path(os.path.abspath(path)).parts[1:])
    walked, links = Path("/"), 0
    try:
        fd = os.open("/", _DIRECTORY)
    except OSError as exc:
        raise UntrustedDirectory(f"/ cannot be opened: {exc.strerror}") from None
    try:
        _check_ancestor(os.fstat(fd), walked)
        while parts:
            name = parts.pop(0)
            child = _open_or_make(fd, name, walked)
            if isinstance(child, Path):  # root's link: walk its target from the top
                links += 1
                if links > MAX_LINKS:
                    raise UntrustedDirectory(f"{path} goes through more than {MAX_LINKS} links")
                parts = list(child.parts[1:]) + parts
                os.close(fd)
                fd, walked = os.open("/", _DIRECTORY), Path("/")
                continue
            os.close(fd)
            fd, walked = child, walked / name
            st = os.fstat(fd)
            if parts:
                _check_ancestor(st, walked)
                continue
            if st.st_uid != os.geteuid():
                raise UntrustedDirectory(
                    f"{walked} is owned by uid {st.st_uid}, not this service's {os.geteuid()}"
                )
            if stat.S_IMODE(st.st_mode) & 0o022:
                raise UntrustedDirectory(
                    f"{walked} is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):o})"
                )
            if stat.S_IMODE(st.st_mode) & 0o077:
                os.fchmod(fd, 0o700)  # ours: nobody else need read it
            return CacheDirectory(walked, st.st_dev, st.st_ino)
        raise UntrustedDirectory("/ is not a cache directory")
    finally:
        os.close(fd)


def _open_or_make(fd: int, name: str, walked: Path) -> int | Path:
    """``name`` in the directory ``fd`` opened (made 0700 first when missing), or, for a link of
    root's, the path it names; `UntrustedDirectory` for anything else."""
    where = walked / name
    for _ in range(2):
        try:
            return os.open(name, _DIRECTORY, dir_fd=fd)
        except FileNotFoundError:
            try:
                os.mkdir(name, 0o700, dir_fd=fd)
            except FileExistsError:
                pass  # made a moment ago by another process: opened and checked like any other
            except OSError as exc:
                raise UntrustedDirectory(f"{where} cannot be made: {exc.strerror}") from None
        except OSError as exc:
            if exc.errno not in (errno.ELOOP, errno.ENOTDIR):
                raise UntrustedDirectory(f"{where} cannot be opened: {exc.strerror}") from None
            try:
                st = os.lstat(name, dir_fd=fd)
                if not stat.S_ISLNK(st.st_mode):
                    raise UntrustedDirectory(f"{where} is not a directory")
                if st.st_uid != 0:
                    raise UntrustedDirectory(f"{where} is a symbolic link of uid {st.st_uid}, not root's")
                return Path(os.path.normpath(walked / os.readlink(name, dir_fd=fd)))
            except OSError as again:
                raise UntrustedDirectory(f"{where} cannot be read: {again.strerror}") from None
    raise UntrustedDirectory(f"{where} vanished while it was made")


def _check_ancestor(st: os.stat_result, directory: Path) -> None:
    if st.st_uid not in (0, os.geteuid()):
        raise UntrustedDirectory(f"{directory} is owned by uid {st.st_uid}: neither root nor this service")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o022 and not mode & stat.S_ISVTX:
        raise UntrustedDirectory(f"{directory} is writable by others and not sticky (mode {mode:o})")


def default_candidates(name: str, needed_bytes: int, shm: Path | None = None) -> list[Path]:
    """Where a host's blocks go by default, best first: a tmpfs (``$XDG_RUNTIME_DIR``, the user's
    own; else ``shm``, when it holds this cache already or has room for ``needed_bytes``), else the
    user's cache directory (``$XDG_CACHE_HOME``, else ``~/.cache``: another account cannot plant a
    name there, as it can in a shared place before the service first starts), else the system's
    temporary directory.  Names under shared places carry the user's id, so another account's
    directory is never this one's.  Block files are written at every cold read and made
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
    cache_home = os.environ.get("XDG_CACHE_HOME")
    if cache_home and os.path.isabs(cache_home):
        candidates.append(Path(cache_home) / "bfd-blocks" / name)
    else:
        try:
            candidates.append(Path.home() / ".cache" / "bfd-blocks" / name)
        except RuntimeError:  # no home to be found
            pass
    candidates.append(Path(tempfile.gettempdir()) / f"bfd-blocks-{uid}" / name)
    return candidates


_retired = False


def retire_shared_default(name: str, shm: Path | None = None) -> None:
    """Remove, once per process, the cache that builds before per-user names kept in
    ``shm/bfd-blocks/name`` (up to BFD_CACHE_BYTES of a tmpfs, that is memory, never read again),
    when ``shm/bfd-blocks`` and it are this user's own directories, reached through no link (each
    opened with ``O_NOFOLLOW``, the removal relative to that descriptor); anything else is left
    alone."""
    global _retired
    if _retired:
        return
    _retired = True
    shm = SHM if shm is None else shm
    try:
        fd = os.open(shm / "bfd-blocks", _DIRECTORY)
    except OSError:
        return
    try:
        if os.fstat(fd).st_uid != os.geteuid():
            return
        st = os.lstat(name, dir_fd=fd)
        if stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid():
            log.warning(
                "block cache: removing %s, the shared place of earlier builds", shm / "bfd-blocks" / name
            )
            shutil.rmtree(name, dir_fd=fd, ignore_errors=True)
    except OSError:
        return
    finally:
        os.close(fd)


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
