"""The interface every robot driver implements, simulated or real.

A driver owns its hardware (or physics client); the agent only calls these methods, from one
thread, between grasps.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Observation:
    """What the robot sees before a grasp."""

    rgb: np.ndarray  # HxWx3 uint8
    depth: np.ndarray | None = None  # HxW float32 metres
    # Candidate object boxes (u0, v0, u1, v1) in pixels from the robot's detector, if it has one.
    objects: list[tuple[float, float, float, float]] = field(default_factory=list)
    base_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y (m), yaw (rad)
    # The robot's fleet clock when it looked (s), where it keeps one: what dates its error for a
    # noise model that follows a drift.
    time: float | None = None


@dataclass(frozen=True)
class GraspResult:
    """The outcome of one grasp; `ground_truth` only where a simulator knows where it really went."""

    success: bool
    world_xyz: tuple[float, float, float] | None = None
    executed_uv: tuple[float, float] | None = None
    patch_index: int | None = None
    executed_world_xyz: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class BatteryLevels:
    base: float  # 0..1: drives the base and the arm
    computer: float  # 0..1: the on-board laptop


class Robot(abc.ABC):
    """A robot the agent can drive: observe, grasp, report its battery, dock and undock."""

    robot_id: str
    home_id: str

    @abc.abstractmethod
    def observe(self) -> Observation:
        """Capture the scene in front of the robot (a new scene may be set up first)."""

    @abc.abstractmethod
    def grasp(self, u: float, v: float, theta_deg: float) -> GraspResult:
        """Execute a planar top-down grasp at pixel (u, v) of the last observation, at angle theta."""

    @abc.abstractmethod
    def battery(self) -> BatteryLevels:
        """Current charge of the base and computer batteries."""

    @abc.abstractmethod
    def dock(self) -> None:
        """Drive to the charger and start charging."""

    @abc.abstractmethod
    def undock(self) -> None:
        """Leave the charger, ready to collect."""

    @property
    def docked(self) -> bool:
        return False

    def now(self) -> float:
        """The fleet clock in seconds; a simulator returns its own (faster than real) clock."""
        return time.time()

    def close(self) -> None:  # noqa: B027 (optional to override: a robot may hold nothing to release)
        """Release the hardware or physics client."""
