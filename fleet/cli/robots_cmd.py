"""`fleet robots add|list|show|retire|calibrate`: the robots of the fleet, where they are, and their
noise model."""

from __future__ import annotations

import time
from typing import Annotated

import typer
from rich.table import Table

from fleet.cli.admin_common import fail
from fleet.cli.common import make_console
from fleet.cli.options import DEFAULT_DATA_DIR, Credentials, DataDir, Db, store

app = typer.Typer(help="Register robots, assign them to homes, retire them.", no_args_is_help=True)
console = make_console()
RobotId = Annotated[str, typer.Argument(help="The robot's id.")]


@app.command("add")
def add(
    robot_id: RobotId,
    home: Annotated[
        str | None, typer.Option(help="The home it works in (registered first with `fleet homes add`).")
    ] = None,
    hardware: Annotated[
        str, typer.Option(help="What it is made of, e.g. 'LoCoBot base, Dobot arm, NUC'.")
    ] = "",
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Register a robot (or move it to another home and describe it, if it is known)."""
    from fleet.admin import fleet_file, roster
    from fleet.admin.errors import FleetFileError
    from fleet.store.schema import Home

    try:
        spec = fleet_file.RobotSpec(
            id=fleet_file.valid_id(robot_id, "robot id"), home=home, hardware=hardware
        )
    except FleetFileError as exc:
        fail(str(exc))
    with store(data_dir, db) as sessions, sessions.begin() as s:
        if home is not None and s.get(Home, home) is None:
            fail(f"no home {home!r}: `fleet homes add {home}` first")
        change = roster.upsert_robot(s, spec, time.time())
    typer.echo(str(change) if change else f"robot {robot_id}: unchanged")


@app.command("retire")
def retire(robot_id: RobotId, data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Take a robot out of service: no more sessions, and the router's access control drops it at the
    next start."""
    from fleet.store.schema import RobotRow

    with store(data_dir, db) as sessions, sessions.begin() as s:
        robot = s.get(RobotRow, robot_id)
        if robot is None:
            fail(f"no robot {robot_id!r}")
        robot.status = "retired"
    typer.echo(f"robot {robot_id} retired")


@app.command("list")
def list_robots(data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Every robot: status, home, hardware, online, episodes."""
    from sqlalchemy import func, select

    from fleet.store.schema import EpisodeRow, RobotRow

    table = Table(title="Robots")
    for col in ("robot", "status", "home", "hardware", "online", "episodes", "model"):
        table.add_column(col)
    with store(data_dir, db) as sessions, sessions() as s:
        counts = dict(
            s.execute(select(EpisodeRow.robot_id, func.count()).group_by(EpisodeRow.robot_id)).all()
        )
        for r in s.scalars(select(RobotRow).order_by(RobotRow.robot_id)):
            table.add_row(
                r.robot_id,
                r.status,
                r.home_id or "-",
                r.hardware or "-",
                "yes" if r.online else "no",
                str(counts.get(r.robot_id, 0)),
                r.model_version or "-",
            )
    console.print(table)


@app.command("show")
def show(robot_id: RobotId, data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """One robot in full."""
    from sqlalchemy import func, select

    from fleet.store.schema import EpisodeRow, RobotRow

    with store(data_dir, db) as sessions, sessions() as s:
        r = s.get(RobotRow, robot_id)
        if r is None:
            fail(f"no robot {robot_id!r}")
        n = s.scalar(select(func.count()).select_from(EpisodeRow).where(EpisodeRow.robot_id == robot_id))
    table = Table(show_header=False, title=f"robot {robot_id}")
    for k, v in (
        ("status", r.status),
        ("home", r.home_id or "-"),
        ("hardware", r.hardware or "-"),
        ("online", "yes" if r.online else "no"),
        ("state", r.state),
        (
            "battery (base, computer)",
            "-" if r.battery_base is None else f"{r.battery_base:.0%}, {r.battery_computer:.0%}",
        ),
        ("model", r.model_version or "-"),
        ("episodes", str(n)),
        ("waiting in its outbox", str(r.pending_episodes)),
    ):
        table.add_row(k, v)
    console.print(table)


@app.command("calibrate")
def calibrate(
    robot_id: RobotId,
    episodes: Annotated[int, typer.Option(help="Fit on the robot's most recent N episodes.")] = 200,
    promote: Annotated[
        bool,
        typer.Option(help="Promote the calibrated model (the coordinator then pushes it to the robots)."),
    ] = True,
    credentials: Credentials = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Fit one robot's noise parameters into the current model (the rest frozen), in seconds: a new
    robot, or one whose error drifted."""
    from fleet.calibration import calibrate_robot
    from fleet.coordinator.errors import RegistryError
    from fleet.coordinator.model_registry import ModelRegistry
    from fleet.protocol.errors import CredentialsError
    from fleet.security.credentials import Security

    try:
        signer = Security.load(credentials).signer if credentials else None
    except CredentialsError as exc:
        fail(str(exc))
    t0 = time.time()
    with store(data_dir, db) as sessions:
        try:
            done = calibrate_robot(
                sessions,
                ModelRegistry(sessions, signer=signer),
                data_dir / "blobs",
                data_dir / "models",
                robot_id,
                episodes=episodes,
                promote=promote,
            )
        except RegistryError as exc:
            fail(str(exc))
    r = done.report
    typer.echo(
        f"{done.version}: {done.base_version} with {robot_id} {'added' if r.new_robot else 'recalibrated'} "
        f"on {r.episodes} episodes in {time.time() - t0:.1f} s; "
        f"mean predicted shift {r.shift_px[0]:+.1f}, {r.shift_px[1]:+.1f} px; "
        f"loss {r.loss_before:.3f} -> {r.loss_after:.3f}; "
        + ("promoted (a running coordinator pushes it)" if promote else "registered, not promoted")
    )
