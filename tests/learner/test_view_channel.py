"""The view channel: a turned grasp patch that still says which way the image's v axis runs.

A grasp at theta and at theta + 180 is one grasp, so training shows half its patches turned by
180 degrees and judging averages both turns: a GPN on RGB patches alone cannot then tell an object
below the grasp point in the image from one above it. Under a tilted camera the two differ
(docs/learning.md, section 19); the view channel turns with the patch and keeps the difference.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from learner import augment
from learner.angles import N_BINS, angle_of_bin
from learner.config import ModelConfig
from learner.data import to_batch
from learner.inference import GraspPlanner
from learner.metrics import roc_auc
from learner.networks import GraspPredictionNetwork, RobustGrasp
from learner.patches import VIEW_ZERO, canonical_patch, grasp_patch, view_code
from learner.weights import load, save

SIZE = 32


@pytest.mark.parametrize("theta", [-90.0, -40.0, 0.0, 30.0, 80.0])
def test_the_view_code_is_the_images_own_v_cut_as_the_patch_is(theta: float) -> None:
    # An image whose every pixel holds its own row index, cut like any patch, gives each patch
    # pixel's row in the image; minus the centre's, how far down the image it lies.
    ramp = np.repeat(np.arange(128, dtype=np.float32)[:, None], 128, axis=1)
    u, v = 61.3, 66.8
    down = canonical_patch(ramp, u, v, theta, SIZE) - (v - 0.5)
    coded = (view_code(theta, SIZE).astype(np.float64) - VIEW_ZERO) / 127 * ((SIZE - 1) / 2 * math.sqrt(2))
    assert np.abs(coded - down).max() < 0.1  # the code's step is 0.17 px
    # Along the patch's u axis (the jaws' closing direction) at theta = 0 nothing changes in v.
    if theta == 0.0:
        assert np.all(view_code(theta, SIZE)[SIZE // 2] == view_code(theta, SIZE)[SIZE // 2, 0])


def test_a_half_turn_of_the_patch_is_the_view_code_of_the_grasps_other_angle() -> None:
    for theta in (-60.0, 10.0, 70.0):
        turned = view_code(theta, SIZE)[::-1, ::-1].astype(int)
        assert np.abs(turned - view_code(theta + 180.0, SIZE).astype(int)).max() <= 1


def test_the_view_code_is_the_last_channel_after_depth() -> None:
    rgb = np.full((64, 64, 3), 90, np.uint8)
    depth = np.full((64, 64), 1.0, np.float32)
    patch = grasp_patch(rgb, depth, 32.0, 32.0, 20.0, SIZE, "point", view=True)
    assert patch.shape == (SIZE, SIZE, 5) == (SIZE, SIZE, ModelConfig(depth=True, view_channel=True).channels)
    assert np.array_equal(patch[..., 4], view_code(20.0, SIZE))
    assert np.array_equal(patch[..., :4], grasp_patch(rgb, depth, 32.0, 32.0, 20.0, SIZE, "point"))


def test_a_view_model_is_written_as_format_7_and_plans_with_its_channel(tmp_path: Path) -> None:
    manifest = json.loads(
        save(RobustGrasp(ModelConfig(robot_ids=["a"], view_channel=True)), tmp_path, "w").read_text()
    )
    assert manifest["format"] == "robust-grasp/7" and manifest["config"]["view_channel"] is True
    model, _ = load(tmp_path / "w.json")
    assert model.config.channels == 4
    # The planner cuts its patches with the channel: a 3-channel patch would not fit the network.
    centres, probs = GraspPlanner(model).score(np.zeros((64, 64, 3), np.uint8))
    assert probs.shape == (len(centres), N_BINS) and len(centres) > 0


def _disc_patches(n: int, view: bool, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Canonical patches of grasps at random angles beside a disc 7 px above or below them in the
    image; the label says below."""
    patches, labels = [], []
    for _ in range(n):
        below = bool(rng.random() < 0.5)
        image = np.zeros((64, 64, 3), np.uint8)
        yy, xx = np.mgrid[0:64, 0:64]
        image[(xx - 31.5) ** 2 + (yy - (31.5 + (7 if below else -7))) ** 2 < 16] = 255
        theta = angle_of_bin(int(rng.integers(N_BINS)))
        patches.append(grasp_patch(image, None, 32.0, 32.0, theta, SIZE, view=view))
        labels.append(float(below))
    return np.stack(patches), np.array(labels, np.float32)


def _held_out_auc(view: bool) -> float:
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    train_x, train_y = _disc_patches(192, view, rng)
    test_x, test_y = _disc_patches(128, view, rng)
    gpn = GraspPredictionNetwork(ModelConfig(view_channel=view))
    opt = torch.optim.Adam(gpn.parameters(), lr=2e-3)
    loss = nn.BCEWithLogitsLoss()
    gpn.train()
    for _ in range(6):
        for rows in np.array_split(rng.permutation(len(train_x)), 6):
            opt.zero_grad()
            batch = to_batch(augment.turn_half(train_x[rows], rng))  # as training turns them
            loss(gpn(batch), torch.from_numpy(train_y[rows])).backward()
            opt.step()
    gpn.eval()  # judged both ways, as every grasp is
    with torch.no_grad():
        p = torch.sigmoid(gpn(to_batch(test_x))).numpy()
    return roc_auc(p, test_y)


@pytest.mark.slow
def test_only_a_gpn_with_the_view_channel_tells_below_from_above() -> None:
    assert _held_out_auc(view=True) > 0.9
    assert abs(_held_out_auc(view=False) - 0.5) < 0.12
