"""The live trials' choosers on a real simulated robot: a fixed-shift correction commands the
planner's own grasp against that shift, and nothing else."""

from __future__ import annotations

from fleet.experiments.live import model_chooser, shifted_chooser
from learner.config import ModelConfig
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig


def test_a_fixed_shift_commands_the_planners_grasp_against_it() -> None:
    robot = SimRobot("r0", make_home("home-1"), RobotBias(), config=SimRobotConfig(seed=3, scene_every=1))
    try:
        obs = robot.observe()
        # An untrained network on a coarse grid: which grasp it picks does not matter, only that
        # the fixed shift moves that very grasp.
        planner = GraspPlanner(RobustGrasp(ModelConfig(robot_ids=["r0"])), grid_step=16)
        u, v, theta = model_chooser(planner)(obs, robot)
        su, sv, stheta = shifted_chooser(planner, (5.0, -3.0))(obs, robot)
        assert (su, sv, stheta) == (u - 5.0, v + 3.0, theta)
        assert shifted_chooser(planner, (0.0, 0.0))(obs, robot) == (u, v, theta)
    finally:
        robot.close()
