"""What the admin commands share: opening the store, and failing with a clear message."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:  # every `fleet` command loads this module; only the admin ones need SQL
    from sqlalchemy.orm import Session, sessionmaker

DataDir = Annotated[Path, typer.Option(help="The coordinator's data folder.")]
Db = Annotated[str | None, typer.Option(help="SQLAlchemy URL of the store (default: SQLite in --data-dir).")]


@contextmanager
def store(data_dir: Path, db: str | None) -> Iterator[sessionmaker[Session]]:
    from fleet.store.database import open_engine, session_factory, sqlite_url

    engine = open_engine(db or sqlite_url(data_dir / "fleet.db"))
    try:
        yield session_factory(engine)
    finally:
        engine.dispose()


def fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(1)
