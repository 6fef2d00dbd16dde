"""`fleet agent --robot-id ID`: one robot's agent process."""

from __future__ import annotations

import dataclasses
import json
from typing import TYPE_CHECKING, Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.config_options import ConfigOptions, Flag, with_configs
from fleet.cli.options import Connect, FleetId
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT

if TYPE_CHECKING:  # torch loads only when the agent starts
    from agent.agent import AgentConfig

# The agent's settings, each option from its field (the fleet id and the routers: options.py's).
AGENT = ConfigOptions(
    "agent.agent:AgentConfig",
    "robot_id",
    Flag("outbox_path", "--outbox"),
    "collect",
    "max_episodes",
    "exit_when_done",
    Flag("grasp_interval_s", "--grasp-interval"),
    "epsilon",
    "policy_seed",
    Flag("correct_execution", "--correct"),
    "credentials",
    "metrics_listen",
)


@with_configs(config=AGENT)
def agent(
    *,
    config: AgentConfig,
    connect: Connect = None,
    driver: Annotated[
        str,
        typer.Option(help="Robot driver: a registered name (fleet.robots entry point) or module:callable."),
    ] = "sim",
    driver_options: Annotated[
        str,
        typer.Option(
            help="JSON object of options for the driver. For `--driver sim`: home {id, kind, novel_objects}, "
            "bias {offset_m, scale, rotation_deg, jitter_m, drift_m_per_hour, "
            "drift_m_per_100_grasps, step_after_grasps, step_offset_m}, "
            "battery {base_hours, computer_hours, base_per_grasp, charge_hours}, seed, "
            "clock_speed (fleet-clock seconds per wall second), clock_start, image_size, "
            "patch_spacing_px; or fleet_file, a fleet TOML file to take the robot's entry from."
        ),
    ] = "{}",
    fleet_id: FleetId = DEFAULT_FLEET_ID,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Drive one robot: collect grasps in sessions, keep them in a durable outbox, deliver them."""
    from agent.agent import Agent
    from agent.drivers import load_driver

    setup_logging(verbose)
    stop = stop_on_signals()
    # The shared flags (fleet/cli/options.py) fill in the fields they name.
    config = dataclasses.replace(config, fleet_id=fleet_id, connect=connect or [DEFAULT_ENDPOINT])
    robot = load_driver(driver)(config.robot_id, json.loads(driver_options))
    try:
        Agent(config, robot).run(stop)
    finally:
        robot.close()
