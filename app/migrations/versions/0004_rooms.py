"""Workshop rooms: the room (its fixed scenario, phase and round), its participants, one submission
per participant and round, and the plans of the room's weight tables (one per distinct table).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "rooms",
        sa.Column("code", sa.String(6), primary_key=True),
        sa.Column("title", sa.String(200), nullable=False),
        sa.Column("phase", sa.String(16), nullable=False),
        sa.Column("round", sa.Integer, nullable=False),
        sa.Column("scenario", sa.Text, nullable=False),
        sa.Column("scenario_source", sa.String(200), nullable=False),
        sa.Column("facilitator_key_hash", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "room_participants",
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("room_code", sa.String(6), sa.ForeignKey("rooms.code"), nullable=False),
        sa.Column("name", sa.String(40), nullable=False),
        sa.Column("name_key", sa.String(160), nullable=False),
        sa.Column("key_hash", sa.String(64), nullable=False),
        sa.Column("joined_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("room_code", "name_key", name="uq_room_participant_name"),
    )
    op.create_index("ix_room_participants_room", "room_participants", ["room_code"])
    op.create_table(
        "room_plans",
        sa.Column("room_code", sa.String(6), sa.ForeignKey("rooms.code"), primary_key=True),
        sa.Column("weights_hash", sa.String(64), primary_key=True),
        sa.Column("plan", sa.Text, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "room_submissions",
        sa.Column("participant_id", sa.String(32), sa.ForeignKey("room_participants.id"), primary_key=True),
        sa.Column("round", sa.Integer, primary_key=True),
        sa.Column("room_code", sa.String(6), sa.ForeignKey("rooms.code"), nullable=False),
        sa.Column("severity_table", sa.Text, nullable=False),
        sa.Column("severity", sa.Text, nullable=False),
        sa.Column("comment", sa.Text, nullable=False),
        sa.Column("weights_hash", sa.String(64), nullable=False),
        sa.Column("submitted_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_room_submissions_room_round", "room_submissions", ["room_code", "round"])


def downgrade() -> None:
    op.drop_index("ix_room_submissions_room_round", "room_submissions")
    op.drop_table("room_submissions")
    op.drop_table("room_plans")
    op.drop_index("ix_room_participants_room", "room_participants")
    op.drop_table("room_participants")
    op.drop_table("rooms")
