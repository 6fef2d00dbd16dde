"""`fleet coordinator up`: the coordinator service with its embedded Zenoh router."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.protocol.session import DEFAULT_ENDPOINT

app = typer.Typer(help="Run the coordinator.", no_args_is_help=True)


@app.command("up")
def up(
    data_dir: Annotated[Path, typer.Option(help="Folder for the SQLite file and the blob store.")] = Path("fleet-data"),
    db: Annotated[str | None, typer.Option(help="SQLAlchemy URL of the store (default: SQLite in --data-dir).")] = None,
    listen: Annotated[list[str] | None, typer.Option(help="Endpoint for the embedded router to listen on (repeatable).")] = None,
    connect: Annotated[list[str] | None, typer.Option(help="Join existing Zenoh routers instead of embedding one (repeatable).")] = None,
    fleet_id: Annotated[str, typer.Option(help="Fleet id: all keys live under fleet/<fleet-id>/.")] = "default",
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Start the coordinator: router, ingest, presence; runs until SIGINT or SIGTERM."""
    from fleet.coordinator.service import CoordinatorConfig, run_coordinator

    setup_logging(verbose)
    config = CoordinatorConfig(data_dir=data_dir, db_url=db, fleet_id=fleet_id, listen=listen or [DEFAULT_ENDPOINT], connect=connect or [])
    run_coordinator(config, stop_on_signals())
