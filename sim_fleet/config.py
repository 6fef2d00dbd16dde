"""A simulated fleet's configuration: homes, robots with their bias and battery.

Read from a TOML file (the same fleet file format the coordinator applies) or made from flags:

    [fleet]
    seed = 0
    clock_speed = 60.0          # simulated seconds per wall second

    [[homes]]
    id = "home-1"
    kind = "home"               # or "lab"
    novel_objects = false       # true: only held-out objects (ids ending in 0)

    [[robots]]
    id = "r1"
    home = "home-1"
    bias = { offset_m = [0.03, -0.01], scale = 0.04, rotation_deg = 3.0, jitter_m = 0.002 }
    battery = { base_hours = 1.5, computer_hours = 3.0 }
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_fleet.battery import BatterySpec
from sim_fleet.bias import RobotBias


@dataclass(frozen=True)
class HomeConfig:
    id: str
    kind: str = "home"
    novel_objects: bool = False


@dataclass(frozen=True)
class RobotConfig:
    id: str
    home: str
    bias: RobotBias = field(default_factory=RobotBias)
    battery: BatterySpec = field(default_factory=BatterySpec)


@dataclass(frozen=True)
class FleetConfig:
    homes: tuple[HomeConfig, ...]
    robots: tuple[RobotConfig, ...]
    seed: int = 0
    # Simulated seconds per wall second: how much faster than the wall clock the fleet clock runs.
    clock_speed: float = 60.0

    def __post_init__(self) -> None:
        ids = {h.id for h in self.homes}
        for robot in self.robots:
            if robot.home not in ids:
                raise ValueError(
                    f"robot {robot.id} is in home {robot.home!r}, which the fleet does not declare"
                )

    def home(self, home_id: str) -> HomeConfig:
        return next(h for h in self.homes if h.id == home_id)

    def robot(self, robot_id: str) -> RobotConfig:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(f"no robot {robot_id!r} in the fleet (have {[r.id for r in self.robots]})")

    def to_options(self, robot_id: str) -> dict[str, Any]:
        """The driver options that make robot `robot_id` of this fleet in an agent process."""
        r = self.robot(robot_id)
        h = self.home(r.home)
        return {
            "home": h.__dict__ | {},
            "bias": r.bias.to_table(),
            "battery": r.battery.__dict__ | {},
            "seed": self.seed,
            "clock_speed": self.clock_speed,
        }


def random_bias(rng: np.random.Generator, strength_m: tuple[float, float] = (0.02, 0.04)) -> RobotBias:
    """A structured bias of a few centimetres in a random direction (comparable to patch spacing)."""
    magnitude = rng.uniform(*strength_m)
    angle = rng.uniform(0, 2 * math.pi)
    return RobotBias(
        offset_m=(round(magnitude * math.cos(angle), 4), round(magnitude * math.sin(angle), 4)),
        scale=round(float(rng.uniform(-0.06, 0.06)), 4),
        rotation_deg=round(float(rng.uniform(-4, 4)), 2),
        jitter_m=0.002,
    )


def make_fleet(
    robots: int, homes: int, seed: int = 0, *, accurate: int = 1, clock_speed: float = 60.0
) -> FleetConfig:
    """N robots in M homes; the first `accurate` robots are well calibrated, the rest biased."""
    rng = np.random.default_rng(seed)
    home_list = tuple(HomeConfig(f"home-{i + 1}") for i in range(homes))
    robot_list = tuple(
        RobotConfig(f"r{i + 1}", home_list[i % homes].id, RobotBias() if i < accurate else random_bias(rng))
        for i in range(robots)
    )
    return FleetConfig(home_list, robot_list, seed=seed, clock_speed=clock_speed)


def load_fleet(path: Path) -> FleetConfig:
    data = tomllib.loads(Path(path).read_text())
    top = data.get("fleet", {})
    homes = tuple(
        HomeConfig(h["id"], h.get("kind", "home"), h.get("novel_objects", False))
        for h in data.get("homes", [])
    )
    robots = tuple(
        RobotConfig(
            r["id"],
            r["home"],
            RobotBias.from_table(r.get("bias", {}), f"{path}: robot {r['id']}: bias"),
            BatterySpec(**r.get("battery", {})),
        )
        for r in data.get("robots", [])
    )
    return FleetConfig(homes, robots, seed=top.get("seed", 0), clock_speed=top.get("clock_speed", 60.0))
