"""Engine and sessions.  One place owns commit and rollback: `session_scope` (and the API's session
dependency built on it)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker


@lru_cache(maxsize=8)
def get_engine(url: str, timeout_s: float = 5.0) -> Engine:
    """One engine per URL per process.  SQLite gets foreign keys, WAL (readers do not block the
    writer) and a busy timeout; PostgreSQL a connect timeout, so a stopped database fails fast."""
    if url.startswith("sqlite"):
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
