"""Databases for tests and benchmarks: a fresh PostgreSQL database and its drop, a migrated
database with the presets, and a snapshot of every row."""

import os
import secrets

# the PostgreSQL server the tests create their databases on (one fresh database per test)
PG_URL = os.environ.get("BFD_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def fresh_postgres_database() -> str:
    """The URL of a new, empty database on the server at ``PG_URL``."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"bfd_test_{secrets.token_hex(5)}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return make_url(PG_URL).set(database=name).render_as_string(hide_password=False)


def drop_postgres_database(url: str) -> None:
    """Drop a database made by :func:`fresh_postgres_database`, whoever is still connected to it."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    from app.store.db import get_engine

    get_engine(url).dispose()
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'DROP DATABASE IF EXISTS "{make_url(url).database}" WITH (FORCE)'))
    admin.dispose()


def migrated(url: str) -> str:
    """Migrate the database at ``url`` to the newest schema and seed the presets; returns ``url``."""
    from app.service.catalog import ensure_presets
    from app.store.db import session_scope
    from app.store.migrate import upgrade

    upgrade(url)
    with session_scope(url) as session:
        ensure_presets(session=session)
    return url


def db_snapshot(url: str) -> str:
    """Every row of every table, as text: equal snapshots mean nothing was stored or changed."""
    from sqlalchemy import MetaData, select

    from app.store.db import get_engine

    engine = get_engine(url)
    meta = MetaData()
    meta.reflect(engine)
    with engine.connect() as connection:
        return repr(
            {t.name: sorted(map(repr, connection.execute(select(t)).all())) for t in meta.sorted_tables}
        )
