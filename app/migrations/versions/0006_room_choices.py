"""Choices in workshop rooms: each round's fixed questionnaire (the pairs every participant
answers) and each participant's answers, one per pair (the last answer kept).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "room_questionnaires",
        sa.Column("room_code", sa.String(6), sa.ForeignKey("rooms.code"), primary_key=True),
        sa.Column("round", sa.Integer, primary_key=True),
        sa.Column("questionnaire", sa.Text, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "room_answers",
        sa.Column("room_code", sa.String(6), sa.ForeignKey("rooms.code"), primary_key=True),
        sa.Column("round", sa.Integer, primary_key=True),
        sa.Column("participant_id", sa.String(32), sa.ForeignKey("room_participants.id"), primary_key=True),
        sa.Column("pair_id", sa.String(16), primary_key=True),
        sa.Column("choice", sa.String(8), nullable=False),
        sa.Column("answered_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("room_answers")
    op.drop_table("room_questionnaires")
