"""Training and evaluating Robust-Grasp on the fleet's data: the glue between store and learner.

`train_model` is what `fleet train` and the coordinator's retraining run: it takes the episodes,
holds out a fixed evaluation set (whole homes when named, else a stable share by episode id), trains,
evaluates and writes a versioned weight file with its manifest.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from fleet.versions import new_version
from learner import distributed
from learner.config import ModelConfig
from learner.data import EpisodeRecord, split
from learner.errors import OutdatedWeightsError
from learner.evaluate import Evaluation, Evaluator
from learner.inference import EVIDENCE_HI
from learner.metrics import paired_auc_difference, paired_logloss_difference
from learner.networks import RobustGrasp
from learner.train import Progress, TrainConfig, initial_model, train
from learner.weights import load, save


@dataclass(frozen=True)
class TrainedModel:
    version: str
    manifest_path: Path
    evaluation: Evaluation
    episodes_used: int


def held_out_by_id(record: EpisodeRecord, share: float = 0.1) -> bool:
    """A stable pseudo-random share of episodes, by id: the same episode is always held out."""
    return int(hashlib.sha256(record.episode_id.encode()).hexdigest()[:8], 16) < share * 2**32


def split_for_training(
    records: Sequence[EpisodeRecord], held_out_homes: Sequence[str] = (), share: float = 0.1
) -> tuple[list[EpisodeRecord], list[EpisodeRecord]]:
    """Whole homes held out when named (generalisation to unseen homes), else `share` of the
    episodes by id (held-out grasps of the homes the model serves)."""
    if held_out_homes:
        return split(records, held_out_homes=held_out_homes)
    return [r for r in records if not held_out_by_id(r, share)], [
        r for r in records if held_out_by_id(r, share)
    ]


def _baseline_metrics(
    baseline: Path, eval_records: Sequence[EpisodeRecord], judge: Evaluator, mine: Evaluation
) -> dict[str, float]:
    """The current model on the same held-out episodes, and the paired difference of log-losses."""
    try:
        base_model, base_manifest = load(baseline)
    except OutdatedWeightsError:
        # A model from before an upgrade: no agent of this version can run it, so there is
        # nothing to compare against; the registry lets this model replace it (if it shows learning).
        return {"baseline_outdated": 1.0}
    base = judge(base_model, eval_records, patch_only=base_manifest.get("kind") == "patch-grasp")
    diff = paired_logloss_difference(mine.probabilities, base.probabilities, mine.labels)
    return {
        "baseline_heldout_accuracy": base.accuracy,
        "baseline_heldout_logloss": base.logloss,
        "baseline_heldout_auc": base.scores.auc.value,
        "logloss_vs_baseline": diff.value,
        "logloss_vs_baseline_lo": diff.lo,
        "logloss_vs_baseline_hi": diff.hi,
    }


def _untrained_metrics(
    trained: RobustGrasp,
    train_config: TrainConfig,
    eval_records: Sequence[EpisodeRecord],
    judge: Evaluator,
    mine: Evaluation,
) -> dict[str, float]:
    """The network this training started from, on the same held-out episodes: how much of the
    model's ranking it learnt. (A random network can rank grasps well where the outcome shows
    plainly in the image: on such images one trained on shuffled labels, having learnt only the
    base rate, beat the base-rate predictor and cleared an AUC of 0.5.)"""
    with torch.random.fork_rng(devices=[]):  # built on the CPU: only its generator to restore
        start = initial_model(trained.config, train_config.seed)
    device = next(trained.parameters()).device
    before = judge(start.to(device), eval_records, patch_only=train_config.patch_only)
    diff = paired_auc_difference(mine.probabilities, before.probabilities, mine.labels)
    return {
        "untrained_heldout_auc": before.scores.auc.value,
        "heldout_auc_vs_untrained": diff.value,
        "heldout_auc_vs_untrained_lo": diff.lo,
        "heldout_auc_vs_untrained_hi": diff.hi,
    }


def train_model(
    train_records: Sequence[EpisodeRecord],
    eval_records: Sequence[EpisodeRecord],
    blob_root: Path,
    out_dir: Path,
    model_config: ModelConfig,
    train_config: TrainConfig,
    *,
    version: str | None = None,
    progress: Progress | None = None,
    baseline: Path | None = None,
    store_episodes: int | None = None,
    held_out: dict | None = None,
) -> TrainedModel | None:
    """Train, evaluate on `eval_records` (and the `baseline` model on the same ones), and save.

    Under torchrun every rank trains; rank 0 alone evaluates and saves (the others get None).
    """
    if not train_records:
        raise ValueError("no episodes to train on")
    version = version or new_version()
    model, curves = train(train_records, blob_root, model_config, train_config, progress)
    if not distributed.is_main():  # under torchrun, rank 0 evaluates and writes the model
        return None
    # The current model is judged on the crops this one was.
    with Evaluator(blob_root) as judge:
        result = judge(model, eval_records, patch_only=train_config.patch_only) if eval_records else None
        metrics = {"train_loss": (curves["stage2"] or curves["stage1"])[-1]}
        if result is not None:
            metrics |= result.scores.to_metrics() | {"heldout_gpn_accuracy": result.gpn_accuracy}
            metrics |= _untrained_metrics(model, train_config, eval_records, judge, result)
            metrics |= {f"nmn_top1/{robot}": rec.top1 for robot, rec in result.recovery.items()}
            metrics |= {
                f"nmn_shift_error_px/{robot}": rec.shift_error_px for robot, rec in result.recovery.items()
            }
            for robot, e in result.evidence.items():  # whether correcting each robot is supported
                metrics |= {f"nmn_evidence/{robot}": e.value, f"nmn_evidence_lo/{robot}": e.lo}
                metrics[f"{EVIDENCE_HI}{robot}"] = e.hi
            if baseline is not None:
                metrics |= _baseline_metrics(baseline, eval_records, judge, result)
    # A figure that does not exist (AUC of a one-class held-out set) is left out, not written as
    # NaN, which is not JSON: the gate then refuses the model for want of it.
    metrics = {k: v for k, v in metrics.items() if math.isfinite(v)}
    dataset = {
        "episodes": len(train_records),
        "homes": sorted({r.home_id for r in train_records}),
        "robots": sorted({r.robot_id for r in train_records}),
        "success_rate": sum(r.success for r in train_records) / len(train_records),
        "store_episodes": store_episodes
        if store_episodes is not None
        else len(train_records) + len(eval_records),
        "curves": curves,
    }
    if held_out is not None:  # how the held-out set was chosen, so `fleet eval --held-out` can redo it
        dataset["held_out"] = held_out
    kind = "patch-grasp" if train_config.patch_only else "robust-grasp"
    manifest = save(model, out_dir, version, kind=kind, metrics=metrics, dataset=dataset)
    return TrainedModel(version, manifest, result, len(train_records))
