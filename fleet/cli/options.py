"""The options many `fleet` commands share, declared once, and the store that --data-dir and --db name.

As zenoh-python's examples share their connection flags in one common.py: a default or a help text
written in each command drifts apart. A command takes

    data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None

and opens the store with `with store(data_dir, db) as sessions:`. A command whose help must say more
(`fleet train` reads its store as the dataset) declares its own text, and still takes its default
from here; `fleet coordinator up`, which makes the folder, takes both from CoordinatorConfig's
data_dir, the field this default is read from.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fleet.cli.config_options import field_default

if TYPE_CHECKING:  # every `fleet` command loads this module; only those that open the store need SQL
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session, sessionmaker

# The folder the coordinator makes its store in by default, relative to where a command runs:
# `fleet coordinator up` and then `fleet status` in one folder find the same store without a flag.
DEFAULT_DATA_DIR: Path = field_default("fleet.coordinator.service:CoordinatorConfig", "data_dir")

DataDir = Annotated[Path, typer.Option(help="The coordinator's data folder.")]
Db = Annotated[
    str | None,
    typer.Option(
        help="SQLAlchemy URL of the store, e.g. postgresql+psycopg://fleet@db/fleet "
        "(default: SQLite in --data-dir)."
    ),
]
# Where a process joins the fleet as a client (the agent, the viewer); default: DEFAULT_ENDPOINT.
Connect = Annotated[list[str] | None, typer.Option(help="Zenoh router endpoint to connect to (repeatable).")]
# Default: fleet.protocol's DEFAULT_FLEET_ID, the one the protocol's keys are built with.
FleetId = Annotated[str, typer.Option(help="Fleet id: all keys live under fleet/<fleet-id>/.")]
# The fleet's own folder (`fleet credentials init`), for the commands that sign a model they register.
Credentials = Annotated[
    Path | None,
    typer.Option(
        help="The fleet's credentials folder (`fleet credentials init`), to sign the new model "
        "(needed where agents verify signatures)."
    ),
]
# A bundle issued to a viewer, for the commands that only read what the fleet publishes.
ViewerCredentials = Annotated[
    Path | None,
    typer.Option(
        help="A viewer's credentials bundle (`fleet credentials viewer NAME`), for a fleet behind TLS."
    ),
]


def has_store(data_dir: Path, db: str | None) -> bool:
    """Whether there is a store to read: a --db URL is taken at its word, a SQLite file must exist."""
    from fleet.store.database import store_file

    return db is not None or store_file(data_dir).exists()


@contextmanager
def store_engine(data_dir: Path, db: str | None, *, create: bool = True) -> Iterator[Engine]:
    """The store's engine, disposed of on the way out. With `create`, an empty store gets the schema
    and an outdated one is refused (fleet/store/database.py); `fleet db` opens it without."""
    from fleet.store.database import open_engine, store_url

    engine = open_engine(store_url(data_dir, db), create=create)
    try:
        yield engine
    finally:
        engine.dispose()


@contextmanager
def store(data_dir: Path, db: str | None) -> Iterator[sessionmaker[Session]]:
    """Sessions on the store in `data_dir` (or at `db`), for as long as the block runs."""
    from fleet.store.database import session_factory

    with store_engine(data_dir, db) as engine:
        yield session_factory(engine)
