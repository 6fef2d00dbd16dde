"""`fleet db upgrade|current`: the store's schema revision (Alembic), on SQLite or PostgreSQL."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(help="The coordinator store's schema: show it, upgrade it.", no_args_is_help=True)
DataDir = Annotated[Path, typer.Option(help="The coordinator's data folder (its default SQLite file).")]
Db = Annotated[
    str | None, typer.Option(help="SQLAlchemy URL of the store, e.g. postgresql+psycopg://fleet@db/fleet.")
]


def _engine(data_dir: Path, db: str | None):
    from fleet.store.database import open_engine, sqlite_url

    return open_engine(db or sqlite_url(data_dir / "fleet.db"), create=False)


@app.command("upgrade")
def upgrade(data_dir: DataDir = Path("fleet-data"), db: Db = None) -> None:
    """Migrate the store to this Fleet's schema, keeping its data (stop the coordinators first)."""
    from fleet.store import schema_version

    engine = _engine(data_dir, db)
    before, after = schema_version.upgrade(engine)
    engine.dispose()
    typer.echo(f"schema: {before or 'empty'} -> {after}" if before != after else f"schema already at {after}")


@app.command("current")
def current(data_dir: DataDir = Path("fleet-data"), db: Db = None) -> None:
    """Print the store's schema revision and the one this Fleet needs."""
    from fleet.store import schema_version

    engine = _engine(data_dir, db)
    with engine.connect() as connection:
        revision = schema_version.current(connection)
    engine.dispose()
    typer.echo(f"store at {revision or 'empty'}; this Fleet needs {schema_version.head()}")
