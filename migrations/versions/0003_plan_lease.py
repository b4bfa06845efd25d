"""A lease on running plans (renewed by the worker holding them) and when a plan was last enqueued:
the sweeper requeues plans whose worker died and republishes queued plans whose message was lost.

Revision ID: 0003_plan_lease
Revises: 0002_facet_coverage
Create Date: 2026-12-16
"""

import sqlalchemy as sa
from alembic import op

revision = "0003_plan_lease"
down_revision = "0002_facet_coverage"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("plans") as batch:
        batch.add_column(sa.Column("worker", sa.String(255), nullable=True))
        batch.add_column(sa.Column("lease_expires_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("enqueued_at", sa.DateTime(timezone=True), nullable=True))
    op.create_index("ix_plans_status_lease_expires_at", "plans", ["status", "lease_expires_at"])


def downgrade() -> None:
    op.drop_index("ix_plans_status_lease_expires_at", table_name="plans")
    with op.batch_alter_table("plans") as batch:
        batch.drop_column("enqueued_at")
        batch.drop_column("lease_expires_at")
        batch.drop_column("worker")
