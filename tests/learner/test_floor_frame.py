"""The floor frame: where the floor below a point lies in the image, from one depth image, and
the parallax channel and floor patches made of it.

A robot aims at the surface its depth camera reads and closes its jaws on that point's place on
the floor, so what a grasp meets depends on where in the image that floor lies: towards the
camera's nadir, the farther the taller the point. These tests take a real simulated home, its
camera tilted as the homes' cameras are, and compare what `floor_view` finds from the noisy depth
image alone with what the simulator's camera says.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from learner.config import ModelConfig
from learner.errors import LearnerError
from learner.floor_frame import floor_view, floor_warp
from learner.grasp_image import GraspImage
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from learner.patches import VIEW_ZERO, grasp_patch, parallax_code
from learner.weights import load, save
from sim_fleet.bias import RobotBias
from sim_fleet.camera import FOV_DEG
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig

BOX = (0.02, 0.02, 0.05)  # half extents: 4 x 4 cm, 10 cm tall


def _observed_box(tilt_deg: float) -> tuple[SimRobot, np.ndarray, np.ndarray]:
    """A robot in home-1 with its camera tilted `tilt_deg`, one box off the image centre, and the
    depth image it observes (with the sensor's noise), quantised to millimetres as episodes are."""
    home = dataclasses.replace(make_home("home-1", 0), camera_tilt_deg=tilt_deg)
    robot = SimRobot("r1", home, RobotBias(jitter_m=0.0), config=SimRobotConfig(seed=0))
    robot.observe()
    world, c = robot.world, dict(physicsClientId=robot.world.client)
    for body in world.in_scene:
        p.resetBasePositionAndOrientation(body, [40.0, 40.0, 0.1], [0, 0, 0, 1], **c)
    cam = world.camera
    place = cam.pixel_to_floor(40.0, 30.0)  # up and left of the centre: away from a nadir below it
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=BOX, **c)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=BOX, rgbaColor=[0.8, 0.3, 0.2, 1], **c)
    body = p.createMultiBody(0.1, col, vis, [place[0], place[1], BOX[2] + 0.002], **c)
    world.in_scene = [body]
    world.settle()
    depth = robot.observe().depth
    return robot, np.array(place), np.round(depth * 1000.0) / 1000.0


@pytest.mark.parametrize("tilt_deg", [3.0, 22.0])
def test_the_floor_view_finds_the_nadir_and_the_floor_below_a_point(tilt_deg: float) -> None:
    robot, place, depth = _observed_box(tilt_deg)
    try:
        cam = robot.world.camera
        view = floor_view(depth, FOV_DEG)
        assert view is not None
        # The nadir: the floor point straight below the camera's eye, as the camera projects it.
        true_nadir = np.array(cam.floor_to_pixel(np.array(cam.pose.eye[:2])))
        off_centre = np.linalg.norm(true_nadir - (cam.width / 2, cam.height / 2))
        if tilt_deg > 15:
            assert true_nadir[1] > cam.height  # below the image: every object hides floor above it
        assert np.linalg.norm(np.array(view.nadir()) - true_nadir) < 1.5 + 0.03 * off_centre
        # The floor below the box's top: where its pixel's floor shows, to first order in height.
        top = 2 * BOX[2]
        u, v = cam.floor_to_pixel(place, top)
        base = np.array(cam.floor_to_pixel(place, 0.0))
        share = top / cam.pose.eye[2]
        moved = base - (u, v)
        predicted = share * view.parallax(u, v)
        assert np.linalg.norm(moved) > 2.0  # a shift the GPN's patch would show
        assert np.linalg.norm(predicted - moved) < 0.3 + 0.15 * np.linalg.norm(moved), (predicted, moved)
    finally:
        robot.close()


def test_a_patch_and_its_half_turn_carry_opposite_parallax_codes() -> None:
    towards = np.array([30.0, 90.0])
    for theta in (0.0, 37.0, 120.0):
        code = parallax_code(theta, 32, towards)
        assert np.abs(code.astype(int) - np.flip(parallax_code(theta + 180.0, 32, towards))).max() <= 1
        assert code.min() < VIEW_ZERO - 10 and code.max() > VIEW_ZERO + 10
    # Turned so that the nadir lies along the patch's +u: the code grows along +u, not along v.
    along = parallax_code(float(np.degrees(np.arctan2(towards[1], towards[0]))), 32, towards)
    assert along[16, 31] > along[16, 0] + 20 and abs(int(along[31, 16]) - int(along[0, 16])) <= 1
    # No parallax (a camera straight above the point) and no floor found: the same flat code.
    assert np.array_equal(parallax_code(10.0, 32, np.zeros(2)), parallax_code(10.0, 32, None))
    assert (parallax_code(10.0, 32, None) == VIEW_ZERO).all()


