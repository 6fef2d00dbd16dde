"""`fleet apply fleet.toml`: make the store's homes and robots match a fleet file."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.admin_common import fail
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, has_store, store


def apply(
    file: Annotated[
        Path,
        typer.Argument(
            help=(
                "The fleet file (TOML), with its tables of homes and of robots; "
                "see the README's 'Operating a fleet'."
            )
        ),
    ],
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    dry_run: Annotated[bool, typer.Option(help="Show what would change, change nothing.")] = False,
) -> None:
    """Apply a fleet file idempotently: only what differs from the store is written."""
    from fleet.admin import fleet_file, roster
    from fleet.admin.errors import FleetFileError

    try:
        spec = fleet_file.load(file)
    except (OSError, FleetFileError) as exc:
        fail(f"{file}: {exc}")
    # A dry run against a store that does not exist yet compares with an empty one, in memory,
    # rather than create the database it was asked not to touch.
    fresh = dry_run and not has_store(data_dir, db)
    with store(data_dir, "sqlite://" if fresh else db) as sessions:
        changes = roster.apply(sessions, spec, dry_run=dry_run)
        withdrawn = roster.withdrawn_consents(sessions, spec)
    for change in changes:
        typer.echo(("would be " if dry_run else "") + str(change))
    for home_id, when in withdrawn:
        typer.echo(
            f"note: home {home_id}'s consent was withdrawn on "
            f"{dt.datetime.fromtimestamp(when, dt.UTC):%Y-%m-%d %H:%M} UTC and stays withdrawn: the file's "
            "consent is the same record; a new consent needs a new `at`"
        )
    typer.echo(
        f"{len(changes)} change{'s' if len(changes) != 1 else ''}"
        + (" (dry run)" if dry_run else "")
        + f"; {len(spec.homes)} homes, {len(spec.robots)} robots in {file}"
    )
