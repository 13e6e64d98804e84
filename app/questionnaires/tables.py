"""The questionnaires' tables (SQLAlchemy Core); migration ``0005_questionnaires`` creates them."""

from __future__ import annotations

from sqlalchemy import Column, DateTime, ForeignKey, Integer, MetaData, String, Table, Text

metadata = MetaData()

questionnaires = Table(
    "questionnaires",
    metadata,
    Column("id", String(32), primary_key=True, comment="secrets.token_urlsafe(16): whoever has it may answer"),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("updated_at", DateTime(timezone=True), nullable=False),
    Column("scenario_source", String(200), nullable=False, comment="library id@revision, or 'body'"),
    Column("state", Text, nullable=False, comment="planner.choices.design.Questionnaire.to_dict() as JSON"),
    Column("revision", Integer, nullable=False, comment="1, then one more for every state written (issued pairs)"),
)

answers = Table(
    "questionnaire_answers",
    metadata,
    Column("questionnaire_id", String(32), ForeignKey("questionnaires.id"), primary_key=True),
    Column("pair_id", String(16), primary_key=True, comment="an issued pair's id: one answer per pair"),
    Column("choice", String(8), nullable=False, comment="a, b or either (the last answer given)"),
    Column("answered_at", DateTime(timezone=True), nullable=False),
)
