"""A model that judges grasps by depth: the depth code, the fourth channel from blob to planner,
and a world whose outcomes only the depth image shows."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from learner.augment import jitter_colour
from learner.config import ModelConfig
from learner.data import EpisodeRecord
from learner.errors import DatasetError, LearnerError
from learner.evaluate import evaluate
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from learner.patches import FLOOR_ZERO, POINT_ZERO, depth_code, grasp_patch, height_above_floor
from learner.train import TrainConfig, train
from sim_fleet.depth_noise import noisy_depth

SIZE = 64
FLOOR_M = 0.80


def test_the_point_code_is_millimetres_nearer_than_the_grasp_point() -> None:
    depth = np.full((SIZE, SIZE), FLOOR_M, np.float32)
    depth[24:40, 24:40] = FLOOR_M - 0.030  # a block 3 cm high under the grasp point
    patch = grasp_patch(np.zeros((SIZE, SIZE, 3), np.uint8), depth, 32, 32, 0.0, 32, "point")
    assert patch.shape == (32, 32, 4)
    assert patch[16, 16, 3] == POINT_ZERO  # the block's top, where the grasp is
    assert patch[0, 0, 3] == POINT_ZERO - 30  # the floor, 30 mm farther
    # Beside the block the reference is the floor: the block reads 30 mm nearer.
    beside = depth_code(np.full((9, 9), FLOOR_M, np.float32) - np.pad(np.full((3, 3), 0.03), 3), "point")
    assert beside[0, 0] == POINT_ZERO and beside[4, 4] == POINT_ZERO + 30


def _tilted_floor(camera_height: float = 0.9) -> np.ndarray:
    """Depth (metres along the axis) of a floor seen by a camera `camera_height` up, tilted so the
    floor recedes from 0.70 m at the bottom row to 0.95 m at the top: its inverse depth is affine in
    v, as a pinhole camera sees a plane."""
    rows = np.arange(SIZE, dtype=np.float64)[:, None]
    return 1.0 / (1 / 0.95 + (1 / 0.70 - 1 / 0.95) * rows / (SIZE - 1)) * np.ones((1, SIZE))


def _with_block(floor: np.ndarray, rows: slice, cols: slice, height: float, camera_height: float = 0.9):
    """A block `height` m high: its top on each pixel's ray lies at z_floor (1 - h / H)."""
    depth = floor.copy()
    depth[rows, cols] *= 1 - height / camera_height
    return depth


def test_the_floor_code_is_the_height_above_the_floor_wherever_it_is_in_the_image() -> None:
    floor = _tilted_floor()
    # Two blocks 45 mm high, one near the image's top and one near its bottom.
    depth = _with_block(
        _with_block(floor, slice(4, 14), slice(4, 14), 0.045), slice(50, 60), slice(50, 60), 0.045
    )
    depth = depth.astype(np.float32)
    noisy = noisy_depth(depth, np.random.default_rng(0))  # the simulated sensor
    codes = depth_code(height_above_floor(noisy), "floor")
    thousandths = round(1000 * 0.045 / 0.9)  # 50
    for block in ((slice(4, 14), slice(4, 14)), (slice(50, 60), slice(50, 60))):
        read = codes[block][codes[block] > 0]  # the sensor's missing pixels read 0
        assert abs(np.median(read) - (FLOOR_ZERO + thousandths)) <= 1
    # The floor reads the same near the top as near the bottom: no trace of the tilt.
    top, bottom = codes[16:24, 20:44], codes[40:48, 20:44]
    assert (
        abs(np.median(top[top > 0]) - FLOOR_ZERO) <= 1
        and abs(np.median(bottom[bottom > 0]) - FLOOR_ZERO) <= 1
    )
    # Relative to a patch's centre, as the code first was, this floor reads 7 mm apart between
    # those two bands: the code showed which way the image's top lay however a patch was turned.
    assert float(np.median(floor[16:24]) - np.median(floor[40:48])) > 0.006
    # Missing pixels (the simulated sensor reads them as the farthest depth) are no reading below
    # the image's top rows, not depths far below the floor.
    missing = noisy == depth.max()
    assert (codes[16:][missing[16:]] == 0).mean() > 0.9


def test_missing_readings_and_a_crowded_scene_do_not_move_the_floor() -> None:
    floor = _tilted_floor()
    # A quarter of the image under one block 8 cm high; a driver's missing pixels as 0 and NaN.
    depth = _with_block(floor, slice(16, 48), slice(16, 48), 0.08)
    depth[::7, ::5] = 0.0
    depth[3::11, 2::9] = np.nan
    heights = height_above_floor(depth)
    assert np.isnan(heights[::7, ::5]).all() and np.isnan(heights[3::11, 2::9]).all()
    codes = depth_code(heights, "floor")
    assert (codes[::7, ::5] == 0).all()
    outside = np.isfinite(heights) & (np.abs(heights) < 0.01)
    assert outside.mean() > 0.6 and abs(float(np.nanmedian(heights[outside]))) < 1e-4
    assert abs(float(np.nanmedian(heights[16:48, 16:48])) - 0.08 / 0.9) < 1e-3
    assert np.isnan(height_above_floor(np.zeros((SIZE, SIZE)))).all()  # no readings: no floor


def test_colour_jitter_leaves_the_depth_channel_as_it_is() -> None:
    rng = np.random.default_rng(0)
    x = torch.rand(8, 9, 4, 16, 16) - 0.5
    y = jitter_colour(x.clone(), rng)
    assert torch.equal(y[:, :, 3], x[:, :, 3])
    assert not torch.allclose(y[:, :, :3], x[:, :, :3])


