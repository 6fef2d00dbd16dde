"""`fleet demo`: what `make demo` runs, on the embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def demo(
    robots: Annotated[int, typer.Option(help="Simulated robots in the training homes.")] = 4,
    homes: Annotated[int, typer.Option(help="Training homes they collect in.")] = 3,
    trainings: Annotated[int, typer.Option(help="Models to train before the demo ends.")] = 3,
    retrain_after: Annotated[int, typer.Option(help="Retrain after this many new episodes.")] = 500,
    episodes_per_model: Annotated[int, typer.Option(help="Grasps per robot with the last promoted model.")] = 60,
    train_args: Annotated[str, typer.Option(help="Arguments for each `fleet train` run.")] = "--stage1-epochs 4 --stage2-epochs 10 --workers 1 --held-out-home home-eval",
    max_minutes: Annotated[float, typer.Option(help="Stop after this many minutes whatever happened.")] = 14.0,
    seed: Annotated[int, typer.Option(help="Seed of the fleet.")] = 0,
    data_dir: Annotated[Path, typer.Option(help="Coordinator data folder (wiped first).")] = Path("fleet-data/demo"),
    viewer: Annotated[bool, typer.Option(help="Also serve the live Rerun viewer at http://127.0.0.1:9090.")] = False,
) -> None:
    """Run the closed loop: collect, retrain, promote, push, and show live success per model."""
    from fleet.cli.common import setup_logging
    from fleet.demo import DemoConfig, render, run_demo
    from sim_fleet.config import HomeConfig, RobotConfig, make_fleet

    setup_logging(False)
    console = Console()
    config = DemoConfig(trainings=trainings, retrain_after=retrain_after, episodes_per_model=episodes_per_model, train_args=train_args, max_minutes=max_minutes, data_dir=data_dir, viewer=viewer)
    fleet = make_fleet(robots, homes, seed, clock_speed=config.clock_speed)
    # One more robot, accurate, in a home of novel objects that training never sees: its episodes
    # are the held-out set that every model is judged on (`--held-out-home home-eval`).
    fleet = type(fleet)(fleet.homes + (HomeConfig("home-eval", novel_objects=True),), fleet.robots + (RobotConfig("r-eval", "home-eval"),), seed=fleet.seed, clock_speed=fleet.clock_speed)
    snap = run_demo(config, {r.id: fleet.to_options(r.id) for r in fleet.robots}, console)
    console.print(render(snap, [r.id for r in fleet.robots], 0))
    console.print(f"logs and data in {data_dir}; `fleet status --data-dir {data_dir}` and `fleet models list --data-dir {data_dir}` show more")
