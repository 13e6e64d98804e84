"""Placeholder of the questionnaires' migration (written on another branch): changes nothing.

The real ``0005_questionnaires`` replaces this file when the branches are merged; it has the same
revision and down revision, so ``0006_room_choices`` follows it either way.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-24
"""

from __future__ import annotations

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    pass


def downgrade() -> None:
    pass
