"""A simulated low-cost robot: implements `agent.robot.Robot` on a pybullet World.

The robot maps a commanded pixel to the floor through its *believed* calibration (the camera
model), and its arm really goes somewhere else: `RobotBias`. The ground truth of where it went
(and which of the 9 candidate patches that is) comes back in the GraspResult, which the agent
keeps apart from the training inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.robot import BatteryLevels, GraspResult, Observation, Robot
from sim_fleet.battery import Battery, BatterySpec
from sim_fleet.bias import RobotBias, patch_index
from sim_fleet.clock import SimClock
from sim_fleet.depth_noise import DROPOUT, SIGMA_M, noisy_depth
from sim_fleet.homes import HomeSpec
from sim_fleet.world import World

# Simulated seconds each action takes (the paper's robot: about a grasp every 30 s).
GRASP_SECONDS = 25.0
OBSERVE_SECONDS = 5.0


@dataclass(frozen=True, kw_only=True)
class SimRobotConfig:
    # Camera image side in pixels.
    image_size: int = 128
    # Spacing of the 9 candidate patches in pixels; the ground-truth patch index uses it.
    patch_spacing_px: float = 8.0
    # A new scene (base moved, objects re-scattered) every this many grasps.
    scene_every: int = 2
    # The depth sensor's noise (sim_fleet/depth_noise.py): per-pixel sigma (metres) and the share
    # of pixels missing; 0 and 0 for the renderer's exact depth.
    depth_noise_m: float = SIGMA_M
    depth_dropout: float = DROPOUT
    seed: int = 0


class SimRobot(Robot):
    def __init__(
        self,
        robot_id: str,
        home: HomeSpec,
        bias: RobotBias,
        *,
        battery: BatterySpec | None = None,
        clock: SimClock | None = None,
        config: SimRobotConfig | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.home_id = home.home_id
        self.bias = bias
        self.config = config or SimRobotConfig()
        self.clock = clock or SimClock()
        self.battery_state = Battery(battery or BatterySpec(), self.clock.now())
        seed = [self.config.seed, sum(map(ord, robot_id))]  # stable across processes, unlike hash()
        self.world = World(
            home, seed=int(np.random.default_rng(seed).integers(2**31)), image_size=self.config.image_size
        )
        self.rng = np.random.default_rng(seed + [1])
        # The depth sensor's own stream: its noise does not change the grasps' jitter.
        self.depth_rng = np.random.default_rng(seed + [2])
        self._grasps_in_scene = self.config.scene_every  # force a new scene first
        # What a drifting bias depends on: operating hours (fleet clock) and grasps made.
        self._started_at = self.clock.now()
        self.grasps_made = 0
        self.last_observation: Observation | None = None

    def observe(self) -> Observation:
        if self._grasps_in_scene >= self.config.scene_every:
            self.world.new_scene()
            self._grasps_in_scene = 0
        rgb, depth, boxes = self.world.render()
        if self.config.depth_noise_m > 0 or self.config.depth_dropout > 0:
            depth = noisy_depth(depth, self.depth_rng, self.config.depth_noise_m, self.config.depth_dropout)
        self.clock.advance(OBSERVE_SECONDS)
        self.last_observation = Observation(
            rgb=rgb, depth=depth, objects=boxes, base_pose=self.world.base_pose, time=self.clock.now()
        )
        return self.last_observation

    def _execute(self, u: float, v: float, theta_deg: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """The believed and the really executed floor point of a commanded grasp, and its outcome."""
        camera = self.world.camera
        assert camera is not None, "observe() before grasping"
        believed = camera.pixel_to_floor(u, v)
        centre = camera.pixel_to_floor(camera.width / 2, camera.height / 2)
        hours = (self.clock.now() - self._started_at) / 3600.0
        executed = self.bias.execute(
            believed, centre, self.world.base_pose[2], self.rng, hours=hours, grasps=self.grasps_made
        )
        yaw = camera.image_angle_to_yaw(u, v, theta_deg)
        return believed, executed, self.world.grasp_at(float(executed[0]), float(executed[1]), yaw)

    def grasp(self, u: float, v: float, theta_deg: float) -> GraspResult:
        believed, executed, success = self._execute(u, v, theta_deg)
        executed_uv = self.world.camera.floor_to_pixel(executed)
        self._grasps_in_scene += 1
        self.grasps_made += 1
        self.clock.advance(GRASP_SECONDS)
        self.battery_state.update(self.clock.now())
        self.battery_state.grasped()
        return GraspResult(
            success=success,
            world_xyz=(float(believed[0]), float(believed[1]), 0.0),
            executed_uv=executed_uv,
            patch_index=patch_index((u, v), executed_uv, self.config.patch_spacing_px),
            executed_world_xyz=(float(executed[0]), float(executed[1]), 0.0),
        )

    def trial(self, u: float, v: float, theta_deg: float) -> bool:
        """Would this grasp succeed here and now? Tried in a saved physics state, then undone.

        What only a simulator can do: the oracle tries many grasps on one scene and executes the
        best, which gives the ceiling a learned policy is measured against. The robot's bias and
        jitter apply as in `grasp` (the very jitter the next real grasp will have); the clock, the
        battery and the scene's grasp count do not count a trial.
        """
        jitter = self.rng.bit_generator.state  # the real grasp after the trials draws the same jitter
        with self.world.saved():
            success = self._execute(u, v, theta_deg)[2]
        self.rng.bit_generator.state = jitter
        return success

    def battery(self) -> BatteryLevels:
        self.battery_state.update(self.clock.now())
        return BatteryLevels(self.battery_state.base, self.battery_state.computer)

    def dock(self) -> None:
        self.battery_state.update(self.clock.now())
        self.battery_state.docked = True

    def undock(self) -> None:
        self.battery_state.update(self.clock.now())
        self.battery_state.docked = False

    @property
    def docked(self) -> bool:
        return self.battery_state.docked

    def now(self) -> float:
        return self.clock.now()

    def close(self) -> None:
        self.world.close()
