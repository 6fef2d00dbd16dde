"""Evaluation: held-out accuracy (the paper's table 1), and with simulator ground truth, how well
NMN recovered each robot's noise (top-1 agreement with the true patch, predicted vs true shift).
"""

from __future__ import annotations

import tempfile
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from learner.data import CropCache, EpisodeRecord
from learner.networks import RobustGrasp, marginalize
from learner.patches import candidate_offsets
from learner.train import robot_onehot


@dataclass
class Evaluation:
    n: int
    accuracy: float  # of the model's own prediction: marginal for Robust-Grasp, GPN for Patch-Grasp
    gpn_accuracy: float  # the GPN alone on the noisy patch
    positive_rate: float
    logloss: float = float("nan")  # mean binary cross-entropy of the model's prediction: lower is better
    nmn_top1: dict[str, float] = field(default_factory=dict)  # per robot, where ground truth exists
    nmn_top1_n: dict[str, int] = field(default_factory=dict)
    predicted_shift_px: dict[str, tuple[float, float]] = field(default_factory=dict)
    true_shift_px: dict[str, tuple[float, float]] = field(default_factory=dict)


def evaluate(model: RobustGrasp, records: Sequence[EpisodeRecord], blob_root: Path, *, patch_only: bool = False, batch_size: int = 256) -> Evaluation:
    with tempfile.TemporaryDirectory(prefix="fleet-eval-") as tmp:
        return evaluate_cache(model, CropCache(records, blob_root, model.config, Path(tmp)), patch_only=patch_only, batch_size=batch_size)


@torch.no_grad()
def evaluate_cache(model: RobustGrasp, data: CropCache, *, patch_only: bool = False, batch_size: int = 256) -> Evaluation:
    model.eval()
    c = model.config
    records = data.records
    correct = gpn_correct = positives = n = 0
    nll = 0.0
    top1: dict[str, list[bool]] = defaultdict(list)
    pred_shift: dict[str, list[np.ndarray]] = defaultdict(list)
    offsets = torch.tensor(candidate_offsets(c.spacing), dtype=torch.float32)
    for start in range(0, len(data), batch_size):
        batch = data.batch(np.arange(start, min(start + batch_size, len(data))))
        patch_probs = torch.sigmoid(model.gpn.candidates(batch["region"]))
        bins, labels = batch["bin"], batch["label"]
        gpn_p = patch_probs[:, 0, :].gather(1, bins[:, None]).squeeze(1)
        noise = model.nmn(batch["scene"], robot_onehot(batch["robot"], len(c.robot_ids)), batch["uv"]).exp()
        p = gpn_p if patch_only else marginalize(patch_probs, noise, bins)
        correct += int(((p >= 0.5).float() == labels).sum())
        nll += float(torch.nn.functional.binary_cross_entropy(p.clamp(1e-6, 1 - 1e-6), labels, reduction="sum"))
        gpn_correct += int(((gpn_p >= 0.5).float() == labels).sum())
        positives += int(labels.sum())
        n += len(labels)
        shifts = noise @ offsets
        for row in range(len(labels)):
            rec = records[int(batch["rows"][row])]
            if rec.true_patch is not None:
                top1[rec.robot_id].append(int(noise[row].argmax()) == rec.true_patch)
                pred_shift[rec.robot_id].append(shifts[row].numpy())
    result = Evaluation(n=n, accuracy=correct / max(n, 1), gpn_accuracy=gpn_correct / max(n, 1), positive_rate=positives / max(n, 1), logloss=nll / max(n, 1))
    for robot, hits in top1.items():
        result.nmn_top1[robot] = float(np.mean(hits))
        result.nmn_top1_n[robot] = len(hits)
        result.predicted_shift_px[robot] = tuple(float(x) for x in np.mean(pred_shift[robot], axis=0))
        truth = [(r.executed_u - r.u, r.executed_v - r.v) for r in records if r.robot_id == robot and r.executed_u is not None]
        if truth:
            result.true_shift_px[robot] = tuple(float(x) for x in np.mean(truth, axis=0))
    return result
