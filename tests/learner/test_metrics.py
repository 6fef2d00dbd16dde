"""Figures a constant cannot pass, and a gate that a constant and a shuffled-label model fail.

The models here are real: trained with the learner on a synthetic world whose outcome the patch
shows (a disc under the grasp), saved, registered and judged by the coordinator's registry.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from sqlalchemy.orm import Session, sessionmaker
from support.synthetic import make_dataset

from fleet.coordinator.model_registry import ModelRegistry, learning_gate
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.training import train_model
from learner import metrics
from learner.config import ModelConfig
from learner.evaluate import evaluate
from learner.networks import RobustGrasp
from learner.train import TrainConfig
from learner.weights import save

ACCURATE = {"r0": (0, 0)}


def test_auc_of_known_rankings() -> None:
    y = np.array([0, 0, 1, 1, 0, 1])
    assert metrics.roc_auc(np.array([0.1, 0.2, 0.8, 0.9, 0.3, 0.7]), y) == 1.0
    assert metrics.roc_auc(np.array([0.9, 0.8, 0.2, 0.1, 0.7, 0.3]), y) == 0.0
    assert metrics.roc_auc(np.full(6, 0.4), y) == 0.5  # ties count half
    # One success below one failure out of 9 pairs.
    assert abs(metrics.roc_auc(np.array([0.1, 0.5, 0.4, 0.9, 0.2, 0.8]), y) - 8 / 9) < 1e-12


def test_a_constant_predictor_scores_chance_and_the_base_rate() -> None:
    rng = np.random.default_rng(0)
    y = (rng.random(2000) < 0.3).astype(float)
    s = metrics.score(np.full(len(y), y.mean()), y)
    assert s.auc.value == 0.5 and abs(s.logloss - s.base_logloss) < 1e-9
    assert s.accuracy == s.majority_rate  # accuracy of a constant is the majority share, nothing more
    assert learning_gate(s.to_metrics()) is not None
    # Random scores: AUC near 0.5, its interval covering it.
    r = metrics.score(rng.random(len(y)), y)
    assert abs(r.auc.value - 0.5) < 0.05 and r.auc.lo < 0.5 < r.auc.hi
    assert learning_gate(r.to_metrics()) is not None


def test_the_gate_asks_for_a_ranking_above_the_untrained_networks() -> None:
    beats_a_constant = {
        "heldout_logloss": 0.50,
        "heldout_base_logloss": 0.62,
        "heldout_auc": 0.74,
        "heldout_auc_lo": 0.70,
        "untrained_heldout_auc": 0.72,
    }
    assert "no held-out comparison with the untrained network" in learning_gate(beats_a_constant)
    level = beats_a_constant | {"heldout_auc_vs_untrained": 0.02, "heldout_auc_vs_untrained_lo": -0.01}
    assert "not clear of the untrained network's 0.720" in learning_gate(level)
    assert learning_gate(level | {"heldout_auc_vs_untrained_lo": 0.01}) is None


def test_calibration_error_tells_calibrated_from_overconfident() -> None:
    rng = np.random.default_rng(1)
    p = rng.random(20000)
    y = (rng.random(len(p)) < p).astype(float)
    assert metrics.expected_calibration_error(p, y) < 0.02
    assert metrics.expected_calibration_error(np.where(p > 0.5, 0.99, 0.01), y) > 0.2


def _registry(tmp_path: Path) -> ModelRegistry:
    sessions: sessionmaker[Session] = session_factory(open_engine(sqlite_url(tmp_path / "fleet.db")))
    return ModelRegistry(sessions)


@pytest.mark.slow
def test_a_constant_and_a_shuffled_label_model_fail_the_gate_and_a_learnt_one_passes(tmp_path: Path) -> None:
    train_records = make_dataset(tmp_path / "train", 900, seed=0, robots=ACCURATE)
    test_records = make_dataset(tmp_path / "test", 400, seed=1, robots=ACCURATE)
    config = TrainConfig(
        stage1_epochs=4, stage2_epochs=0, patch_only=True, batch_size=64, workers=0, turn=False, seed=0
    )
    registry = _registry(tmp_path)
    blobs_train, blobs_test = tmp_path / "train" / "blobs", tmp_path / "test" / "blobs"
    # Copy the test images beside the training ones so one blob root serves both.
    for path in blobs_test.rglob("*"):
        if path.is_file():
            target = blobs_train / path.relative_to(blobs_test)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())

    # A constant: the GPN's last layer outputs the training success rate whatever it sees.
    rate = float(np.mean([r.success for r in train_records]))
    constant = RobustGrasp(ModelConfig(robot_ids=["r0"]))
    with torch.no_grad():
        constant.gpn.head[-1].weight.zero_()
        constant.gpn.head[-1].bias.fill_(float(np.log(rate / (1 - rate))))
    e = evaluate(constant, test_records, blobs_train, patch_only=True)
    assert abs(e.scores.auc.value - 0.5) < 1e-9
    registry.register(
        save(constant, tmp_path / "models", "constant", kind="patch-grasp", metrics=e.scores.to_metrics())
    )
    verdict = registry.judge("constant", margin=0.0)
    assert not verdict.promoted and ("AUC" in verdict.reason or "base-rate" in verdict.reason)

    # Shuffled labels: whatever the network learns cannot be about the outcome. On these images
    # the untrained network already ranks held-out grasps far above chance (a bright disc under
    # the patch's centre is what any random network responds to), so training on shuffled labels
    # can keep that ranking and learn the base rate: measured, one of these shuffles beat the
    # base-rate predictor with an AUC clear of 0.5. Only the untrained network's ranking tells.
    for shuffle in (3, 4, 5):
        labels = np.random.default_rng(shuffle).permutation([r.success for r in train_records])
        shuffled = [
            dataclasses.replace(r, success=bool(s)) for r, s in zip(train_records, labels, strict=True)
        ]
        trained = train_model(
            shuffled,
            test_records,
            blobs_train,
            tmp_path / "models",
            ModelConfig(robot_ids=["r0"]),
            config,
            version=f"shuffled-{shuffle}",
        )
        m = json.loads(trained.manifest_path.read_text())["metrics"]
        assert m["untrained_heldout_auc"] > 0.7, m  # the premise: ranking without learning
        assert not m["heldout_auc_vs_untrained_lo"] > 0, m
        registry.register(trained.manifest_path)
        verdict = registry.judge(f"shuffled-{shuffle}", margin=0.0)
        assert not verdict.promoted, verdict.reason
        assert "untrained network" in verdict.reason or "base-rate" in verdict.reason, verdict.reason

    # The same training on the true labels learns, and passes.
    trained = train_model(
        train_records,
        test_records,
        blobs_train,
        tmp_path / "models",
        ModelConfig(robot_ids=["r0"]),
        config,
        version="learnt",
    )
    s = trained.evaluation.scores
    assert s.auc.lo > 0.7 and s.logloss < s.base_logloss, (s.auc, s.logloss, s.base_logloss)
    assert json.loads(trained.manifest_path.read_text())["metrics"]["heldout_auc_vs_untrained_lo"] > 0
    registry.register(trained.manifest_path)
    verdict = registry.judge("learnt", margin=0.0)
    assert verdict.promoted and "base rate" in verdict.reason, verdict.reason
    assert registry.get("learnt").note == verdict.reason
