"""Live grasp success of a policy on a simulated robot: one fresh scene per trial."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agent.robot import Observation
from fleet.experiments.depth_baseline import depth_grasp, noisy_depth
from learner.inference import GraspPolicy
from sim_fleet.bias import RobotBias
from sim_fleet.homes import HomeSpec
from sim_fleet.robot import SimRobot, SimRobotConfig

# (observation, robot id) -> (u, v, theta_deg)
Chooser = Callable[[Observation, str], tuple[float, float, float]]


def model_chooser(policy: GraspPolicy, correct: bool = False) -> Chooser:
    def choose(obs: Observation, robot_id: str) -> tuple[float, float, float]:
        g = policy.choose(obs.rgb, obs.objects, robot_id=robot_id, correct_for_robot=correct)
        return g.u, g.v, g.theta_deg

    return choose


def depth_chooser(seed: int) -> Chooser:
    rng = np.random.default_rng(seed)

    def choose(obs: Observation, robot_id: str) -> tuple[float, float, float]:
        h, w = obs.rgb.shape[:2]
        box = obs.objects[rng.integers(len(obs.objects))] if obs.objects else (0, 0, w, h)
        return depth_grasp(noisy_depth(obs.depth, rng), box)

    return choose


def live_success(choose: Chooser, robot_id: str, homes: list[HomeSpec], bias: RobotBias, trials: int, seed: int) -> tuple[int, int]:
    """(successes, trials), the trials spread evenly over `homes`, the same scenes for every policy."""
    successes = n = 0
    per_home = [trials // len(homes) + (1 if i < trials % len(homes) else 0) for i in range(len(homes))]
    for home, k in zip(homes, per_home):
        robot = SimRobot(robot_id, home, bias, config=SimRobotConfig(seed=seed, scene_every=1))
        try:
            for _ in range(k):
                obs = robot.observe()
                u, v, theta = choose(obs, robot_id)
                successes += robot.grasp(u, v, theta).success
                n += 1
        finally:
            robot.close()
    return successes, n
