"""Alembic migrations of the service database; `app.store.migrate` runs them (`bfd db upgrade`)."""
