"""A robot's grasp goes where its pixel shows, also under a tilted camera.

A tall box stands in a home whose camera is tilted 20 degrees. The ray through the pixel of the
box's top meets the floor about 3 cm behind the box: a robot aiming at the floor under the pixel
would close on nothing, and its ground truth would call the miss "patch 0". Aiming by the depth
camera, an accurate robot grasps the box, and its executed pixel is the commanded one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as p

from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig

BOX = (0.02, 0.02, 0.05)  # half extents: 4 x 4 cm, 10 cm tall
TILT_DEG = 20.0


def _robot_before_a_box(bias: RobotBias) -> tuple[SimRobot, np.ndarray]:
    home = dataclasses.replace(make_home("home-1", 0), camera_tilt_deg=TILT_DEG)
    robot = SimRobot("r1", home, bias, config=SimRobotConfig(seed=0))
    robot.observe()
    world, c = robot.world, dict(physicsClientId=robot.world.client)
    for body in world.in_scene:
        p.resetBasePositionAndOrientation(body, [40.0, 40.0, 0.1], [0, 0, 0, 1], **c)
    centre = np.array(world.camera.pose.target[:2])
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=BOX, **c)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=BOX, rgbaColor=[0.8, 0.3, 0.2, 1], **c)
    body = p.createMultiBody(0.1, col, vis, [centre[0], centre[1], BOX[2] + 0.002], **c)
    p.changeDynamics(body, -1, lateralFriction=1.0, **c)
    world.in_scene = [body]
    world.settle()
    robot.observe()
    return robot, centre


def test_an_accurate_robot_grasps_what_its_pixel_shows_under_a_tilted_camera() -> None:
    robot, centre = _robot_before_a_box(RobotBias(jitter_m=0.0))
    try:
        cam = robot.world.camera
        top = 2 * BOX[2]
        u, v = cam.floor_to_pixel(centre, top)  # the pixel that shows the middle of the box's top
        behind = cam.pixel_to_floor(u, v)
        assert np.linalg.norm(behind - centre) > 0.025  # the floor under that pixel is off the box
        result = robot.grasp(u, v, 0.0)
        executed = np.array(result.executed_world_xyz)
        assert np.linalg.norm(executed[:2] - centre) < 0.005, executed
        assert abs(executed[2] - top) < 0.01, executed
        assert np.linalg.norm(np.subtract(result.executed_uv, (u, v))) < 0.5, result.executed_uv
        assert result.patch_index == 0
        assert result.success
    finally:
        robot.close()


def test_a_biased_robot_misses_by_its_bias_not_by_the_cameras_tilt() -> None:
    """An offset of 1.5 cm along the robot's x: the executed point is 1.5 cm from the box's top
    centre, in the robot's frame, and its pixel is off the commanded one by that much at the box's
    height, whichever way the camera is tilted."""
    offset = (0.015, 0.0)
    robot, centre = _robot_before_a_box(RobotBias(offset_m=offset, jitter_m=0.0))
    try:
        cam = robot.world.camera
        u, v = cam.floor_to_pixel(centre, 2 * BOX[2])
        result = robot.grasp(u, v, 0.0)
        c, s = np.cos(robot.world.base_pose[2]), np.sin(robot.world.base_pose[2])
        expected = centre + np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
        assert np.linalg.norm(np.array(result.executed_world_xyz[:2]) - expected) < 0.005
        shown = cam.floor_to_pixel(expected, 2 * BOX[2])
        assert np.linalg.norm(np.subtract(result.executed_uv, shown)) < 1.0, (result.executed_uv, shown)
    finally:
        robot.close()
