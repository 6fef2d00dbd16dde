"""`fleet apply fleet.toml`: make the store's homes and robots match a fleet file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.admin_common import DataDir, Db, fail, store


def apply(
    file: Annotated[Path, typer.Argument(help="The fleet file (TOML): [[homes]] and [[robots]]; see `fleet homes --help`.")],
    data_dir: DataDir = Path("fleet-data"),
    db: Db = None,
    dry_run: Annotated[bool, typer.Option(help="Show what would change, change nothing.")] = False,
) -> None:
    """Apply a fleet file idempotently: only what differs from the store is written."""
    from fleet.admin import fleet_file, registry

    try:
        spec = fleet_file.load(file)
    except (OSError, fleet_file.FleetFileError) as exc:
        fail(f"{file}: {exc}")
    with store(data_dir, db) as sessions:
        changes = registry.apply(sessions, spec, dry_run=dry_run)
    for change in changes:
        typer.echo(("would be " if dry_run else "") + str(change))
    typer.echo(f"{len(changes)} change{'s' if len(changes) != 1 else ''}" + (" (dry run)" if dry_run else "") + f"; {len(spec.homes)} homes, {len(spec.robots)} robots in {file}")
