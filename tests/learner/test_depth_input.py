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
from learner.patches import DEPTH_ZERO, depth_code, grasp_patch, height_above_floor
from learner.train import TrainConfig, train

SIZE = 64
FLOOR_M = 0.80


def test_the_depth_code_is_millimetres_above_the_floor_however_the_camera_is_tilted() -> None:
    # A floor seen by a tilted camera: 0.70 m away at the bottom row, 0.95 m at the top (its
    # inverse depth affine in v, as a pinhole camera sees a plane), a sensor's noise and missing
    # pixels (read as far), and a block 3 cm high on it under the grasp point.
    rng = np.random.default_rng(0)
    rows = np.arange(SIZE, dtype=np.float64)[:, None]
    floor = 1.0 / (1 / 0.95 + (1 / 0.70 - 1 / 0.95) * rows / (SIZE - 1)) * np.ones((1, SIZE))
    depth = floor.copy()
    depth[24:40, 24:40] -= 0.030
    noisy = (depth + rng.normal(0, 0.004, depth.shape)).astype(np.float32)
    noisy[rng.random(depth.shape) < 0.08] = depth.max()
    heights = height_above_floor(noisy)
    assert abs(float(np.median(heights[depth == floor]))) < 0.001
    assert abs(float(np.median(heights[24:40, 24:40])) - 0.030) < 0.002
    patch = grasp_patch(np.zeros((SIZE, SIZE, 3), np.uint8), height_above_floor(depth), 32, 32, 0.0, 32)
    assert patch.shape == (32, 32, 4)
    assert abs(int(patch[16, 16, 3]) - (DEPTH_ZERO + 30)) <= 1  # the block's top
    assert abs(int(patch[0, 0, 3]) - DEPTH_ZERO) <= 1 and abs(int(patch[31, 0, 3]) - DEPTH_ZERO) <= 1
    # Relative to its own centre, as the code was, the floor read 14 mm apart across this patch:
    # a patch showed which way the image's top lay, however it was turned.
    assert float(floor[8, 0] - floor[40, 0]) > 0.012
    assert depth_code(np.array([[-1.0, 0.0, 1.0]]))[0].tolist() == [0, DEPTH_ZERO, 255]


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
    for depth in (False, True):
        model = train(train_set, blobs, ModelConfig(robot_ids=["r0"], depth=depth), config)[0]
        aucs[depth] = evaluate(model, test_set, blobs, patch_only=True).scores.auc
    assert aucs[False].value < 0.62, aucs  # RGB shows nothing of the bar
    assert aucs[True].lo > 0.8, aucs

    # The planner, given the depth image, closes across a bar it never saw.
    planner = GraspPlanner(model)
    rgb, depth_m = _bar_scene(np.random.default_rng(5), 30.0)
    grasp = planner.choose(rgb, [(20, 20, 44, 44)], depth=depth_m)
    assert abs((grasp.theta_deg - 120.0 + 90.0) % 180.0 - 90.0) < 30, grasp
    with pytest.raises(LearnerError, match="depth"):
        planner.choose(rgb, [(20, 20, 44, 44)])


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