def test_the_parallax_channel_is_an_option_of_its_own_format_that_needs_depth_and_the_field_of_view(
    tmp_path: Path,
) -> None:
    for option in ("parallax_channel", "floor_patches"):
        with pytest.raises(LearnerError, match="needs depth"):
            ModelConfig(**{option: True}, camera_fov_deg=FOV_DEG)
        with pytest.raises(LearnerError, match="field of view"):
            ModelConfig(**{option: True}, depth=True)
    with pytest.raises(LearnerError, match="from the grasp point"):
        ModelConfig(depth=True, depth_reference="floor", floor_patches=True, camera_fov_deg=FOV_DEG)
    config = ModelConfig(robot_ids=["r1"], depth=True, parallax_channel=True, camera_fov_deg=FOV_DEG)
    assert config.channels == 5
    assert ModelConfig(**config.patch_inputs()).channels == 5
    manifest = json.loads(save(RobustGrasp(config), tmp_path, "p1").read_text())
    assert manifest["format"] == "robust-grasp/8" and manifest["config"]["camera_fov_deg"] == FOV_DEG
    model, _ = load(tmp_path / "p1.json")
    assert model.config.parallax_channel
    # A view-channel model stays in the format before, without the parallax keys.
    view = json.loads(save(RobustGrasp(ModelConfig(view_channel=True)), tmp_path, "v1").read_text())
    assert view["format"] == "robust-grasp/7" and "parallax_channel" not in view["config"]

    robot, _, depth = _observed_box(22.0)
    try:
        rgb = robot.last_observation.rgb
    finally:
        robot.close()
    # What the planner scores is the patch the learner trained on, parallax channel included.
    centres, scores = GraspPlanner(model.eval()).score(rgb, depth=depth)
    assert scores.shape == (len(centres), 18) and np.isfinite(scores).all()
    patch = grasp_patch(
        rgb, depth, 40.0, 30.0, 0.0, 32, "point", parallax=True, floor=floor_view(depth, FOV_DEG)
    )
    assert patch.shape == (32, 32, 5) and patch[..., 4].std() > 1.0


def test_floor_patches_show_what_the_jaws_meet_where_they_close() -> None:
    robot, place, depth = _observed_box(22.0)
    try:
        cam, rgb = robot.world.camera, robot.last_observation.rgb
        view = floor_view(depth, FOV_DEG)
        warped, warped_depth = floor_warp(rgb, depth, view)
        top_uv = cam.floor_to_pixel(place, 2 * BOX[2])  # the pixel that shows the box's top
        foot_uv = cam.floor_to_pixel(place, 0.0)  # the box's place on the floor, 14 px nearer the nadir
        red = np.array([204, 76, 51])

        def colour(image: np.ndarray, uv: tuple[float, float]) -> np.ndarray:
            return image[int(uv[1]), int(uv[0])].astype(int)

        assert np.abs(colour(rgb, top_uv) - red).max() < 60  # the box's top, as the camera sees it
        # Drawn at its place on the floor; where its top showed, the floor it hides: black, at the
        # floor's depth.
        assert np.abs(colour(warped, foot_uv) - red).max() < 60
        assert (colour(warped, top_uv) == 0).all()
        hidden = warped_depth[int(top_uv[1]), int(top_uv[0])]
        assert abs(hidden - 1.0 / view.floor_inverse(*top_uv)) < 1e-3
        # The floor away from the box stays as it was.
        assert np.array_equal(warped[100:, :], rgb[100:, :])
        # A grasp commanded at the top's pixel closes at the box's place on the floor, and its
        # patch is centred there.
        config = ModelConfig(depth=True, floor_patches=True, camera_fov_deg=FOV_DEG)
        image = GraspImage.of(rgb, depth, config)
        assert np.linalg.norm(np.subtract(image.centre(*top_uv), foot_uv)) < 1.0
        patch = image.patch(*top_uv, 0.0)
        assert np.abs(patch[16, 16, :3].astype(int) - red).max() < 60
        # An execution error is an offset on the floor: applied after the patch is centred there.
        cu, cv = image.centre(*top_uv)
        moved = grasp_patch(image.rgb, image.depth, cu + 4.0, cv, 0.0, 32, "point")
        assert np.array_equal(image.patch(*top_uv, 0.0, (4.0, 0.0)), moved)
        assert np.array_equal(image.candidates(*top_uv, 0.0, (4.0, 0.0))[0], moved)
        # Without floor patches the grasp's patch is centred where it was commanded.
        plain = GraspImage.of(rgb, depth, ModelConfig(depth=True))
        assert plain.centre(*top_uv) == top_uv
    finally:
        robot.close()
