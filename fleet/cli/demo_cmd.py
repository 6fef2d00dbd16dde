"""`fleet demo`: what `make demo` runs, on the embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fleet.cli.common import make_console
from fleet.cli.config_options import ConfigOptions, with_configs
from fleet.cli.options import store

if TYPE_CHECKING:
    from fleet.demo import DemoConfig

# The demo's own settings, each option from its field.
DEMO = ConfigOptions(
    "fleet.demo:DemoConfig",
    "trainings",
    "retrain_after",
    "episodes_per_model",
    "train_args",
    "depth",
    "max_minutes",
    "data_dir",
    "viewer",
)


@with_configs(config=DEMO)
def demo(
    *,
    robots: Annotated[int, typer.Option(help="Simulated robots in the training homes.")] = 4,
    homes: Annotated[int, typer.Option(help="Training homes they collect in.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed of the fleet.")] = 0,
    config: DemoConfig,
    live_trials: Annotated[
        int,
        typer.Option(
            help="Grasps per policy and robot in the closing comparison (the pipeline with an untrained "
            "network against the promoted model)."
        ),
    ] = 40,
) -> None:
    """Run the closed loop: collect, retrain, promote, push, and show live success per model."""
    from fleet.cli.common import setup_logging
    from fleet.demo import render, run_demo
    from sim_fleet.config import make_fleet

    setup_logging(False)
    # Under a log file or CI, rich would cut every table at 80 columns: give it room instead.
    console = make_console()
    fleet = make_fleet(robots, homes, seed, clock_speed=config.clock_speed)
    snap = run_demo(config, {r.id: fleet.to_options(r.id) for r in fleet.robots}, console)
    console.print(render(snap, [r.id for r in fleet.robots], 0))
    console.print(_learning_table(config, fleet, trials=live_trials, seed=seed))
    console.print(
        f"logs and data in {config.data_dir}; `fleet status --data-dir {config.data_dir}` and "
        f"`fleet models list --data-dir {config.data_dir}` show more"
    )


def _learning_table(config: DemoConfig, fleet, *, trials: int, seed: int) -> Table:  # noqa: ANN001, F821 (FleetConfig; rich Table)
    """What the learning adds, apart from what the pipeline adds: on the same fresh scenes of the
    held-out home, the random policy, the inference pipeline with an untrained network, the depth
    heuristic, the simulator's oracle (the ceiling), and the promoted model (as is, and with its NMN's
    execution correction), for an accurate and a biased robot. The untrained network has the
    promoted model's inputs (RGB, or RGB and depth)."""
    from rich.table import Table

    from fleet.coordinator.model_registry import ModelRegistry
    from fleet.experiments.live import (
        ORACLE_K,
        depth_chooser,
        live_success,
        model_chooser,
        oracle_chooser,
        random_chooser,
        untrained_policy,
    )
    from fleet.experiments.stats import fmt
    from learner.inference import GraspPlanner, correctable_robots
    from learner.weights import load
    from sim_fleet.homes import make_home

    with store(config.data_dir, None) as sessions:
        current = ModelRegistry(sessions).current()
    model, manifest = load(Path(current.path)) if current is not None else (None, {})
    depth = model.config.depth if model is not None else config.depth
    table = Table(
        title="What the learning adds: live success on fresh scenes of home-eval (novel objects, never "
        f"trained on), {trials} grasps per cell"
    )
    table.add_column("policy")
    picked = [r for r in fleet.robots if r.bias.accurate][:1] + [
        r for r in fleet.robots if not r.bias.accurate
    ][:1]
    for r in picked:
        table.add_column(f"{r.id} ({'accurate' if r.bias.accurate else 'biased'})")
    policies = {
        "random policy": lambda: random_chooser(seed),
        "untrained network, same pipeline": lambda: model_chooser(
            untrained_policy(
                seed,
                [r.id for r in fleet.robots],
                **(model.config.patch_inputs() if model is not None else {"depth": depth}),
            )
        ),
        "depth heuristic (centroid and axis)": lambda: depth_chooser(seed),
        f"simulator oracle (best of {ORACLE_K} tried in saved states): the ceiling": lambda: oracle_chooser(
            seed
        ),
    }
    if current is not None:
        supported = correctable_robots(manifest.get("metrics", {}))
        policies[f"promoted model {current.version}"] = lambda: model_chooser(GraspPlanner(model, seed=seed))
        policies[f"promoted model {current.version}, NMN-corrected where supported"] = lambda: model_chooser(
            GraspPlanner(model, seed=seed, correct_robots=supported), correct=True
        )
    home = make_home("home-eval", fleet.seed, novel_objects=True)
    for name, make in policies.items():
        table.add_row(name, *(fmt(*live_success(make(), r.id, [home], r.bias, trials, seed)) for r in picked))
    return table
