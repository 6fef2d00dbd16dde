"""A simulated low-cost robot: implements `agent.robot.Robot` on a pybullet World.

The robot aims a commanded pixel at the point its depth camera reads there (as the paper's robots
compute the grasp from their point cloud), through its *believed* calibration (the camera model),
and its arm really goes somewhere else: `RobotBias`. The ground truth of where it went (and which
of the 9 candidate patches that is) comes back in the GraspResult, which the agent keeps apart
from the training inputs.

Why depth and not the floor under the pixel: in a tilted camera the ray through a pixel on top of
an object meets the floor behind the object, so a robot aiming at the floor would miss in every
home by its own parallax (about 4 px at a 15 degree tilt), a shift no robot's calibration has,
which the noise model then learned as each robot's bias (docs/learning.md, section 17).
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
# Half the side of the depth window a grasp's aim is the median of (pixels): 5 x 5.
AIM_WINDOW_PX = 2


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

    def _aim(self, u: float, v: float) -> np.ndarray:
        """The world point (x, y, z) the robot believes pixel (u, v) shows: the median depth of
        the pixels around it (the sensor's missing pixels and noise outvoted), along its ray."""
        assert self.last_observation is not None, "observe() before grasping"
        depth = self.last_observation.depth
        i, j = int(np.clip(v, 0, depth.shape[0] - 1)), int(np.clip(u, 0, depth.shape[1] - 1))
        r = AIM_WINDOW_PX
        window = depth[max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1]
        return self.world.camera.pixel_to_point(u, v, float(np.median(window)))

    def _execute(
        self, u: float, v: float, theta_deg: float, *, settle: bool
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The believed and the really executed point of a commanded grasp (x, y, z; the arm keeps
        the believed height, the bias moves it on the ground), and its outcome; `settle` as in
        `World.grasp_at`."""
        camera = self.world.camera
        believed = self._aim(u, v)
        centre = camera.pixel_to_floor(camera.width / 2, camera.height / 2)
        hours = (self.clock.now() - self._started_at) / 3600.0
        executed_xy = self.bias.execute(
            believed[:2], centre, self.world.base_pose[2], self.rng, hours=hours, grasps=self.grasps_made
        )
        executed = np.array([executed_xy[0], executed_xy[1], believed[2]])
        yaw = camera.image_angle_to_yaw(u, v, theta_deg)
        success = self.world.grasp_at(float(executed[0]), float(executed[1]), yaw, settle=settle)
        return believed, executed, success

    def grasp(self, u: float, v: float, theta_deg: float) -> GraspResult:
        # The last grasp of a scene is followed by a new one, not by a picture of this one.
        pictured_again = self._grasps_in_scene + 1 < self.config.scene_every
        believed, executed, success = self._execute(u, v, theta_deg, settle=pictured_again)
        # Where the executed point shows in the image: for an accurate robot, the commanded pixel.
        executed_uv = self.world.camera.floor_to_pixel(executed[:2], float(executed[2]))
        self._grasps_in_scene += 1
        self.grasps_made += 1
        self.clock.advance(GRASP_SECONDS)
        self.battery_state.update(self.clock.now())
        self.battery_state.grasped()
        return GraspResult(
            success=success,
            world_xyz=tuple(map(float, believed)),
            executed_uv=executed_uv,
            patch_index=patch_index((u, v), executed_uv, self.config.patch_spacing_px),
            executed_world_xyz=tuple(map(float, executed)),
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
            success = self._execute(u, v, theta_deg, settle=False)[2]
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
