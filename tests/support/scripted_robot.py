"""A scripted robot for tests of the backbone: random images, no physics.

It lives under tests/ because the product's robots are real drivers or the simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from agent.robot import BatteryLevels, GraspResult, Observation, Robot


class ScriptedRobot(Robot):
    def __init__(
        self,
        robot_id: str,
        home_id: str = "home-a",
        size: int = 64,
        seed: int = 0,
        drain_per_grasp: float = 0.0,
        success_rate: float | Callable[[], float] = 0.3,
    ) -> None:
        self.robot_id = robot_id
        # A grasp's chance of success; a callable is asked at each grasp (a test makes it depend on
        # the model its agent runs).
        self.success_rate = success_rate
        self.home_id = home_id
        self.size = size
        self.rng = np.random.default_rng(seed)
        self.drain = drain_per_grasp
        self.level = 1.0
        self._docked = False
        self.grasps = 0

    def observe(self) -> Observation:
        rgb = self.rng.integers(0, 256, (self.size, self.size, 3), dtype=np.uint8)
        return Observation(rgb=rgb, depth=np.full((self.size, self.size), 0.8, np.float32))

    def grasp(self, u: float, v: float, theta_deg: float) -> GraspResult:
        self.grasps += 1
        self.level = max(0.0, self.level - self.drain)
        rate = self.success_rate() if callable(self.success_rate) else self.success_rate
        return GraspResult(success=bool(self.rng.random() < rate), world_xyz=(u / 100, v / 100, 0.0))

    def battery(self) -> BatteryLevels:
        return BatteryLevels(self.level, self.level)

    def dock(self) -> None:
        self._docked = True

    def undock(self) -> None:
        self._docked = False

    @property
    def docked(self) -> bool:
        return self._docked


def make_robot(robot_id: str, options: dict[str, Any]) -> ScriptedRobot:
    """The driver entry used by `fleet agent --driver support.scripted_robot:make_robot` (with
    tests/ on the path)."""
    return ScriptedRobot(robot_id, **options)
