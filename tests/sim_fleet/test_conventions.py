"""One angle convention from the policy to the gripper to the learner, checked in the simulator.

A single object is laid out by hand on the lab floor: an L of two boxes, its long arm 14 cm (far
wider than the 5.6 cm opening), 3 cm thick. The policy's angle bin, the agent's theta, the
episode's bin, the sim gripper's closing direction and the learner's canonical patch must all mean
the same direction: a grasp closing across the arm succeeds, one closing along it fails, and the
canonical patch of the grasp that succeeds shows the arm running across its u axis. Turning the
scene (the object about the grasp point, not the patch) and grasping at the turned angle gives the
same canonical patch: what the half-turn augmentation and the one-network-for-all-angles design
assume.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as p

from agent.policy import angle_of_bin as agent_angle_of_bin
from learner.angles import N_BINS, angle_of_bin, bin_of_angle
from learner.patches import canonical_patch
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig

ARM = (0.07, 0.015, 0.02)  # half extents: 14 x 3 x 4 cm
FOOT = (0.015, 0.03, 0.02)  # the short leg of the L, at one end of the arm


def _scene(yaw: float) -> tuple[SimRobot, int, np.ndarray]:
    """A lab robot looking at one L-shaped object at the centre of view, turned by `yaw` on the floor."""
    # Straight down, so that an object's sides do not show differently as it turns (perspective).
    home = dataclasses.replace(make_home("lab", 0, kind="lab"), camera_tilt_deg=0.0)
    robot = SimRobot("r1", home, RobotBias(jitter_m=0.0), config=SimRobotConfig(seed=0))
    robot.observe()
    world, c = robot.world, dict(physicsClientId=robot.world.client)
    for body in world.in_scene:
        p.resetBasePositionAndOrientation(body, [40.0, 40.0, 0.1], [0, 0, 0, 1], **c)
    centre = np.array(world.camera.pose.target[:2])
    shapes = dict(
        shapeTypes=[p.GEOM_BOX, p.GEOM_BOX],
        halfExtents=[ARM, FOOT],
        collisionFramePositions=[[0, 0, 0], [ARM[0] - FOOT[0], FOOT[1] + ARM[1], 0]],
    )
    col = p.createCollisionShapeArray(**shapes, **c)
    vis = p.createVisualShapeArray(
        **{k: v for k, v in shapes.items() if k != "collisionFramePositions"},
        visualFramePositions=shapes["collisionFramePositions"],
        rgbaColors=[[0.8, 0.3, 0.2, 1]] * 2,
        **c,
    )
    body = p.createMultiBody(
        0.15, col, vis, [centre[0], centre[1], ARM[2] + 0.002], p.getQuaternionFromEuler([0, 0, yaw]), **c
    )
    p.changeDynamics(body, -1, lateralFriction=1.0, **c)
    world.in_scene = [body]
    world.settle()
    robot.observe()  # the grasp aims by this picture's depth
    return robot, body, centre


def _image_angle(robot: SimRobot, xy: np.ndarray, yaw: float) -> float:
    """The image angle (from +u towards +v) of the floor direction `yaw` at floor point `xy`."""
    cam = robot.world.camera
    a = np.array(cam.floor_to_pixel(xy))
    b = np.array(cam.floor_to_pixel(xy + 0.05 * np.array([math.cos(yaw), math.sin(yaw)])))
    d = b - a
    return math.degrees(math.atan2(d[1], d[0]))


def _object_mask(robot: SimRobot, body: int, u: float, v: float, theta: float) -> np.ndarray:
    """Where the object is in the canonical patch of (u, v, theta), from the renderer's segmentation."""
    _, _, seg = robot.world.camera.render(robot.world.client, robot.world.light)
    mask = ((seg & ((1 << 24) - 1)) == body).astype(np.float32)
    return canonical_patch(mask, u, v, theta, 48) > 0.5


def test_agent_and_learner_share_the_angle_bins() -> None:
    for b in range(N_BINS):
        assert agent_angle_of_bin(b) == angle_of_bin(b) and bin_of_angle(angle_of_bin(b)) == b


def test_a_grasp_across_the_arm_succeeds_along_it_fails_and_the_patch_shows_which() -> None:
    yaw = math.radians(25.0)
    for closing, expect in (("across", True), ("along", False)):
        robot, body, centre = _scene(yaw)
        try:
            u, v = robot.world.camera.floor_to_pixel(centre)
            along = _image_angle(robot, centre, yaw)
            theta = along + 90.0 if closing == "across" else along
            b = bin_of_angle(((theta + 90.0) % 180.0) - 90.0)  # the policy's bin for it
            mask = _object_mask(robot, body, u, v, angle_of_bin(b))
            rows, cols = np.nonzero(mask)
            # In the canonical patch the jaws close along u: across the arm, the arm runs along v.
            extent_u, extent_v = np.ptp(cols), np.ptp(rows)
            assert (extent_v > 1.5 * extent_u) if closing == "across" else (extent_u > 1.5 * extent_v), (
                closing,
                extent_u,
                extent_v,
            )
            assert robot.grasp(u, v, agent_angle_of_bin(b)).success is expect, closing
        finally:
            robot.close()


def test_turning_the_scene_turns_the_grasp_and_leaves_its_canonical_patch() -> None:
    """The object turned by 40 and by 180 degrees about the grasp point, the grasp turned with it:
    the canonical patch matches the original one, and so does the outcome. The grasp at theta +
    180 on the unturned scene is the same grasp: its patch is the original one turned by 180
    degrees (the half-turn augmentation), and it succeeds too."""
    masks, outcomes = [], []
    for turn, extra in ((0.0, 0.0), (math.radians(40.0), 0.0), (math.pi, 0.0), (0.0, 180.0)):
        robot, body, centre = _scene(math.radians(25.0) + turn)
        try:
            u, v = robot.world.camera.floor_to_pixel(centre)
            theta = _image_angle(robot, centre, math.radians(25.0 + 90.0) + turn) + extra
            masks.append(_object_mask(robot, body, u, v, theta))
            outcomes.append(robot.grasp(u, v, theta).success)
        finally:
            robot.close()

    def iou(a: np.ndarray, b: np.ndarray) -> float:
        return (a & b).sum() / (a | b).sum()

    # A half turn resamples nothing: any half-pixel disagreement between where the camera model and
    # the renderer put a point shows at double size (it did: 0.73 before sim_fleet/camera.py's RENDER_OFFSET).
    assert iou(masks[0], masks[2]) > 0.95 and iou(masks[0], masks[1]) > 0.75, (
        iou(masks[0], masks[2]),
        iou(masks[0], masks[1]),
    )
    assert (
        iou(masks[0][::-1, ::-1], masks[3]) > 0.9 and iou(masks[0], masks[3]) < 0.6
    )  # an L is not symmetric
    assert outcomes == [True, True, True, True]
