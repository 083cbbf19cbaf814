"""profile histories: a stored profile's moment histories per set and speed node (app.store.histories)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18 11:00:00

Float32 histories compress little, so on PostgreSQL they are stored out of line and uncompressed
(EXTERNAL), as the blocks are since 0004.
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "profile_histories",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("set_id", sa.String(length=40), nullable=False),
        sa.Column("profile_id", sa.String(length=40), nullable=False),
        sa.Column("speed_index", sa.Integer(), nullable=False),
        sa.Column("block_sha256", sa.String(length=64), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["set_id"],
            ["response_sets.id"],
            name=op.f("fk_profile_histories_set_id_response_sets"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["profile_id"],
            ["road_profiles.id"],
            name=op.f("fk_profile_histories_profile_id_road_profiles"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_profile_histories")),
        sa.UniqueConstraint("set_id", "profile_id", "speed_index", name=op.f("uq_profile_histories_set_id")),
    )
    op.create_index(op.f("ix_profile_histories_set_id"), "profile_histories", ["set_id"])
    op.create_index(op.f("ix_profile_histories_profile_id"), "profile_histories", ["profile_id"])
    if op.get_bind().dialect.name == "postgresql":
        op.execute("ALTER TABLE profile_histories ALTER COLUMN data SET STORAGE EXTERNAL")


def downgrade() -> None:
    op.drop_index(op.f("ix_profile_histories_profile_id"), table_name="profile_histories")
    op.drop_index(op.f("ix_profile_histories_set_id"), table_name="profile_histories")
    op.drop_table("profile_histories")
