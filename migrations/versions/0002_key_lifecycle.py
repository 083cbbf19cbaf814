"""api keys: last use, expiry, and the admin key that issued an admin-role key

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15 08:00:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.add_column(sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True))
        # admin-role keys: a fingerprint of the environment's admin key that created them; such a
        # key is valid only while that admin key is configured (a rotation revokes them all).
        # Admin-role keys made before this column existed have none and are refused from now on.
        batch.add_column(sa.Column("issuer", sa.String(length=16), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("issuer")
        batch.drop_column("expires_at")
        batch.drop_column("last_used_at")
