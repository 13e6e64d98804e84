"""Sweep jobs: the key of whoever started one, and the time of each run (a resume is a new run).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("sweeps") as batch:
        batch.add_column(sa.Column("key_hash", sa.String(64), nullable=True))
        batch.add_column(sa.Column("run_started_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("run_first_cell", sa.Integer, nullable=False, server_default="0"))
        batch.add_column(sa.Column("worked_s", sa.Float, nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("sweeps") as batch:
        batch.drop_column("worked_s")
        batch.drop_column("run_first_cell")
        batch.drop_column("run_started_at")
        batch.drop_column("key_hash")
