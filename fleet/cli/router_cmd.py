"""`fleet router up`: a Zenoh router for a home, a site, or the centre of a mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.protocol.session import DEFAULT_ENDPOINT

app = typer.Typer(help="Run a Zenoh router (for machines without zenohd).", no_args_is_help=True)


Listen = Annotated[list[str] | None, typer.Option(help="Endpoint to listen on (repeatable).")]
Connect = Annotated[list[str] | None, typer.Option(help="Another router to connect to, e.g. the central one (repeatable).")]
FleetId = Annotated[str, typer.Option(help="Fleet id (for the access control's keys).")]
Credentials = Annotated[Path | None, typer.Option(help="Credentials folder: TLS-only links and access control from the robot registry (needs --db or --data-dir).")]
DataDir = Annotated[Path, typer.Option(help="The coordinator's data folder (for its robot registry).")]
Db = Annotated[str | None, typer.Option(help="SQLAlchemy URL of the coordinator's store.")]


def _config(listen: list[str] | None, connect: list[str] | None, fleet_id: str, credentials: Path | None, data_dir: Path, db: str | None):  # noqa: ANN202
    from fleet.protocol import Keys
    from fleet.router import registered_robots, router_config
    from fleet.security.credentials import Security
    from fleet.store.database import open_engine, session_factory, sqlite_url

    security = Security.load(credentials) if credentials else None
    robots: list[str] = []
    if security is not None:
        engine = open_engine(db or sqlite_url(data_dir / "fleet.db"))
        try:
            robots = registered_robots(session_factory(engine))
        finally:
            engine.dispose()
    return router_config(Keys(fleet_id), listen or [DEFAULT_ENDPOINT], connect or [], security, robots)


@app.command("up")
def up(
    listen: Listen = None, connect: Connect = None, fleet_id: FleetId = "default", credentials: Credentials = None,
    data_dir: DataDir = Path("fleet-data"), db: Db = None, verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Route the fleet's traffic until SIGINT or SIGTERM."""
    from fleet.router import run_router

    setup_logging(verbose)
    stop = stop_on_signals()
    config = _config(listen, connect, fleet_id, credentials, data_dir, db)
    run_router(config, stop, f"listening on {','.join(listen or [DEFAULT_ENDPOINT])}" + (f", connected to {','.join(connect)}" if connect else ""))


@app.command("config")
def config(
    listen: Listen = None, connect: Connect = None, fleet_id: FleetId = "default", credentials: Credentials = None,
    data_dir: DataDir = Path("fleet-data"), db: Db = None,
) -> None:
    """Print the same router's configuration as JSON, for `zenohd -c FILE` where zenohd is installed."""
    typer.echo(str(_config(listen, connect, fleet_id, credentials, data_dir, db)))
