"""campaigns: bulk precomputes, one job per bridge and vehicle, grouped

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-18 13:10:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "campaigns",
        sa.Column("id", sa.String(length=40), nullable=False),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_campaigns")),
    )
    op.create_table(
        "campaign_jobs",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("campaign_id", sa.String(length=40), nullable=False),
        sa.Column("job_id", sa.String(length=40), nullable=False),
        sa.Column("bridge_id", sa.String(length=40), nullable=False),
        sa.Column("vehicle_id", sa.String(length=60), nullable=False),
        sa.ForeignKeyConstraint(
            ["campaign_id"],
            ["campaigns.id"],
            name=op.f("fk_campaign_jobs_campaign_id_campaigns"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_campaign_jobs_job_id_jobs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_campaign_jobs")),
        sa.UniqueConstraint(
            "campaign_id", "bridge_id", "vehicle_id", name=op.f("uq_campaign_jobs_campaign_id")
        ),
    )
    op.create_index(op.f("ix_campaign_jobs_campaign_id"), "campaign_jobs", ["campaign_id"])
    op.create_index(op.f("ix_campaign_jobs_job_id"), "campaign_jobs", ["job_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_campaign_jobs_job_id"), table_name="campaign_jobs")
    op.drop_index(op.f("ix_campaign_jobs_campaign_id"), table_name="campaign_jobs")
    op.drop_table("campaign_jobs")
    op.drop_table("campaigns")
