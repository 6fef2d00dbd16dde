"""The `sim` robot driver: `fleet agent --robot-id r1 --driver sim --driver-options '{...}'`.

Options (all optional): home {id, kind, novel_objects}, bias {offset_m, scale, rotation_deg,
jitter_m, drift_m_per_hour, drift_m_per_100_grasps, step_after_grasps, step_offset_m}, battery {base_hours,
computer_hours, base_per_grasp, charge_hours}, seed, clock_speed, clock_start, image_size,
patch_spacing_px; or fleet_file (and any of the others, which override the file's entry), to take
the robot's entry from a fleet TOML file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim_fleet.battery import BatterySpec
from sim_fleet.bias import RobotBias
from sim_fleet.clock import SimClock
from sim_fleet.config import load_fleet
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig

# What `--driver-options` may hold for this driver (`fleet agent --help` lists the same; a test ties them).
OPTIONS = frozenset(
    {
        "home",
        "bias",
        "battery",
        "seed",
        "clock_speed",
        "clock_start",
        "image_size",
        "patch_spacing_px",
        "fleet_file",
    }
)


def make_robot(robot_id: str, options: dict[str, Any]) -> SimRobot:
    unknown = sorted(set(options) - OPTIONS)
    if unknown:
        raise ValueError(
            f"robot {robot_id}: unknown sim driver option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(map(repr, unknown))} (known: {', '.join(sorted(OPTIONS))})"
        )
    if "fleet_file" in options:
        options = load_fleet(Path(options["fleet_file"])).to_options(robot_id) | {
            k: v for k, v in options.items() if k != "fleet_file"
        }
    home = options.get("home", {})
    seed = int(options.get("seed", 0))
    spec = make_home(
        home.get("id", "home-1"),
        seed,
        kind=home.get("kind", "home"),
        novel_objects=home.get("novel_objects", False),
    )
    bias = options.get("bias", {})
    return SimRobot(
        robot_id,
        spec,
        RobotBias.from_table(bias, f"robot {robot_id}: bias"),
        battery=BatterySpec(**options.get("battery", {})),
        clock=SimClock(
            speed=float(options.get("clock_speed", 60.0)), start=float(options.get("clock_start", 0.0))
        ),
        config=SimRobotConfig(
            image_size=int(options.get("image_size", 128)),
            patch_spacing_px=float(options.get("patch_spacing_px", 8.0)),
            seed=seed,
        ),
    )
