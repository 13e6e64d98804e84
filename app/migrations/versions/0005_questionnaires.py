"""Questionnaires: a scenario's pool of planned paths with its issued pairs (the state of
``planner.choices.design.Questionnaire``), and one answer per questionnaire and pair.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "questionnaires",
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("scenario_source", sa.String(200), nullable=False),
        sa.Column("state", sa.Text, nullable=False),
        sa.Column("revision", sa.Integer, nullable=False),
    )
    op.create_table(
        "questionnaire_answers",
        sa.Column("questionnaire_id", sa.String(32), sa.ForeignKey("questionnaires.id"), primary_key=True),
        sa.Column("pair_id", sa.String(16), primary_key=True),
        sa.Column("choice", sa.String(8), nullable=False),
        sa.Column("answered_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("questionnaire_answers")
    op.drop_table("questionnaires")
