"""The candidate grid: the paper's 3x3 in its ring order, wider grids built the same way, and a
5x5 grid at half the spacing that resolves an error the paper's grid cannot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import make_dataset

from learner.config import ModelConfig
from learner.errors import LearnerError
from learner.evaluate import evaluate
from learner.networks import RobustGrasp
from learner.patches import GRID, candidate_grid, candidate_offsets, nearest_candidate
from learner.train import TrainConfig, train
from sim_fleet import bias


def test_the_paper_grid_keeps_its_ring_order_and_the_simulator_agrees() -> None:
    assert GRID == ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
    assert bias.GRID == GRID, "the simulator's ground-truth patch index uses the learner's order"


def test_a_wider_grid_starts_with_the_paper_grid_and_covers_every_cell_once() -> None:
    five = candidate_grid(5)
    assert five[:9] == GRID and len(set(five)) == 25
    assert {c for c in five} == {(u, v) for u in range(-2, 3) for v in range(-2, 3)}
    with pytest.raises(ValueError):
        candidate_grid(4)
    with pytest.raises(LearnerError):
        ModelConfig(grid=2)


def test_nearest_candidate_on_each_grid() -> None:
    offsets = np.array([[4.0, 0.0], [0.3, -0.2], [-8.0, 8.0]])
    assert list(nearest_candidate(offsets, 4, 5)) == [
        candidate_grid(5).index((1, 0)),
        0,
        candidate_grid(5).index((-2, 2)),
    ]
    assert candidate_offsets(4, 5)[nearest_candidate(offsets, 4, 5)].tolist() == [[4, 0], [0, 0], [-8, 8]]


def test_the_noise_network_weighs_as_many_candidates_as_the_grid_has() -> None:
    model = RobustGrasp(ModelConfig(grid=5, spacing=4, robot_ids=["r1"]))
    model.eval()
    noise = model.nmn(torch.zeros(2, 3, 32, 32), model.robot_onehot(["r1", "other"]), torch.zeros(2, 2)).exp()
    assert noise.shape == (2, 25)
    # The prior still favours the commanded patch by half, as the paper's grid does.
    assert torch.allclose(noise[:, 0], torch.full((2,), 0.5), atol=1e-5)


@pytest.mark.slow
def test_a_finer_grid_finds_an_error_below_the_paper_spacing(tmp_path: Path) -> None:
    """A robot that misses by 4 pixels, half the paper's spacing: the 5x5 grid at 4 pixels names
    its error (top-1, mean shift within 1.5 px); the paper's 3x3 grid at 8 can only split."""
    robots = {"r0": (0, 0), "r1": (4, 0), "r2": (0, 0), "r3": (0, -4), "r4": (0, 0)}
    records = make_dataset(tmp_path / "train", 900, seed=0, robots=robots, radius=3.0, spread=7.0)
    test_records = make_dataset(tmp_path / "test", 200, seed=1, robots=robots, radius=3.0, spread=7.0)
    config = TrainConfig(stage1_epochs=2, stage2_epochs=4, batch_size=64, workers=0, turn=False, seed=0)
    fine, _ = train(records, tmp_path / "train" / "blobs", ModelConfig(grid=5, spacing=4), config)
    recovery = evaluate(fine, test_records, tmp_path / "test" / "blobs").recovery
    for robot in ("r1", "r3"):
        assert recovery[robot].shift_error_px < 1.5, (robot, recovery[robot])
        assert recovery[robot].top1 > 0.7, (robot, recovery[robot])
