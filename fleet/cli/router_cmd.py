"""`fleet router up`: a Zenoh router for a home, a site, or the centre of a mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.options import DEFAULT_DATA_DIR, Db, has_store, store
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT

app = typer.Typer(help="Run a Zenoh router (for machines without zenohd).", no_args_is_help=True)

# The router's own flags, shared by `up` and `config`, which must take the same ones. For a router
# --connect and --credentials mean other things than for a client (options.py), so they have their own.
Listen = Annotated[list[str] | None, typer.Option(help="Endpoint to listen on (repeatable).")]
Uplink = Annotated[
    list[str] | None, typer.Option(help="Another router to connect to, e.g. the central one (repeatable).")
]
AclFleetId = Annotated[str, typer.Option(help="Fleet id (for the access control's keys).")]
RouterCredentials = Annotated[
    Path | None,
    typer.Option(
        help=(
            "TLS-only links with access control. "
            "A home router: its own bundle (`fleet credentials router HOME`), admitting --robot "
            "(or, with a store, the home's registered robots). "
            "The central router: the fleet's credentials folder, "
            "with the robot registry from --db or --data-dir."
        )
    ),
]
Robots = Annotated[
    list[str] | None,
    typer.Option(
        "--robot",
        help=(
            "A robot this home router admits (repeatable; default: "
            "the home's robots in the store, if one is given)."
        ),
    ),
]
RegistryDataDir = Annotated[
    Path, typer.Option(help="The coordinator's data folder (for its robot registry).")
]


def _config(
    listen: list[str] | None,
    connect: list[str] | None,
    fleet_id: str,
    credentials: Path | None,
    data_dir: Path,
    db: str | None,
    robot: list[str] | None = None,
):
    from fleet.protocol import Keys
    from fleet.router import home_router_config, registered_robots, robots_by_home, router_config
    from fleet.security.acl import ROUTER_PREFIX
    from fleet.security.credentials import FleetCA, Security, common_name_of

    keys, listen, connect = Keys(fleet_id), listen or [DEFAULT_ENDPOINT], connect or []
    if credentials is None:
        return router_config(keys, listen, connect, None, [])
    stored = has_store(data_dir, db)

    def registry(read):
        with store(data_dir, db) as sessions:
            return read(sessions)

    if not FleetCA(credentials).exists():  # a home router's own bundle
        home = common_name_of(credentials).removeprefix(ROUTER_PREFIX)
        robots = robot or (registry(robots_by_home).get(home, []) if stored else [])
        if not robots:
            raise typer.BadParameter(
                (
                    "no robots to admit: name them with --robot, "
                    f"or give the store (--db / --data-dir) where home {home}'s robots are registered"
                ),
                param_hint="--robot",
            )
        return home_router_config(keys, listen, connect, credentials, robots)
    security = Security.load(credentials)
    return router_config(
        keys, listen, connect, security, registry(registered_robots), registry(robots_by_home)
    )


@app.command("up")
def up(
    listen: Listen = None,
    connect: Uplink = None,
    fleet_id: AclFleetId = DEFAULT_FLEET_ID,
    credentials: RouterCredentials = None,
    data_dir: RegistryDataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    robot: Robots = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Route the fleet's traffic until SIGINT or SIGTERM."""
    from fleet.router import run_router

    setup_logging(verbose)
    stop = stop_on_signals()
    config = _config(listen, connect, fleet_id, credentials, data_dir, db, robot)
    run_router(
        config,
        stop,
        f"listening on {','.join(listen or [DEFAULT_ENDPOINT])}"
        + (f", connected to {','.join(connect)}" if connect else ""),
    )


@app.command("config")
def config(
    listen: Listen = None,
    connect: Uplink = None,
    fleet_id: AclFleetId = DEFAULT_FLEET_ID,
    credentials: RouterCredentials = None,
    data_dir: RegistryDataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    robot: Robots = None,
) -> None:
    """Print the same router's configuration as JSON, for `zenohd -c FILE` where zenohd is installed."""
    typer.echo(str(_config(listen, connect, fleet_id, credentials, data_dir, db, robot)))
