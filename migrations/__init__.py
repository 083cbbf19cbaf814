"""Alembic migrations of the service database; `app.migrate` runs them (`bfd db upgrade`)."""
