"""Alembic migrations of the scenario library; :func:`app.store.db.migrate` runs them on start-up."""
