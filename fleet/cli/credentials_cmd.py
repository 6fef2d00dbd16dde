"""`fleet credentials init|robot|viewer|router`: the fleet CA, and a bundle per robot, viewer or home router.

    fleet credentials init --host coordinator.example.org --host 10.0.0.5
    fleet credentials robot r7          # bundle in fleet-data/credentials/issued/robot-r7/
    fleet credentials viewer ops        # bundle in fleet-data/credentials/issued/viewer-ops/
    fleet credentials router home-3 --host 192.168.1.20   # issued/router-home-3/

A robot's bundle goes to the robot (`fleet agent --robot-id r7 --credentials BUNDLE`); issuing it
also registers r7, so the coordinator lets it in after its next start.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.admin_common import fail
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, has_store, store

app = typer.Typer(
    help="Create the fleet CA and issue credentials to robots, viewers and home routers.",
    no_args_is_help=True,
)
CredDir = Annotated[
    Path | None, typer.Option("--dir", help="Credentials folder (default: <data-dir>/credentials).")
]


def _ca(data_dir: Path, folder: Path | None):
    from fleet.security.credentials import FleetCA

    return FleetCA(folder or data_dir / "credentials")


@app.command("init")
def init(
    host: Annotated[
        list[str] | None,
        typer.Option(
            help=(
                "A name or address robots reach the coordinator at "
                "(repeatable; default localhost, 127.0.0.1)."
            )
        ),
    ] = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    folder: CredDir = None,
) -> None:
    """Create the fleet CA, the coordinator's certificate and the model-signing key."""
    from fleet.protocol.errors import CredentialsError

    ca = _ca(data_dir, folder)
    try:
        ca.init(host or [])
    except CredentialsError as exc:
        fail(str(exc))
    typer.echo(f"fleet CA, coordinator certificate and model-signing key in {ca.root}")
    typer.echo(f"next: fleet coordinator up --credentials {ca.root} --listen tls/<address>:7447")


@app.command("robot")
def robot(
    robot_id: Annotated[str, typer.Argument(help="The robot's id (its certificate's Common Name).")],
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    folder: CredDir = None,
) -> None:
    """Issue a robot's bundle and register the robot, so the router's access control admits it."""
    from fleet.protocol.errors import CredentialsError, ProtocolError
    from fleet.store.leases import LeaseKeeper
    from fleet.store.schema import RobotRow

    try:
        bundle = _ca(data_dir, folder).issue("robot", robot_id)
    except (CredentialsError, ProtocolError) as exc:
        fail(str(exc))
    new_store = not has_store(data_dir, db)
    with store(data_dir, db) as sessions:
        with sessions.begin() as s:
            if s.get(RobotRow, robot_id) is None:
                s.add(RobotRow(robot_id=robot_id, first_seen=time.time()))
        running = LeaseKeeper(sessions, "control", "fleet-credentials").holder_now() is not None
    if new_store:
        where = f"registered in a new store in {data_dir} (which a coordinator on it admits)"
    elif running:
        where = (
            "registered; restart the running coordinator to admit it (its access control is built at start)"
        )
    else:
        where = "registered; the coordinator admits it when it starts"
    typer.echo(f"credentials for robot {robot_id} in {bundle}; {where}")
    typer.echo(
        f"on the robot: fleet agent --robot-id {robot_id} "
        f"--credentials {bundle} --connect tls/<coordinator>:7447"
    )


@app.command("viewer")
def viewer(
    name: Annotated[
        str, typer.Argument(help="A name for this viewer (its certificate's Common Name is viewer-NAME).")
    ],
    data_dir: DataDir = DEFAULT_DATA_DIR,
    folder: CredDir = None,
) -> None:
    """Issue a read-only viewer's bundle (it may subscribe and read models, never publish)."""
    from fleet.protocol.errors import CredentialsError, ProtocolError

    try:
        bundle = _ca(data_dir, folder).issue("viewer", name)
    except (CredentialsError, ProtocolError) as exc:
        fail(str(exc))
    typer.echo(f"credentials for viewer {name} in {bundle} (restart the coordinator to admit it)")


@app.command("router")
def router(
    home: Annotated[
        str,
        typer.Argument(help="The home this router serves (its certificate's Common Name is router-HOME)."),
    ],
    host: Annotated[
        list[str] | None,
        typer.Option(help="A name or address the home's robots reach the router at (repeatable)."),
    ] = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    folder: CredDir = None,
) -> None:
    """Issue a home router's bundle: it admits that home's robots, and the central router admits it
    for their traffic only."""
    from fleet.protocol.errors import CredentialsError, ProtocolError

    try:
        bundle = _ca(data_dir, folder).issue("router", home, hosts=host or [])
    except (CredentialsError, ProtocolError) as exc:
        fail(str(exc))
    typer.echo(
        f"credentials for the router of {home} in {bundle} (restart the coordinator to admit it); "
        "the bundle holds no CA or signing key"
    )
    typer.echo(
        f"on the home's router: fleet router up --credentials {bundle} "
        "--listen tls/0.0.0.0:7447 --connect tls/<coordinator>:7447 --robot <id> ..."
    )
