"""bridges: the owner's inventory number (external_id, unique) and the deck's ends

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18 12:30:00

The ends are four floats, not a geometry type: SQLite has none, and an index on the start's
(latitude, longitude) is all `bridges ahead` needs to prefilter a 10 km corridor
(app.service.catalog.bridges_ahead; benchmarks/fleet.py measures it on 10,000 bridges).
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("bridges") as batch:
        batch.add_column(sa.Column("external_id", sa.String(length=100), nullable=True))
        batch.add_column(sa.Column("start_lat", sa.Float(), nullable=True))
        batch.add_column(sa.Column("start_lon", sa.Float(), nullable=True))
        batch.add_column(sa.Column("end_lat", sa.Float(), nullable=True))
        batch.add_column(sa.Column("end_lon", sa.Float(), nullable=True))
        batch.add_column(sa.Column("road", sa.String(length=200), nullable=True))
        batch.create_unique_constraint("uq_bridges_external_id", ["external_id"])
        batch.create_index("ix_bridges_start", ["start_lat", "start_lon"])


def downgrade() -> None:
    with op.batch_alter_table("bridges") as batch:
        batch.drop_index("ix_bridges_start")
        batch.drop_constraint("uq_bridges_external_id", type_="unique")
        for column in ("road", "end_lon", "end_lat", "start_lon", "start_lat", "external_id"):
            batch.drop_column(column)
