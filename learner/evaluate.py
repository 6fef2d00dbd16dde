"""Evaluation on held-out episodes: figures a constant cannot pass, and NMN recovery.

Every prediction is kept (`probabilities`), so that two models, or a model and the base-rate
predictor, can be compared on the very same episodes (learner/metrics.py). With simulator
ground truth, the NMN is judged per robot by top-1 agreement with the true patch, by the same
restricted to grasps whose true offset lies near a candidate centre (where "the true patch" is
well defined), and by the distance between its predicted and the true mean shift in pixels.
"""

from __future__ import annotations

import tempfile
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from learner import metrics
from learner.data import CropCache, EpisodeRecord
from learner.networks import PATCHES_PER_PASS, RobustGrasp, marginalize
from learner.patches import candidate_offsets, nearest_candidate
from learner.train import robot_onehot


@dataclass
class NoiseRecovery:
    """How well the NMN found one robot's execution error (simulator ground truth)."""

    n: int
    top1: float
    well_defined_n: int  # grasps whose true offset is within a third of the spacing of a candidate centre
    well_defined_top1: float
    predicted_shift_px: tuple[float, float]
    true_shift_px: tuple[float, float]
    # Mean over the robot's grasps of NMN's probability on each candidate: a bias between two
    # candidates should show as weight split between them.
    mean_distribution: tuple[float, ...]
    # Well-defined top-1 of the robot's error as a field of the pixel alone (`field_candidates`): what
    # a noise model that knew the robot's error everywhere in the image, but not each grasp's
    # jitter, would score; nan where the robot has too few grasps to fit one.
    well_defined_field_top1: float = float("nan")

    @property
    def shift_error_px(self) -> float:
        return float(
            np.hypot(
                self.predicted_shift_px[0] - self.true_shift_px[0],
                self.predicted_shift_px[1] - self.true_shift_px[1],
            )
        )


@dataclass
class Evaluation:
    n: int
    probabilities: (
        np.ndarray
    )  # the model's prediction per episode: marginal for Robust-Grasp, GPN for Patch-Grasp
    gpn_probabilities: np.ndarray  # the GPN alone on the noisy patch
    labels: np.ndarray
    scores: metrics.Scores
    recovery: dict[str, NoiseRecovery] = field(default_factory=dict)
    # Per robot the NMN knows: its log-loss minus that of the same GPN assuming the robot grasps
    # where it is told, with its bootstrap interval. Clear of zero below: the robot's own error
    # model explains its held-out grasps, and correcting its execution is supported by evidence.
    evidence: dict[str, metrics.Interval] = field(default_factory=dict)

    @property
    def accuracy(self) -> float:
        return self.scores.accuracy

    @property
    def logloss(self) -> float:
        return self.scores.logloss

    @property
    def positive_rate(self) -> float:
        return self.scores.positive_rate

    @property
    def gpn_accuracy(self) -> float:
        return (
            float(((self.gpn_probabilities >= 0.5) == (self.labels >= 0.5)).mean())
            if self.n
            else float("nan")
        )


def evaluate(
    model: RobustGrasp,
    records: Sequence[EpisodeRecord],
    blob_root: Path,
    *,
    patch_only: bool = False,
) -> Evaluation:
    """One model on these episodes; to judge several on the same ones, an `Evaluator`."""
    with Evaluator(blob_root) as judge:
        return judge(model, records, patch_only=patch_only)


class Evaluator:
    """Judges models on episodes, cutting each set of episodes' crops once per kind of patch
    (ModelConfig.crop_key) and keeping them, in a temporary folder, until it is closed.

    Decoding the images and cutting the candidate patches can cost more than the networks' pass
    over them (for floor patches, bench/learner.py): an experiment that judges five models of one
    kind of patch on the same three held-out sets cuts three sets of crops, not fifteen. The crops
    stay on disk (about 30 KB an episode for RGB) until the evaluator is closed: close it when the
    judging is done.
    """

    def __init__(self, blob_root: Path) -> None:
        self.blob_root = Path(blob_root)
        self._folder = tempfile.TemporaryDirectory(prefix="fleet-eval-")
        self._caches: dict[tuple, CropCache] = {}
        self._closed = False

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._caches.clear()
        self._folder.cleanup()
        self._closed = True

    def __call__(
        self,
        model: RobustGrasp,
        records: Sequence[EpisodeRecord],
        *,
        patch_only: bool = False,
    ) -> Evaluation:
        if self._closed:
            raise RuntimeError("this evaluator is closed: its crops are gone")
        # The records whole: the same episodes moved to other patches (simulator ground truth)
        # are other crops, and episode ids are unique only within one store.
        key = (model.config.crop_key(), tuple(records))
        if key not in self._caches:
            folder = Path(self._folder.name) / str(len(self._caches))
            self._caches[key] = CropCache(list(records), self.blob_root, model.config, folder)
        cache = self._caches[key].for_config(model.config)
        return evaluate_cache(model, cache, patch_only=patch_only)


