"""The heat-map colour scale a workshop room shares (issue 25): the facilitator's top in C·m/s,
or NULL for the severity preset's (what every earlier room showed by default).

Revision ID: 0008
Revises: 0007
Create Date: 2027-01-08
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("rooms", sa.Column("heatmap_scale", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("rooms") as batch:  # SQLite drops a column by copying the table
        batch.drop_column("heatmap_scale")
