"""Live grasp success of a policy on a simulated robot: one fresh scene per trial.

Every learned policy is reported beside what a policy without learning reaches on the same
scenes: the random policy (the data-collection policy), the same inference pipeline with an
untrained network (what the pipeline alone adds: object boxes, the grid, the arg-max), a depth
heuristic, and the simulator's oracle (the best of K random grasps, each tried in a saved physics
state before one is executed): the ceiling.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from agent.policy import RandomGraspPolicy
from agent.robot import Observation
from fleet.experiments.depth_baseline import depth_grasp
from learner.config import ModelConfig
from learner.inference import GraspPlanner
from learner.train import initial_model
from sim_fleet.bias import RobotBias
from sim_fleet.clock import SimClock
from sim_fleet.homes import HomeSpec
from sim_fleet.robot import SimRobot, SimRobotConfig

# (observation, the robot) -> (u, v, theta_deg)
Chooser = Callable[[Observation, SimRobot], tuple[float, float, float]]


def model_chooser(policy: GraspPlanner, correct: bool = False, as_robot: str | None = None) -> Chooser:
    """`as_robot`: the robot whose noise parameters correct the grasps, if not the robot's own (a
    new robot's scenes corrected as an equally biased robot's that was in training)."""

    def choose(obs: Observation, robot: SimRobot) -> tuple[float, float, float]:
        g = policy.choose(
            obs.rgb,
            obs.objects,
            robot_id=as_robot or robot.robot_id,
            correct_for_robot=correct,
            depth=obs.depth,
            now=obs.time,
        )
        return g.u, g.v, g.theta_deg

    return choose


def shifted_chooser(policy: GraspPlanner, shift_px: tuple[float, float]) -> Chooser:
    """The policy's uncorrected grasps commanded against a fixed shift: the correction that knowing
    the robot's true mean shift (simulator ground truth) would make, everywhere alike."""

    def choose(obs: Observation, robot: SimRobot) -> tuple[float, float, float]:
        g = policy.choose(obs.rgb, obs.objects, robot_id=robot.robot_id, depth=obs.depth, now=obs.time)
        return g.u - shift_px[0], g.v - shift_px[1], g.theta_deg

    return choose


def untrained_policy(seed: int, robot_ids: list[str] | None = None, **patch_inputs: Any) -> GraspPlanner:
    """The inference pipeline with a randomly initialised network: the learning ablated (with the
    same inputs as the learned model it stands beside: its `ModelConfig.patch_inputs()`)."""
    config = ModelConfig(robot_ids=list(robot_ids or []), **patch_inputs)
    return GraspPlanner(initial_model(config, seed), seed=seed)


def random_chooser(seed: int) -> Chooser:
    policy = RandomGraspPolicy([seed, 11])

    def choose(obs: Observation, robot: SimRobot) -> tuple[float, float, float]:
        c = policy.choose(obs, robot.robot_id)
        return c.u, c.v, c.theta_deg

    return choose


def depth_chooser(seed: int) -> Chooser:
    rng = np.random.default_rng(seed)

    def choose(obs: Observation, robot: SimRobot) -> tuple[float, float, float]:
        h, w = obs.rgb.shape[:2]
        box = obs.objects[rng.integers(len(obs.objects))] if obs.objects else (0, 0, w, h)
        return depth_grasp(obs.depth, box)

    return choose


# Random grasps the oracle tries per scene before executing the best.
ORACLE_K = 10


def oracle_chooser(seed: int, k: int = ORACLE_K) -> Chooser:
    """The best of `k` random grasps, each tried first in a saved physics state (the ceiling)."""
    policy = RandomGraspPolicy([seed, 13])

    def choose(obs: Observation, robot: SimRobot) -> tuple[float, float, float]:
        tried = []
        for _ in range(k):
            c = policy.choose(obs, robot.robot_id)
            tried.append((c.u, c.v, c.theta_deg))
            if robot.trial(*tried[-1]):
                return tried[-1]
        return tried[0]

    return choose


def live_success(
    choose: Chooser,
    robot_id: str,
    homes: list[HomeSpec],
    bias: RobotBias,
    trials: int,
    seed: int,
    *,
    life: tuple[float, int] = (0.0, 0),
) -> tuple[int, int]:
    """(successes, trials), the trials spread evenly over `homes`, the same scenes for every policy.

    The robot goes on from `life`, (its fleet clock, grasps made): a bias that drifts with grasps
    or steps after a bump is as far gone as that many grasps made it (the trials themselves move
    it on no further), and the clock dates its error for a model with a drift term. A drift per
    operating hour starts again from none: the trials' robot has just been switched on."""
    successes = n = 0
    per_home = [trials // len(homes) + (1 if i < trials % len(homes) else 0) for i in range(len(homes))]
    for home, k in zip(homes, per_home, strict=True):
        robot = SimRobot(
            robot_id,
            home,
            bias,
            clock=SimClock(start=life[0]),
            config=SimRobotConfig(seed=seed, scene_every=1),
        )
        try:
            for _ in range(k):
                robot.grasps_made = life[1]
                obs = robot.observe()
                u, v, theta = choose(obs, robot)
                successes += robot.grasp(u, v, theta).success
                n += 1
        finally:
            robot.close()
    return successes, n
