"""blocks' file digests, a folded bridge name to search by index, who queued a job

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-24 12:20:00

* ``response_blocks.file_sha256``: the SHA-256 of a block's file payload in the host cache
  (app.store.blockstore).  A process checks a mapped file against this digest, which comes from the
  database, never against one written in the file; rows stored before it have none until a
  process has read the block's checked bytes from the database once (then it is filled in).
* ``bridges.name_folded``: the name case-folded, so that a name search reads an index, not
  every row folded on the fly.  On PostgreSQL the index is a trigram one (pg_trgm), which serves
  ``LIKE '%part%'``; where the extension cannot be created (no privilege) a plain b-tree index of
  the same name stands in, and a search falls back to scanning the column (no folding per row).
* ``profile_histories`` emptied: builds before this one made them from block files they checked
  only against a CRC the file itself carried, so a row may hold histories of a forged block under
  the genuine block's digest (seen in an attacker's review).  They are derived data: the workers'
  fill and the queries make them again, from checked bytes.  Stop every older build before
  upgrading: one still running would go on making such rows.
* ``jobs.api_key_id`` / ``campaigns.api_key_id``: the key that queued them (NULL for jobs queued
  before, by the command line or by the environment's admin key), for the bounds on queued work
  per key; a job may now also be ``cancelled``.
"""

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

BATCH = 1000


def upgrade() -> None:
    op.execute("DELETE FROM profile_histories")
    with op.batch_alter_table("response_blocks") as batch:
        batch.add_column(sa.Column("file_sha256", sa.String(length=64), nullable=True))
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("api_key_id", sa.String(length=40), nullable=True))
        batch.create_index("ix_jobs_api_key_state", ["api_key_id", "state"])
    with op.batch_alter_table("campaigns") as batch:
        batch.add_column(sa.Column("api_key_id", sa.String(length=40), nullable=True))
    with op.batch_alter_table("bridges") as batch:
        batch.add_column(sa.Column("name_folded", sa.String(length=200), nullable=True))
    _fold_names()
    with op.batch_alter_table("bridges") as batch:
        batch.alter_column("name_folded", existing_type=sa.String(length=200), nullable=False)
    _name_index()


def _fold_names() -> None:
    """Python's casefold, the rule the service applies (app.service.catalog), not the database's lower()."""
    bind = op.get_bind()
    bridges = sa.table(
        "bridges",
        sa.column("id", sa.String),
        sa.column("name", sa.String),
        sa.column("name_folded", sa.String),
    )
    last = ""
    while True:
        rows = bind.execute(
            sa.select(bridges.c.id, bridges.c.name)
            .where(bridges.c.id > last)
            .order_by(bridges.c.id)
            .limit(BATCH)
        ).all()
        if not rows:
            return
        for bridge_id, name in rows:
            bind.execute(
                sa.update(bridges).where(bridges.c.id == bridge_id).values(name_folded=name.casefold())
            )
        last = rows[-1][0]


def _name_index() -> None:
    bind = op.get_bind()
    if bind.dialect.name == "postgresql":
        savepoint = bind.begin_nested()
        try:
            bind.execute(sa.text("CREATE EXTENSION IF NOT EXISTS pg_trgm"))
            bind.execute(
                sa.text("CREATE INDEX ix_bridges_name_folded ON bridges USING gin (name_folded gin_trgm_ops)")
            )
            savepoint.commit()
            return
        except sa.exc.DBAPIError:
            savepoint.rollback()
    op.create_index("ix_bridges_name_folded", "bridges", ["name_folded"])


def downgrade() -> None:
    op.drop_index("ix_bridges_name_folded", table_name="bridges")
    with op.batch_alter_table("bridges") as batch:
        batch.drop_column("name_folded")
    with op.batch_alter_table("campaigns") as batch:
        batch.drop_column("api_key_id")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_index("ix_jobs_api_key_state")
        batch.drop_column("api_key_id")
    with op.batch_alter_table("response_blocks") as batch:
        batch.drop_column("file_sha256")
