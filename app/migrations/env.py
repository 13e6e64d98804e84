"""Alembic environment: runs on the connection handed in by :func:`app.store.db.migrate`."""

from __future__ import annotations

from alembic import context

from app.store.tables import metadata

config = context.config
connection = config.attributes.get("connection")
if connection is None:  # the alembic command line: build an engine from the URL
    from app.store.db import make_engine

    engine = make_engine(config.get_main_option("sqlalchemy.url") or "")
    with engine.begin() as conn:
        context.configure(connection=conn, target_metadata=metadata, render_as_batch=True)
        context.run_migrations()
else:
    context.configure(connection=connection, target_metadata=metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
