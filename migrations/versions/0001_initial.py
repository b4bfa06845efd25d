"""Initial schema: plans, meshes, results, exports.

Revision ID: 0001_initial
Revises:
Create Date: 2026-12-13
"""

import sqlalchemy as sa
from alembic import op

revision = "0001_initial"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "plans",
        sa.Column("id", sa.String(36), nullable=False),
        sa.Column("owner", sa.String(128), server_default=sa.text("'anonymous'"), nullable=False),
        sa.Column("status", sa.String(16), server_default=sa.text("'queued'"), nullable=False),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("progress_stage", sa.String(64), server_default=sa.text("'queued'"), nullable=False),
        sa.Column("progress_percent", sa.Float(), server_default=sa.text("0"), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("error", sa.JSON(), nullable=True),
        sa.Column("attempts", sa.Integer(), server_default=sa.text("0"), nullable=False),
        sa.Column("idempotency_key", sa.String(255), nullable=True),
        sa.Column("request_sha256", sa.String(64), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_plans"),
        sa.UniqueConstraint("owner", "idempotency_key", name="uq_plans_owner_idempotency_key"),
    )
    op.create_index("ix_plans_owner_created_at_id", "plans", ["owner", "created_at", "id"])
    op.create_index("ix_plans_owner_status_created_at_id", "plans", ["owner", "status", "created_at", "id"])

    op.create_table(
        "meshes",
        sa.Column("plan_id", sa.String(36), nullable=False),
        sa.Column("filename", sa.String(255), nullable=False),
        sa.Column("size_bytes", sa.Integer(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("triangles", sa.Integer(), nullable=False),
        sa.Column("content", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["plan_id"], ["plans.id"], name="fk_meshes_plan_id_plans", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("plan_id", name="pk_meshes"),
    )
    op.create_table(
        "results",
        sa.Column("plan_id", sa.String(36), nullable=False),
        sa.Column("document", sa.JSON(), nullable=False),
        sa.Column("stats", sa.JSON(), nullable=False),
        sa.Column("planner_seconds", sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(["plan_id"], ["plans.id"], name="fk_results_plan_id_plans", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("plan_id", name="pk_results"),
    )
    op.create_table(
        "exports",
        sa.Column("plan_id", sa.String(36), nullable=False),
        sa.Column("format", sa.String(32), nullable=False),
        sa.Column("media_type", sa.String(128), nullable=False),
        sa.Column("filename", sa.String(255), nullable=False),
        sa.Column("size_bytes", sa.Integer(), nullable=False),
        sa.Column("content", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["plan_id"], ["plans.id"], name="fk_exports_plan_id_plans", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("plan_id", "format", name="pk_exports"),
    )


def downgrade() -> None:
    op.drop_table("exports")
    op.drop_table("results")
    op.drop_table("meshes")
    op.drop_index("ix_plans_owner_status_created_at_id", table_name="plans")
    op.drop_index("ix_plans_owner_created_at_id", table_name="plans")
    op.drop_table("plans")
