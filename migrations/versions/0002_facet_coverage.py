"""Per-facet coverage of a result, as a bitset (the plan viewer and preview colour facets by it).

Revision ID: 0002_facet_coverage
Revises: 0001_initial
Create Date: 2026-12-13
"""

import sqlalchemy as sa
from alembic import op

revision = "0002_facet_coverage"
down_revision = "0001_initial"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("results", sa.Column("facet_covered", sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    # batch: SQLite rebuilds the table where it cannot drop a column in place
    with op.batch_alter_table("results") as batch:
        batch.drop_column("facet_covered")
