"""`fleet sim up`: a simulated fleet (pybullet robots with per-robot bias) on the real system.

    fleet sim up --robots 3 --homes 2 --episodes 50
    fleet sim up --config fleet.toml --connect tcp/10.0.0.5:7447

The fleet file is the one `fleet apply` reads, with the simulator's own keys (bias, battery,
kind). Started without --connect, the coordinator's store gets the file's homes and robots (or,
for a fleet made from flags, homes whose simulated owners consent); with --connect, apply the
file on the coordinator's side (`fleet apply fleet.toml`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.live import Live
from rich.table import Table

from fleet.cli.common import make_console, setup_logging, stop_on_signals
from fleet.cli.config_options import Flag, field_option, with_configs
from fleet.cli.options import DEFAULT_DATA_DIR, store
from fleet.protocol.session import DEFAULT_ENDPOINT

if TYPE_CHECKING:
    from sim_fleet.bias import RobotBias

app = typer.Typer(help="Run a simulated fleet.", no_args_is_help=True)

# Settings of the simulator's fleet and robots that `fleet sim up` passes on, each from its field.
CLOCK_SPEED = field_option("sim_fleet.config:FleetConfig", "clock_speed")
IMAGE_SIZE = field_option("sim_fleet.robot:SimRobotConfig", "image_size")
# The coordinator it starts takes it as its own --retrain-after (0: never).
RETRAIN_AFTER = field_option(
    "fleet.coordinator.retraining:RetrainConfig",
    Flag(
        "after_episodes",
        "--retrain-after",
        help="The coordinator retrains (and pushes a promoted model to the robots) when this many new "
        "episodes arrived; 0: no retraining during collection.",
    ),
)


@app.command("up")
@with_configs(clock_speed=CLOCK_SPEED, image_size=IMAGE_SIZE, retrain_after=RETRAIN_AFTER)
def up(
    *,
    robots: Annotated[int, typer.Option(help="Number of simulated robots (one agent process each).")] = 3,
    homes: Annotated[int, typer.Option(help="Number of homes the robots are spread over.")] = 2,
    seed: Annotated[int, typer.Option(help="Seed of the fleet: homes, biases and grasps.")] = 0,
    config: Annotated[
        Path | None,
        typer.Option(help="Fleet TOML file (homes, robots, bias, battery) instead of --robots/--homes."),
    ] = None,
    episodes: Annotated[
        int | None, typer.Option(help="Grasps per robot, then stop (default: run until Ctrl-C).")
    ] = None,
    connect: Annotated[
        str | None,
        typer.Option(help="Use the coordinator (router) at this endpoint instead of starting one."),
    ] = None,
    listen: Annotated[
        str, typer.Option(help="Endpoint of the coordinator this command starts.")
    ] = DEFAULT_ENDPOINT,
    data_dir: Annotated[
        Path, typer.Option(help="Coordinator data folder (when it starts one).")
    ] = DEFAULT_DATA_DIR,
    run_dir: Annotated[
        Path, typer.Option(help="Folder for the processes' logs and the agents' outboxes.")
    ] = DEFAULT_DATA_DIR / "run",
    clock_speed: float,
    image_size: int,
    retrain_after: int,
) -> None:
    """Start a coordinator (unless --connect) and one agent process per simulated robot.

    The robots collect with the random policy until a model is promoted: the coordinator this
    command starts retrains as episodes arrive (--retrain-after; 0 turns it off), and the robots
    swap each promoted model in. The fleet clock runs --clock-speed times faster than the wall
    clock (its hours are what batteries, opening hours and drift count in)."""
    from fleet.store.database import store_file
    from fleet.supervisor import LocalFleet
    from sim_fleet.config import load_fleet, make_fleet

    setup_logging(False)
    try:
        fleet = load_fleet(config) if config else make_fleet(robots, homes, seed, clock_speed=clock_speed)
    except (ValueError, KeyError, TypeError) as exc:  # a fleet file the simulator cannot read: say where
        raise typer.BadParameter(str(exc), param_hint="--config") from None
    stop = stop_on_signals()
    console = make_console()
    with LocalFleet(run_dir, connect or listen) as local:
        if connect is None:
            if config is None:  # a fleet made from flags: its simulated owners consent
                local.register(data_dir, {r.id: r.home for r in fleet.robots})
            else:  # the file says who consented (the coordinator refuses homes it does not cover)
                _apply_file(config, data_dir)
            local.start_coordinator(data_dir, ["--retrain-after", str(retrain_after)])
        start = time.time()
        extra = ["--collect"] + (
            ["--max-episodes", str(episodes), "--exit-when-done"] if episodes is not None else []
        )
        for robot in fleet.robots:
            local.start_agent(
                robot.id,
                "sim",
                fleet.to_options(robot.id) | {"clock_start": start, "image_size": image_size},
                extra,
            )
        console.print(f"{len(fleet.robots)} robots in {len(fleet.homes)} homes; logs in {run_dir}")
        db = store_file(data_dir) if connect is None else None
        with Live(_table(fleet, db, local), console=console, refresh_per_second=1) as live:
            while not stop.wait(1.0):
                live.update(_table(fleet, db, local))
                agents_done = [r.id for r in fleet.robots if r.id in local.exited()]
                if len(agents_done) == len(fleet.robots):
                    break
        failed = {n: rc for n, rc in local.exited().items() if rc != 0}
    if failed:
        console.print(f"[red]processes failed: {failed}; see the logs in {run_dir}")
        raise typer.Exit(1)


def _apply_file(path: Path, data_dir: Path) -> None:
    from fleet.admin import fleet_file, roster

    with store(data_dir, None) as sessions:
        roster.apply(sessions, fleet_file.load(path))


def _table(fleet, db: Path | None, local) -> Table:
    counts: dict[str, tuple[int, int]] = {}
    if db is not None and db.exists():
        import sqlite3

        with sqlite3.connect(db, timeout=5) as con:
            try:
                counts = {
                    r: (n, s)
                    for r, n, s in con.execute(
                        "SELECT robot_id, COUNT(*), SUM(success) FROM episodes GROUP BY robot_id"
                    )
                }
            except sqlite3.OperationalError:
                counts = {}
    table = Table(title="Simulated fleet")
    for col in ("robot", "home", "bias (cm)", "process", "episodes stored", "success"):
        table.add_column(col)
    exited = local.exited()
    for r in fleet.robots:
        n, s = counts.get(r.id, (0, 0))
        bias = describe_bias(r.bias)
        state = "running" if r.id not in exited else f"exited {exited[r.id]}"
        table.add_row(r.id, r.home, bias, state, str(n), f"{s / n:.0%}" if n else "-")
    return table


def describe_bias(b: RobotBias) -> str:
    """A bias in a few words: offset (cm), and scale, rotation or drift where it has them."""
    if b.accurate:
        return "accurate"

    def cm(pair: tuple[float, float], digits: int = 1) -> str:
        return f"{100 * pair[0]:+.{digits}f}, {100 * pair[1]:+.{digits}f}"

    parts = [cm(b.offset_m)] if b.offset_m != (0.0, 0.0) else []
    parts += [f"scale {b.scale:+.0%}"] if b.scale else []
    parts += [f"rot {b.rotation_deg:+.1f} deg"] if b.rotation_deg else []
    parts += [f"drift {cm(b.drift_m_per_hour, 2)}/h"] if b.drift_m_per_hour != (0.0, 0.0) else []
    parts += (
        [f"drift {cm(b.drift_m_per_100_grasps, 2)}/100 grasps"]
        if b.drift_m_per_100_grasps != (0.0, 0.0)
        else []
    )
    parts += [f"step {cm(b.step_offset_m)} after {b.step_after_grasps}"] if b.step_after_grasps else []
    return "; ".join(parts)


@app.command("snapshot")
def snapshot(
    out: Annotated[Path, typer.Option(help="Folder for the PNG files.")] = Path("docs"),
    homes: Annotated[int, typer.Option(help="Homes to picture besides the lab.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed of the homes.")] = 0,
    image_size: Annotated[int, typer.Option(help="Image side in pixels.")] = 224,
) -> None:
    """Save one camera image of the lab home and of each of the first homes, as PNG files."""
    import cv2

    from sim_fleet.bias import RobotBias
    from sim_fleet.homes import make_home
    from sim_fleet.robot import SimRobot, SimRobotConfig

    out.mkdir(parents=True, exist_ok=True)
    specs = [make_home("lab", seed, kind="lab")] + [make_home(f"home-{i + 1}", seed) for i in range(homes)]
    for spec in specs:
        robot = SimRobot(
            "snapshot", spec, RobotBias(), config=SimRobotConfig(image_size=image_size, seed=seed)
        )
        rgb = robot.observe().rgb
        robot.close()
        path = out / f"sim-{spec.home_id}.png"
        cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        typer.echo(f"wrote {path}")
