"""`fleet router up`: a Zenoh router for a home, a site, or the centre of a mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.protocol.session import DEFAULT_ENDPOINT

app = typer.Typer(help="Run a Zenoh router (for machines without zenohd).", no_args_is_help=True)


@app.command("up")
def up(
    listen: Annotated[list[str] | None, typer.Option(help="Endpoint to listen on (repeatable).")] = None,
    connect: Annotated[list[str] | None, typer.Option(help="Another router to connect to, e.g. the central one (repeatable).")] = None,
    fleet_id: Annotated[str, typer.Option(help="Fleet id (for the access control's keys).")] = "default",
    credentials: Annotated[Path | None, typer.Option(help="Credentials folder: TLS-only links and access control from the robot registry (needs --db or --data-dir).")] = None,
    data_dir: Annotated[Path, typer.Option(help="The coordinator's data folder (for its robot registry).")] = Path("fleet-data"),
    db: Annotated[str | None, typer.Option(help="SQLAlchemy URL of the coordinator's store.")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Route the fleet's traffic until SIGINT or SIGTERM."""
    from fleet.protocol import Keys
    from fleet.router import registered_robots, router_config, run_router
    from fleet.security.credentials import Security
    from fleet.store.database import sqlite_url

    setup_logging(verbose)
    stop = stop_on_signals()
    listen, connect = listen or [DEFAULT_ENDPOINT], connect or []
    security = Security.load(credentials) if credentials else None
    robots = registered_robots(db or sqlite_url(data_dir / "fleet.db")) if security else []
    config = router_config(Keys(fleet_id), listen, connect, security, robots)
    run_router(config, stop, f"listening on {','.join(listen)}" + (f", connected to {','.join(connect)}" if connect else ""))
