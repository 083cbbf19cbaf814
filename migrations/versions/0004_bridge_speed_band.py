"""bridges: the road's speed band; response blocks stored uncompressed on PostgreSQL

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15 13:00:00

A block's bytes are quantised moments that compress little; PostgreSQL's default (EXTENDED)
tried pglz on every one at store and decompressed at every read.  EXTERNAL keeps them out of line
and uncompressed, so a cold query reads its blocks without decompressing them.  (Rows stored
before keep their form until rewritten.)
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("bridges") as batch:
        batch.add_column(sa.Column("speed_min_kmh", sa.Float(), nullable=True))
        batch.add_column(sa.Column("speed_max_kmh", sa.Float(), nullable=True))
    if op.get_bind().dialect.name == "postgresql":
        op.execute("ALTER TABLE response_blocks ALTER COLUMN data SET STORAGE EXTERNAL")


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("ALTER TABLE response_blocks ALTER COLUMN data SET STORAGE EXTENDED")
    with op.batch_alter_table("bridges") as batch:
        batch.drop_column("speed_max_kmh")
        batch.drop_column("speed_min_kmh")
