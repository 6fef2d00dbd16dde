"""The store's schema version, kept by Alembic (`fleet db upgrade`).

A fresh database is created from the models and stamped with the newest revision. An existing one
must be at that revision: the coordinator refuses to run on an older schema and says how to
upgrade it, rather than altering tables behind the operator's back. A database made before
migrations existed (no `alembic_version` table) counts as revision 0001, the schema it has.
"""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, inspect
from sqlalchemy.exc import DBAPIError

from fleet.store.errors import SchemaOutdated
from fleet.store.schema import Base

MIGRATIONS = Path(__file__).with_name("migrations")
FIRST = "0001"


def _config(connection: Connection) -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.attributes["connection"] = connection
    return config


def head() -> str:
    return ScriptDirectory(str(MIGRATIONS)).get_current_head()


def current(connection: Connection) -> str | None:
    """The database's revision; FIRST for a database made before migrations; None if empty."""
    revision = MigrationContext.configure(connection).get_current_revision()
    if revision is None and inspect(connection).has_table("episodes"):
        return FIRST
    return revision


def ensure(engine: Engine) -> None:
    """Create an empty database at the newest revision; refuse one that is behind."""
    for attempt in range(3):
        try:
            with engine.begin() as connection:
                revision = current(connection)
                if revision is None:
                    Base.metadata.create_all(connection)
                    command.stamp(_config(connection), "head")
                    return
            break
        except DBAPIError:  # another process created it at the same moment: look again
            if attempt == 2:
                raise
    if revision != head():
        raise SchemaOutdated(
            f"the database is at schema revision {revision}, "
            f"this Fleet needs {head()}: run `fleet db upgrade` (back it up first)"
        )


def upgrade(engine: Engine) -> tuple[str | None, str]:
    """Bring the database to the newest revision, keeping its data; returns (from, to)."""
    with engine.begin() as connection:
        before = current(connection)
        config = _config(connection)
        if before is None:
            Base.metadata.create_all(connection)
            command.stamp(config, "head")
        else:
            if MigrationContext.configure(connection).get_current_revision() is None:
                command.stamp(config, FIRST)
            command.upgrade(config, "head")
    return before, head()
