"""`fleet db upgrade|current`: the store's schema revision (Alembic), on SQLite or PostgreSQL."""

from __future__ import annotations

import typer

from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, store_engine

app = typer.Typer(help="The coordinator store's schema: show it, upgrade it.", no_args_is_help=True)


@app.command("upgrade")
def upgrade(data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Migrate the store to this Fleet's schema, keeping its data (stop the coordinators first)."""
    from fleet.store import schema_version

    # Without `create`: opening must not refuse the outdated schema this command is here to upgrade.
    with store_engine(data_dir, db, create=False) as engine:
        before, after = schema_version.upgrade(engine)
    typer.echo(f"schema: {before or 'empty'} -> {after}" if before != after else f"schema already at {after}")


@app.command("current")
def current(data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Print the store's schema revision and the one this Fleet needs."""
    from fleet.store import schema_version

    with store_engine(data_dir, db, create=False) as engine, engine.connect() as connection:
        revision = schema_version.current(connection)
    typer.echo(f"store at {revision or 'empty'}; this Fleet needs {schema_version.head()}")
