"""An Evaluator judges several models on crops cut once, and judges each exactly as `evaluate` does."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import make_dataset

from learner.config import ModelConfig
from learner.errors import DatasetError
from learner.evaluate import Evaluator, evaluate
from learner.networks import RobustGrasp


def _model(seed: int, **config: object) -> RobustGrasp:
    torch.manual_seed(seed)
    return RobustGrasp(ModelConfig(**config)).eval()


def test_models_of_one_kind_of_patch_share_crops_and_score_as_alone(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 120, seed=3)
    blobs = tmp_path / "blobs"
    # Different robots (other one-hot indices), a drift term (other ages): the same patches.
    models = [
        _model(0, robot_ids=["r0", "r1", "r2"]),
        _model(1, robot_ids=["r3", "r1"], drift=True, drift_origin=60.0, drift_span_s=120.0),
        _model(2, robot_ids=["r2"], noise="gaussian", grid=3),
    ]
    with Evaluator(blobs) as judge:
        together = [judge(m, records) for m in models]
        assert len(judge._caches) == 1
        moved = [dataclasses.replace(r, patch_du=8.0) for r in records]
        judge(models[0], moved)  # the same episodes cut elsewhere are other crops
        assert len(judge._caches) == 2
    for model, shared in zip(models, together, strict=True):
        alone = evaluate(model, records, blobs)
        np.testing.assert_allclose(shared.probabilities, alone.probabilities, rtol=1e-5)
        assert shared.recovery.keys() == alone.recovery.keys()
        for robot, rec in alone.recovery.items():
            assert shared.recovery[robot].predicted_shift_px == pytest.approx(
                rec.predicted_shift_px, abs=1e-4
            )
        assert shared.evidence.keys() == alone.evidence.keys()


def test_a_patch_only_judgement_is_the_gpn_on_the_commanded_patch(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 80, seed=4)
    model = _model(5, robot_ids=["r0", "r1"])
    with Evaluator(tmp_path / "blobs") as judge:
        full, patch = judge(model, records), judge(model, records, patch_only=True)
    np.testing.assert_allclose(patch.probabilities, full.gpn_probabilities, rtol=1e-5, atol=1e-6)
    assert not np.allclose(full.probabilities, full.gpn_probabilities)  # the marginal differs


def test_crops_of_another_kind_of_patch_are_refused(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 10, seed=6)
    with Evaluator(tmp_path / "blobs") as judge:
        judge(_model(0), records)
        cache = next(iter(judge._caches.values()))
    with pytest.raises(DatasetError, match="patches differ"):
        cache.for_config(ModelConfig(spacing=5))
    with pytest.raises(RuntimeError, match="closed"):  # its crops were deleted with it
        judge(_model(0), records)


def test_episodes_of_another_store_with_the_same_ids_are_other_crops(tmp_path: Path) -> None:
    ours, theirs = make_dataset(tmp_path / "a", 30, seed=7), make_dataset(tmp_path / "b", 30, seed=8)
    assert [r.episode_id for r in ours] == [r.episode_id for r in theirs]
    model = _model(0, robot_ids=["r0", "r1"])
    for r in theirs:  # one blob folder for both
        sha = r.image_sha256
        dst = tmp_path / "a" / "blobs" / sha[:2] / sha
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes((tmp_path / "b" / "blobs" / sha[:2] / sha).read_bytes())
    with Evaluator(tmp_path / "a" / "blobs") as judge:
        mine, other = judge(model, ours), judge(model, theirs)
    assert not np.allclose(mine.probabilities, other.probabilities)
    np.testing.assert_array_equal(other.labels, [float(r.success) for r in theirs])
