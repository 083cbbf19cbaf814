"""Alembic environment: the URL comes from the config (set by app.migrate), the metadata from
app.models, so autogenerate compares against the models."""

from alembic import context
from sqlalchemy import pool

from app.db import get_engine
from app.models import Base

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
        context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
