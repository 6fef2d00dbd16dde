"""A noise model with a drift term: a robot whose error grows over its life is followed over it,
where one distribution per robot (the paper's) can only fit the error's average."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import make_dataset

from learner.calibrate import calibrate
from learner.config import ModelConfig
from learner.data import EpisodeRecord
from learner.errors import LearnerError
from learner.evaluate import evaluate
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from learner.train import TrainConfig, train
from learner.weights import load, save

ROBOTS = {"r0": (0, 0), "r1": (8, 0), "d": (0, 0), "r3": (0, 0), "r4": (0, 0)}
DRIFT = {"d": (8.0, 0.0)}  # from accurate to one paper spacing towards +u over its life


def test_the_drift_term_starts_at_zero_and_reads_the_grasps_age() -> None:
    config = ModelConfig(robot_ids=["r1"], drift=True, drift_origin=100.0, drift_span_s=50.0)
    assert np.allclose(config.age(np.array([100.0, 50.0, 125.0])), [0.0, -1.0, 0.5])
    assert np.allclose(ModelConfig(robot_ids=["r1"]).age(np.array([0.0, 7.0])), 0.0)
    model = RobustGrasp(config).eval()
    inputs = torch.zeros(2, 3, 32, 32), model.robot_onehot(["r1", "r1"]), torch.zeros(2, 2)
    with torch.no_grad():  # untrained, age changes nothing: the prior is the paper's
        assert torch.allclose(
            model.nmn(*inputs, torch.tensor([0.0, -1.0])), model.nmn(*inputs, torch.zeros(2))
        )
        with pytest.raises(LearnerError, match="drift term"):
            model.nmn(*inputs)  # a drift model is never run as if its grasps had no date
    with pytest.raises(LearnerError, match="no clock"):
        ModelConfig(drift=True).age(np.array([1.0]))


def _window(records: list[EpisodeRecord], robot: str, part: int, parts: int = 3) -> list[EpisodeRecord]:
    mine = sorted((r for r in records if r.robot_id == robot), key=lambda r: r.time)
    size = len(mine) // parts
    return mine[part * size : (part + 1) * size]


@pytest.mark.slow
def test_a_drifting_robot_is_followed_over_its_life(tmp_path: Path) -> None:
    records = make_dataset(tmp_path / "train", 1500, seed=0, robots=ROBOTS, drift=DRIFT)
    test_records = make_dataset(tmp_path / "test", 1500, seed=1, robots=ROBOTS, drift=DRIFT)
    blobs, test_blobs = tmp_path / "train" / "blobs", tmp_path / "test" / "blobs"
    config = TrainConfig(stage1_epochs=2, stage2_epochs=4, batch_size=64, workers=0, turn=False, seed=0)
    model, _ = train(records, blobs, ModelConfig(drift=True), config)
    early, late = (
        evaluate(model, _window(test_records, "d", part), test_blobs).recovery["d"] for part in (0, 2)
    )
    # One distribution for the robot's whole life predicts the same shift at both ends of it, so
    # it is off by at least half the distance between them at one end or the other.
    constant_bound = abs(late.true_shift_px[0] - early.true_shift_px[0]) / 2
    assert constant_bound > 2.5, (early, late)
    assert early.shift_error_px < 2.0 and late.shift_error_px < 2.0, (early, late)
    assert late.predicted_shift_px[0] - early.predicted_shift_px[0] > 3.0, (early, late)

    # The model keeps its clock; a planner dates the error by the robot's clock.
    loaded, _ = load(save(model, tmp_path / "models", "d1"))
    assert loaded.config.drift_origin == 749.5 and loaded.config.drift_span_s == 1499.0
    planner = GraspPlanner(loaded)
    image = np.full((64, 64, 3), 40, np.uint8)
    centre = np.array([[32.0, 32.0]])
    then, now = (planner.expected_shift(image, centre, "d", now=t)[0, 0] for t in (0.0, None))
    assert now - then > 3.0, (then, now)
    assert json.loads((tmp_path / "models" / "d1.json").read_text())["format"] == "robust-grasp/5"
    # Recalibrated on its latest grasps alone, the robot's error is refitted there; its trend is
    # training's (one window cannot tell a trend from a level).
    latest = _window(records, "d", 2)
    recalibrated, report = calibrate(loaded, "d", latest, blobs)
    assert not report.new_robot and abs(report.shift_px[0] - 6.7) < 1.5, report
    assert torch.equal(recalibrated.nmn.robot_drift.weight, loaded.nmn.robot_drift.weight)
    # A new robot gets a level of its own and no trend: its error now is what its grasps showed.
    new = make_dataset(tmp_path / "new", 300, seed=2, robots={"new": (8, 0)})
    joined, report = calibrate(loaded, "new", new, tmp_path / "new" / "blobs")
    assert report.new_robot and not joined.nmn.robot_drift.weight[:, -1].any()
    then, now = (GraspPlanner(joined).expected_shift(image, centre, "new", now=t)[0, 0] for t in (0.0, None))
    assert abs(now - then) < 1e-4 and now > 4.0, (then, now)


def test_a_drift_models_evidence_is_judged_on_the_robots_newest_grasps() -> None:
    """Early in its life the correction cost the robot what it gains late: over all its grasps the
    evidence straddles zero, over its newest half (what a drift model is judged on) it clears it.
    The records come shuffled: newest means by the fleet clock, not by position."""
    from learner.evaluate import DRIFT_EVIDENCE_SHARE, noise_evidence

    n = 80
    labels = np.tile([1.0, 0.0], n // 2)
    sharp, flat = np.where(labels == 1, 0.7, 0.3), np.full(n, 0.5)
    late = np.arange(n) >= n // 2
    robust, gpn = np.where(late, sharp, flat), np.where(late, flat, sharp)
    order = np.random.default_rng(0).permutation(n)
    records = [
        EpisodeRecord(f"e{i}", "d", "h", "0" * 64, 32, 32, 16.0, 16.0, 0, bool(labels[i]), time=float(i))
        for i in order
    ]
    args = records, robust[order], gpn[order], labels[order], ["d"]
    whole = noise_evidence(*args)["d"]
    newest = noise_evidence(*args, newest_share=DRIFT_EVIDENCE_SHARE)["d"]
    assert whole.lo < 0 < whole.hi, whole
    assert newest.hi < 0, newest
