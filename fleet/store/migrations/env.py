"""Alembic's environment for the coordinator's store: runs on the connection `fleet db` hands it."""

from __future__ import annotations

from alembic import context

from fleet.store.schema import Base

connection = context.config.attributes["connection"]
# SQLite alters tables by copying them ("batch" mode); PostgreSQL alters them in place.
context.configure(
    connection=connection, target_metadata=Base.metadata, render_as_batch=connection.dialect.name == "sqlite"
)
with context.begin_transaction():
    context.run_migrations()
