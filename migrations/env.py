"""Alembic environment: the URL comes from the config (set by app.store.migrate), the metadata from
app.store.tables, so autogenerate compares against the models."""

from alembic import context
from sqlalchemy import Connection, pool

from app.store.db import get_engine
from app.store.tables import Base

config = context.config
url = config.get_main_option("sqlalchemy.url")


def run_migrations_offline() -> None:
    context.configure(url=url, target_metadata=Base.metadata, literal_binds=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = get_engine(url) if url else None
    assert engine is not None, "sqlalchemy.url is not set"
    _ = pool  # the service's own engine (SQLite pragmas, PostgreSQL timeouts) is used as is
    with engine.connect() as connection:
        if connection.dialect.name != "sqlite":
            _migrate(connection)
            return
        # SQLite alters a table in batch mode by copying it, dropping it and renaming the copy;
        # with foreign keys on, the drop deletes every row that refers to it (ON DELETE CASCADE:
        # an upgrade to 0006 emptied road_profiles so).  Off while migrating (the pragma is a
        # no-op inside a transaction, so before it), checked before the commit, on again after.
        connection.exec_driver_sql("PRAGMA foreign_keys = OFF")
        connection.commit()
        try:
            _migrate(connection, check_foreign_keys=True)
        finally:
            connection.exec_driver_sql("PRAGMA foreign_keys = ON")
            connection.commit()


def _migrate(connection: Connection, check_foreign_keys: bool = False) -> None:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
        if check_foreign_keys:
            broken = connection.exec_driver_sql("PRAGMA foreign_key_check").all()
            if broken:
                raise RuntimeError(f"the migration left rows that refer to nothing: {broken[:5]}")


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
