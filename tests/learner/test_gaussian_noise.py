"""The Gaussian noise head: a continuous offset distribution discretized on the candidates, whose
mean moves smoothly between them and which a trained model places where a robot really grasps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import make_dataset

from learner.calibrate import calibrate
from learner.config import ModelConfig
from learner.errors import LearnerError
from learner.evaluate import evaluate
from learner.networks import MIN_SIGMA, RobustGrasp, gaussian_log_weights
from learner.patches import candidate_offsets
from learner.train import TrainConfig, train
from learner.weights import load, save


def test_its_mean_moves_continuously_between_the_candidate_centres() -> None:
    nodes = torch.tensor(candidate_offsets(1.0, 5), dtype=torch.float32)
    for m in np.linspace(-1.0, 1.0, 9):
        weights = gaussian_log_weights(
            torch.tensor([[m, -m / 2]], dtype=torch.float32), torch.tensor([MIN_SIGMA]), nodes
        ).exp()
        mean = (weights @ nodes)[0].numpy()
        assert np.allclose(mean, [m, -m / 2], atol=0.09), (m, mean)
    # A wider spread puts less weight on the nearest node, never a different mean at the centre.
    narrow, wide = (
        gaussian_log_weights(torch.zeros(1, 2), torch.tensor([s]), nodes).exp()[0] for s in (0.5, 1.5)
    )
    assert narrow[0] > wide[0] and torch.allclose(narrow @ nodes, torch.zeros(2), atol=1e-6)


def test_its_prior_centres_on_the_commanded_patch_and_unknown_heads_are_refused() -> None:
    model = RobustGrasp(ModelConfig(grid=5, spacing=4, noise="gaussian", robot_ids=["r1"])).eval()
    with torch.no_grad():
        noise = model.nmn(
            torch.zeros(2, 3, 32, 32), model.robot_onehot(["r1", "other"]), torch.zeros(2, 2)
        ).exp()
    assert noise.shape == (2, 25) and torch.allclose(noise.sum(1), torch.ones(2))
    assert int(noise[0].argmax()) == 0 and 0.3 < float(noise[0, 0]) < 0.6
    assert torch.allclose(noise @ model.nmn.nodes, torch.zeros(2, 2), atol=1e-6)
    with pytest.raises(LearnerError, match="noise must be one of"):
        ModelConfig(noise="uniform")


@pytest.mark.slow
def test_a_trained_gaussian_head_places_errors_between_the_candidates(tmp_path: Path) -> None:
    """A robot that misses by 2 px, half the nodes' spacing, which a grid of weights on the same
    nodes puts at zero (seen: 0.1 px), is found within 1.5 px; one that misses by 6 px, between
    the 4- and 8-px nodes, is placed between them; the accurate ones stay within half a pixel.
    The weight file keeps the head, and a new robot calibrated on its grasps alone is placed the
    same way."""
    robots = {"r0": (0, 0), "r1": (6, 0), "r2": (0, 0), "r3": (0, -2), "r4": (0, 0)}
    records = make_dataset(tmp_path / "train", 900, seed=0, robots=robots, radius=3.0, spread=7.0)
    test_records = make_dataset(tmp_path / "test", 200, seed=1, robots=robots, radius=3.0, spread=7.0)
    config = TrainConfig(stage1_epochs=2, stage2_epochs=4, batch_size=64, workers=0, turn=False, seed=0)
    settings = ModelConfig(grid=5, spacing=4, noise="gaussian")
    model, _ = train(records, tmp_path / "train" / "blobs", settings, config)
    recovery = evaluate(model, test_records, tmp_path / "test" / "blobs").recovery
    assert recovery["r3"].shift_error_px < 1.5 and recovery["r3"].predicted_shift_px[1] < -0.5, recovery["r3"]
    u, v = recovery["r1"].predicted_shift_px
    assert 4.0 < u < 8.0 and abs(v) < 1.0, recovery["r1"]
    for robot in ("r0", "r2", "r4"):
        assert recovery[robot].shift_error_px < 0.5, (robot, recovery[robot])

    loaded, _ = load(save(model, tmp_path / "models", "g1"))
    assert loaded.config.noise == "gaussian"

    newcomer = make_dataset(tmp_path / "new", 200, seed=2, robots={"new": (0, 2)}, radius=3.0, spread=7.0)
    _, report = calibrate(loaded, "new", newcomer, tmp_path / "new" / "blobs")
    assert report.new_robot and np.hypot(report.shift_px[0], report.shift_px[1] - 2) < 1.5, report
