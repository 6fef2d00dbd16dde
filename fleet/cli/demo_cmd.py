"""`fleet demo`: what `make demo` runs, on the embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def demo(
    robots: Annotated[int, typer.Option(help="Simulated robots.")] = 4,
    homes: Annotated[int, typer.Option(help="Homes they collect in.")] = 3,
    episodes: Annotated[int, typer.Option(help="Grasps per robot.")] = 40,
    seed: Annotated[int, typer.Option(help="Seed of the fleet.")] = 0,
    data_dir: Annotated[Path, typer.Option(help="Coordinator data folder (wiped first).")] = Path("fleet-data/demo"),
) -> None:
    """Start the coordinator and a simulated fleet, collect, and show the fleet's status."""
    import shutil

    from fleet.cli.sim_cmd import up
    from fleet.cli.status_cmd import status

    shutil.rmtree(data_dir, ignore_errors=True)
    up(robots=robots, homes=homes, seed=seed, config=None, episodes=episodes, connect=None, listen="tcp/127.0.0.1:7447", data_dir=data_dir, run_dir=data_dir / "run", clock_speed=60.0, image_size=128)
    status(data_dir=data_dir, db=None)
