"""The rooms' tables (SQLAlchemy Core); migrations ``0004_rooms`` and ``0006_room_choices`` create them,
``0007_room_principle`` adds each submission's principle, ``0008_room_heatmap_scale`` the room's heat-map scale."""

from __future__ import annotations

from sqlalchemy import Column, DateTime, Float, ForeignKey, Integer, MetaData, String, Table, Text, UniqueConstraint

metadata = MetaData()

rooms = Table(
    "rooms",
    metadata,
    Column("code", String(6), primary_key=True, comment="the join code (6 characters of CODE_ALPHABET)"),
    Column("title", String(200), nullable=False),
    Column("phase", String(16), nullable=False, comment="lobby, weigh, choose, reveal or closed"),
    Column("round", Integer, nullable=False, comment="1, 2, ..."),
    Column("scenario", Text, nullable=False, comment="the room's scenario JSON, fixed when the room is made"),
    Column("scenario_source", String(200), nullable=False, comment="library id@revision, or 'body'"),
    Column("facilitator_key_hash", String(64), nullable=False, comment="sha256 of the facilitator's key"),
    Column("heatmap_scale", Float, nullable=True,
           comment="top of every tab's heat-map colour scale [C·m/s]; NULL: the severity preset's"),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("updated_at", DateTime(timezone=True), nullable=False),
)

participants = Table(
    "room_participants",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("room_code", String(6), ForeignKey("rooms.code"), nullable=False),
    Column("name", String(40), nullable=False, comment="as typed (stripped)"),
    Column("name_key", String(160), nullable=False, comment="casefolded name: unique in the room"),
    Column("key_hash", String(64), nullable=False, comment="sha256 of the participant's key"),
    Column("joined_at", DateTime(timezone=True), nullable=False),
    UniqueConstraint("room_code", "name_key", name="uq_room_participant_name"),
)

plans = Table(
    "room_plans",
    metadata,
    Column("room_code", String(6), ForeignKey("rooms.code"), primary_key=True),
    Column("weights_hash", String(64), primary_key=True,
           comment="sha256 of each obstacle's C in the plan (and its principle where not total)"),
    Column("plan", Text, nullable=False, comment="status, J1, manoeuvre, trajectory, shares (JSON)"),
    Column("created_at", DateTime(timezone=True), nullable=False),
)

submissions = Table(
    "room_submissions",
    metadata,
    Column("participant_id", String(32), ForeignKey("room_participants.id"), primary_key=True),
    Column("round", Integer, primary_key=True),
    Column("room_code", String(6), ForeignKey("rooms.code"), nullable=False),
    Column("severity_table", Text, nullable=False, comment="every kind's C (the room's table where not given)"),
    Column("severity", Text, nullable=False, comment="obstacle id -> C overrides given"),
    Column("comment", Text, nullable=False),
    Column("principle", String(16), nullable=False, server_default="total",
           comment="whose harm counts in its plan: total or worst_off"),
    Column("weights_hash", String(64), nullable=False, comment="the room_plans row of this submission"),
    Column("submitted_at", DateTime(timezone=True), nullable=False),
)

questionnaires = Table(
    "room_questionnaires",
    metadata,
    Column("room_code", String(6), ForeignKey("rooms.code"), primary_key=True),
    Column("round", Integer, primary_key=True),
    Column("questionnaire", Text, nullable=False, comment="the round's pairs: planner.choices Questionnaire.to_dict()"),
    Column("created_at", DateTime(timezone=True), nullable=False),
)

answers = Table(
    "room_answers",
    metadata,
    Column("room_code", String(6), ForeignKey("rooms.code"), primary_key=True),
    Column("round", Integer, primary_key=True),
    Column("participant_id", String(32), ForeignKey("room_participants.id"), primary_key=True),
    Column("pair_id", String(16), primary_key=True, comment="a pair of the round's questionnaire"),
    Column("choice", String(8), nullable=False, comment="a, b or either (the last answer to the pair)"),
    Column("answered_at", DateTime(timezone=True), nullable=False),
)