def _put(blobs: Path, data: bytes) -> str:
    sha = hashlib.sha256(data).hexdigest()
    path = blobs / sha[:2] / sha
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return sha


def _bar_scene(rng: np.random.Generator, phi: float) -> tuple[np.ndarray, np.ndarray]:
    """RGB noise that shows nothing, and a depth image with a 4 cm high bar along angle phi
    (degrees, from +u towards +v) through the centre, 8 px wide, 40 px long."""
    rgb = rng.integers(60, 120, (SIZE, SIZE, 3), dtype=np.uint8)
    depth = np.full((SIZE, SIZE), FLOOR_M, np.float32)
    c, s = np.cos(np.radians(phi)), np.sin(np.radians(phi))
    corners = np.array([[-20, -4], [20, -4], [20, 4], [-20, 4]], float)
    pts = corners @ np.array([[c, s], [-s, c]]) + SIZE / 2
    cv2.fillConvexPoly(depth, np.round(pts).astype(np.int32), FLOOR_M - 0.04)
    return rgb, depth


def _bar_world(folder: Path, n: int, seed: int) -> list[EpisodeRecord]:
    """Grasps at the bar's centre: a grasp closing across the bar (within 30 degrees of its
    normal) holds it, one along it slips. Only the depth image shows the bar."""
    rng = np.random.default_rng(seed)
    blobs = folder / "blobs"
    records = []
    for i in range(n):
        phi = float(rng.uniform(-90, 90))
        rgb, depth = _bar_scene(rng, phi)
        image = _put(blobs, cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes())
        mm = np.round(depth * 1000).astype(np.uint16)
        depth_sha = _put(blobs, cv2.imencode(".png", mm)[1].tobytes())
        angle_bin = int(rng.integers(18))
        theta = -90.0 + 10.0 * angle_bin
        off = abs((theta - (phi + 90.0) + 90.0) % 180.0 - 90.0)
        u, v = SIZE / 2 + rng.uniform(-2, 2), SIZE / 2 + rng.uniform(-2, 2)
        records.append(
            EpisodeRecord(
                f"d{seed}-{i:05d}",
                "r0",
                "home-d",
                image,
                SIZE,
                SIZE,
                u,
                v,
                angle_bin,
                off < 30,
                depth_sha256=depth_sha,
            )
        )
    return records


@pytest.mark.slow
def test_a_depth_model_learns_what_only_the_depth_image_shows(tmp_path: Path) -> None:
    train_set = _bar_world(tmp_path, 900, seed=0)
    test_set = _bar_world(tmp_path, 300, seed=1)
    blobs = tmp_path / "blobs"
    config = TrainConfig(stage1_epochs=6, stage2_epochs=0, patch_only=True, workers=0, seed=0)
    aucs = {}
    for depth, reference in ((False, "point"), (True, "point"), (True, "floor")):
        model_config = ModelConfig(robot_ids=["r0"], depth=depth, depth_reference=reference)
        model = train(train_set, blobs, model_config, config)[0]
        aucs[(depth, reference)] = evaluate(model, test_set, blobs, patch_only=True).scores.auc
        if not depth:
            continue
        # The planner, given the depth image, closes across a bar it never saw.
        planner = GraspPlanner(model)
        rgb, depth_m = _bar_scene(np.random.default_rng(5), 30.0)
        grasp = planner.choose(rgb, [(20, 20, 44, 44)], depth=depth_m)
        assert abs((grasp.theta_deg - 120.0 + 90.0) % 180.0 - 90.0) < 30, (reference, grasp)
        with pytest.raises(LearnerError, match="depth"):
            planner.choose(rgb, [(20, 20, 44, 44)])
    assert aucs[(False, "point")].value < 0.62, aucs  # RGB shows nothing of the bar
    assert aucs[(True, "point")].lo > 0.8 and aucs[(True, "floor")].lo > 0.8, aucs


def test_a_depth_model_refuses_episodes_without_depth(tmp_path: Path) -> None:
    records = [
        EpisodeRecord("e1", "r0", "h", "0" * 64, SIZE, SIZE, 30.0, 30.0, 3, True),
    ]
    config = TrainConfig(stage1_epochs=1, stage2_epochs=0, patch_only=True, workers=0)
    with pytest.raises(DatasetError, match="no depth image"):
        train(records, tmp_path, ModelConfig(robot_ids=["r0"], depth=True), config)
    assert RobustGrasp(ModelConfig(depth=True)).gpn.backbone.body[0].in_channels == 4


def test_the_resnet_takes_the_depth_channel_with_its_rgb_weights_kept() -> None:
    torch.manual_seed(0)
    rgb = RobustGrasp(ModelConfig(backbone="resnet18", patch_size=64)).gpn.eval()
    torch.manual_seed(0)
    rgbd = RobustGrasp(ModelConfig(backbone="resnet18", patch_size=64, depth=True)).gpn.eval()
    rgbd.load_state_dict(
        {
            k: v if v.shape == rgbd.state_dict()[k].shape else rgbd.state_dict()[k]
            for k, v in rgb.state_dict().items()
        }
    )
    x = torch.rand(2, 4, 64, 64) - 0.5
    with torch.no_grad():
        # The depth channel's weights start at zero: the RGB features are what they were.
        assert torch.allclose(rgbd(x), rgb(x[:, :3]), atol=1e-5)
