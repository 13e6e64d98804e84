"""The library's tables (SQLAlchemy Core); the migrations in ``app/migrations`` create them."""

from __future__ import annotations

from sqlalchemy import (
    Column,
    DateTime,
    ForeignKey,
    Integer,
    MetaData,
    String,
    Text,
)
from sqlalchemy import Table as _Table

metadata = MetaData()

scenarios = _Table(
    "scenarios",
    metadata,
    Column("id", String(64), primary_key=True, comment="generated id (uuid4 hex)"),
    Column("name", String(200), nullable=False, comment="name of the head revision, for listing"),
    Column("head_revision", Integer, nullable=False, comment="newest revision number"),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("updated_at", DateTime(timezone=True), nullable=False),
    Column("deleted_at", DateTime(timezone=True), nullable=True, comment="soft delete; NULL = live"),
    Column("owner_hash", String(64), nullable=True,
           comment="SHA-256 of the key of the designer tab that saved it (NULL: none; the token saves over it)"),
)

revisions = _Table(
    "revisions",
    metadata,
    Column("scenario_id", String(64), ForeignKey("scenarios.id"), primary_key=True),
    Column("revision", Integer, primary_key=True, comment="1, 2, ...; never overwritten"),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("name", String(200), nullable=False),
    Column("body", Text, nullable=False, comment="the scenario JSON (schema_version inside)"),
    Column("sha256", String(64), nullable=False, comment="sha256 of body, checked on read"),
)
