"""Who may save over a scenario from the designer: the SHA-256 of the key of the tab that saved it
first (NULL: saved through the REST API, or before owners; only the facilitator's token saves over it).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("scenarios", sa.Column("owner_hash", sa.String(64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scenarios") as batch:  # SQLite drops a column by copying the table
        batch.drop_column("owner_hash")