@torch.no_grad()
def evaluate_cache(model: RobustGrasp, data: CropCache, *, patch_only: bool = False) -> Evaluation:
    model.eval()
    c = model.config
    # A patch-only judgement needs the commanded patch alone, not every candidate's.
    which = "commanded" if patch_only else "all"
    batch_size = max(1, PATCHES_PER_PASS // (1 if patch_only else c.candidates))
    device = next(model.parameters()).device
    n = len(data)
    probs, gpn_probs = np.zeros(n), np.zeros(n)
    noise_all = np.zeros((n, c.candidates))
    for start in range(0, n, batch_size):
        rows = np.arange(start, min(start + batch_size, n))
        batch = {k: v.to(device) for k, v in data.batch(rows, patches=which).items()}
        onehot = robot_onehot(batch["robot"], len(c.robot_ids))
        noise = model.nmn(batch["scene"], onehot, batch["uv"], batch["age"]).exp()
        if patch_only:
            gpn_p = p = torch.sigmoid(model.gpn(batch["patches"]))
        else:
            patch_probs = torch.sigmoid(model.gpn.candidates(batch["patches"]))
            gpn_p, p = patch_probs[:, 0], marginalize(patch_probs, noise)
        probs[rows], gpn_probs[rows], noise_all[rows] = (
            p.cpu().numpy(),
            gpn_p.cpu().numpy(),
            noise.cpu().numpy(),
        )
    labels = data.labels[:n].astype(float)
    result = Evaluation(
        n=n,
        probabilities=probs,
        gpn_probabilities=gpn_probs,
        labels=labels,
        scores=metrics.score(probs, labels),
    )
    result.recovery = noise_recovery(data.records, noise_all, c.spacing, c.grid)
    if not patch_only:
        share = DRIFT_EVIDENCE_SHARE if c.drift else 1.0
        result.evidence = noise_evidence(
            data.records, probs, gpn_probs, labels, c.robot_ids, newest_share=share
        )
    return result


# Fewer held-out grasps of a robot than this say too little to trust a correction of it.
MIN_EVIDENCE_GRASPS = 30
# A model with a drift term corrects a robot as it is now, so its evidence is judged on each
# robot's newest held-out grasps, this share of them: over a drifting robot's whole life, its early
# grasps (when its error was small) outvote the late ones a correction acts on.
DRIFT_EVIDENCE_SHARE = 0.5


def noise_evidence(
    records: Sequence[EpisodeRecord],
    probabilities: np.ndarray,
    gpn_probabilities: np.ndarray,
    labels: np.ndarray,
    robot_ids: Sequence[str],
    *,
    newest_share: float = 1.0,
) -> dict[str, metrics.Interval]:
    """Per known robot with enough held-out grasps: Robust-Grasp's log-loss minus the GPN's on the
    commanded patch (the same model with the robot's error taken as none), paired, bootstrapped;
    on the robot's newest `newest_share` of them by the fleet clock."""
    robots = np.array([r.robot_id for r in records])
    times = np.array([r.time for r in records], float)
    out = {}
    for robot in robot_ids:
        rows = np.flatnonzero(robots == robot)
        rows = rows[np.argsort(times[rows], kind="stable")]
        rows = rows[len(rows) - int(round(len(rows) * newest_share)) :]
        if len(rows) >= MIN_EVIDENCE_GRASPS:
            out[robot] = metrics.paired_logloss_difference(
                probabilities[rows], gpn_probabilities[rows], labels[rows]
            )
    return out


def noise_recovery(
    records: Sequence[EpisodeRecord], noise: np.ndarray, spacing: float, side: int = 3
) -> dict[str, NoiseRecovery]:
    """Per robot with ground truth: NMN's distributions `noise` (N, K) against where grasps really
    went. The true candidate is the nearest on the model's own grid (the episode's `true_patch`
    is the paper's 3x3 one)."""
    offsets = candidate_offsets(spacing, side)
    rows: dict[str, list[int]] = defaultdict(list)
    for i, r in enumerate(records):
        if r.executed_u is not None and r.executed_v is not None:
            rows[r.robot_id].append(i)
    out = {}
    for robot, idx in rows.items():
        idx = np.array(idx)
        truth = np.array(
            [(records[i].executed_u - records[i].u, records[i].executed_v - records[i].v) for i in idx]
        )
        true_patch = nearest_candidate(truth, spacing, side)
        hits = noise[idx].argmax(1) == true_patch
        near = np.linalg.norm(truth - offsets[true_patch], axis=1) <= spacing / 3
        fitted = field_candidates(np.array([(records[i].u, records[i].v) for i in idx]), truth, spacing, side)
        out[robot] = NoiseRecovery(
            n=len(idx),
            top1=float(hits.mean()),
            well_defined_n=int(near.sum()),
            well_defined_top1=float(hits[near].mean()) if near.any() else float("nan"),
            predicted_shift_px=tuple(float(x) for x in (noise[idx] @ offsets).mean(0)),
            true_shift_px=tuple(float(x) for x in truth.mean(0)),
            mean_distribution=tuple(float(x) for x in noise[idx].mean(0)),
            well_defined_field_top1=float((fitted[near] == true_patch[near]).mean())
            if fitted is not None and near.any()
            else float("nan"),
        )
    return out


def field_candidates(
    pixels: np.ndarray, truth: np.ndarray, spacing: float, side: int = 3
) -> np.ndarray | None:
    """Per grasp, the candidate nearest to its robot's error at its pixel, that error taken as an
    affine field over the image (least squares of the true offsets on the commanded pixels, on
    these grasps): an approximation of what a miscalibration's offset, scale and rotation do,
    which leaves each grasp's own jitter untold; not exact under a tilted camera's perspective,
    so a noise model can beat it. (N, 2), (N, 2) -> (N,); None under 6 grasps."""
    if len(pixels) < 6:
        return None
    x = np.column_stack([pixels, np.ones(len(pixels))])
    coef, *_ = np.linalg.lstsq(x, truth, rcond=None)
    return nearest_candidate(x @ coef, spacing, side)
