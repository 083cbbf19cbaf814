"""Engine and sessions.  One place owns commit and rollback: `session_scope`; every caller with
settings opens its unit of work through `session_for` (the API's session dependency, the gate's
key lookups, the work an async route hands to a thread, the command line)."""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from functools import lru_cache
from typing import TYPE_CHECKING, Any, TypeVar

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

if TYPE_CHECKING:
    from app.settings import Settings

T = TypeVar("T")
log = logging.getLogger(__name__)


@lru_cache(maxsize=8)
def get_engine(url: str, timeout_s: float = 5.0) -> Engine:
    """One engine per URL per process.  SQLite gets foreign keys, WAL (readers do not block the
    writer) and a busy timeout; PostgreSQL a connect timeout, so a stopped database fails fast."""
    if url.startswith("sqlite"):
        _private_sqlite_file(url)
        engine = create_engine(url, connect_args={"timeout": timeout_s, "check_same_thread": False})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA foreign_keys = ON")
            cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute(f"PRAGMA busy_timeout = {int(timeout_s * 1000)}")
            cursor.close()

        return engine
    return create_engine(
        url,
        pool_pre_ping=True,
        pool_size=8,
        max_overflow=8,
        pool_timeout=timeout_s,
        connect_args={"connect_timeout": max(1, int(timeout_s))},
    )


def _private_sqlite_file(url: str) -> None:
    """A new SQLite database file is made 0600 before SQLite makes it with the umask's mode (0644:
    any account of the host could read the stored profiles, blocks and key hashes); SQLite gives
    its -wal and -shm files the database file's mode.  An existing file is left as its owner set
    it, with a warning when others may read it."""
    database = make_url(url).database
    if not database or database == ":memory:" or database.startswith("file:"):
        return
    try:
        os.close(
            os.open(database, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        )
    except FileExistsError:
        try:
            mode = stat.S_IMODE(os.stat(database).st_mode)
        except OSError:
            return
        if mode & 0o077:
            log.warning(
                "the database %s may be read by other accounts (mode %o): chmod 600 it", database, mode
            )
    except OSError:
        pass  # SQLite says what is wrong when it opens it


@lru_cache(maxsize=8)
def _factory(url: str, timeout_s: float) -> sessionmaker[Session]:
    return sessionmaker(get_engine(url, timeout_s), expire_on_commit=False)


@contextmanager
def session_scope(url: str, timeout_s: float = 5.0) -> Iterator[Session]:
    """A session that commits when the block ends normally and rolls back when it raises."""
    session = _factory(url, timeout_s)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


class NeedsDatabase(Exception):
    """What `MEMORY_ONLY` raises when the work it stands in for would read the database."""


class _MemoryOnly:
    """A stand-in for a session, for work that should run only if everything it reads is in
    memory (an API process's caches): its first use of the session raises `NeedsDatabase`, before
    any I/O, and the caller runs the work again with a real session in a thread.  The same code
    runs both ways, so no second copy of the lookups can drift from the first."""

    def __getattr__(self, name: str) -> Any:
        raise NeedsDatabase(name)


MEMORY_ONLY: Session = _MemoryOnly()  # type: ignore[assignment]


def session_for(settings: Settings) -> AbstractContextManager[Session]:
    """`session_scope` on the settings' database."""
    return session_scope(settings.database_url, settings.database_timeout_s)


def within_session(settings: Settings, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``fn(session, *args, **kwargs)`` in one unit of work opened in the calling thread (for
    work an async route hands to a thread: a session dependency would open it in another)."""
    with session_for(settings) as session:
        return fn(session, *args, **kwargs)
