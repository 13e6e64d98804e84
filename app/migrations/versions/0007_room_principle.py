"""Whose harm counts in workshop rooms (issue 22): each submission's principle, 'total' (the
paper's eq. 12, what every earlier submission was planned under) or 'worst_off'.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("room_submissions", sa.Column("principle", sa.String(16), nullable=False, server_default="total"))


def downgrade() -> None:
    with op.batch_alter_table("room_submissions") as batch:  # SQLite drops a column by copying the table
        batch.drop_column("principle")
