"""`fleet agent --robot-id ID`: one robot's agent process."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.options import Connect, FleetId
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT


def agent(
    robot_id: Annotated[str, typer.Option(help="This robot's id.")],
    connect: Connect = None,
    driver: Annotated[
        str,
        typer.Option(help="Robot driver: a registered name (fleet.robots entry point) or module:callable."),
    ] = "sim",
    driver_options: Annotated[
        str,
        typer.Option(
            help="JSON object of options for the driver. For `--driver sim`: home {id, kind, novel_objects}, "
            "bias {offset_m, scale, rotation_deg, jitter_m, drift_m_per_hour, step_after_grasps, "
            "step_offset_m}, battery {base_hours, computer_hours, base_per_grasp, charge_hours}, seed, "
            "clock_speed (fleet-clock seconds per wall second), clock_start, image_size, "
            "patch_spacing_px; or fleet_file, a fleet TOML file to take the robot's entry from."
        ),
    ] = "{}",
    outbox: Annotated[
        Path | None, typer.Option(help="Outbox file (default agent-data/<robot-id>/outbox.db).")
    ] = None,
    fleet_id: FleetId = DEFAULT_FLEET_ID,
    collect: Annotated[
        bool, typer.Option(help="Collect at once, without waiting for a session from the coordinator.")
    ] = False,
    max_episodes: Annotated[
        int | None,
        typer.Option(
            help="Stop collecting after this many grasps, also within sessions the coordinator starts."
        ),
    ] = None,
    exit_when_done: Annotated[
        bool, typer.Option(help="Exit once --max-episodes are collected and acknowledged.")
    ] = False,
    grasp_interval: Annotated[float, typer.Option(help="Seconds to wait between grasps.")] = 0.0,
    epsilon: Annotated[
        float, typer.Option(help="Share of grasps a learned policy explores among its top few.")
    ] = 0.2,
    policy_seed: Annotated[
        int | None, typer.Option(help="Seed of the random collection policy (reproducible datasets).")
    ] = None,
    correct: Annotated[
        bool, typer.Option(help="Move commanded grasps against this robot's error as the model predicts it.")
    ] = True,
    credentials: Annotated[
        Path | None,
        typer.Option(
            help=(
                "This robot's credentials bundle (`fleet credentials robot ID`): "
                "mutual TLS, and only signed models are loaded."
            )
        ),
    ] = None,
    metrics_listen: Annotated[
        str | None,
        typer.Option(help="HOST:PORT to serve this agent's metrics on, for Prometheus (default: none)."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Drive one robot: collect grasps in sessions, keep them in a durable outbox, deliver them."""
    from agent.agent import Agent, AgentConfig
    from agent.drivers import load_driver

    setup_logging(verbose)
    stop = stop_on_signals()
    config = AgentConfig(
        robot_id=robot_id,
        fleet_id=fleet_id,
        connect=connect or [DEFAULT_ENDPOINT],
        outbox_path=outbox,
        collect=collect,
        max_episodes=max_episodes,
        exit_when_done=exit_when_done,
        grasp_interval_s=grasp_interval,
        epsilon=epsilon,
        policy_seed=policy_seed,
        correct_execution=correct,
        credentials=credentials,
        metrics_listen=metrics_listen,
    )
    robot = load_driver(driver)(robot_id, json.loads(driver_options))
    try:
        Agent(config, robot).run(stop)
    finally:
        robot.close()
