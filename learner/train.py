"""Two-stage training (the paper's section 3.4), and the Patch-Grasp baseline.

Stage 1: GPN alone on the noisy patch (binary cross-entropy on the bin that was tried).
Stage 2: GPN and NMN jointly through the marginalization. Without stage 1, NMN collapses onto
one patch whatever its input. Patch-Grasp is stage 1 alone, run for as many epochs in all.

Cross-fitted (`TrainConfig.crossfit_folds`): the NMN warms up on scores from GPNs that never saw
the scored robot's grasps, and the GPN's own stage 1 then trains on the patches that NMN says
were executed, so that no robot's error is learnt by the GPN as part of what a grasp looks like.
With `crossfit_rounds` > 1 the fold GPNs are trained again, on the patches that warmed-up NMN names,
and the NMN warms up once more on their scores.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from learner import distributed
from learner.config import ModelConfig
from learner.data import CropCache, EpisodeRecord
from learner.networks import PATCHES_PER_PASS, GraspPredictionNetwork, RobustGrasp, marginalize

# The NMN's parameters that belong to one robot each (its one-hot's outputs): trained at their own
# learning rate in stage 2, and alone in calibration (learner/calibrate.py).
ROBOT_OWN = ("robot_skip", "robot_drift", "robot_field")

# progress(stage, epoch, epochs, loss, samples_per_second)
Progress = Callable[[str, int, int, float, float], None]


@dataclass(kw_only=True)
class TrainConfig:
    # Epochs of GPN alone (the paper: 5).
    stage1_epochs: int = 5
    # Epochs of GPN and NMN jointly (the paper: 25).
    stage2_epochs: int = 25
    # Samples per optimizer step (under torchrun, the global batch: each rank takes its share).
    batch_size: int = 64
    lr: float = 1e-3
    # Stage 2 learning rate of the GPN, relative to `lr`. Lower, so that the GPN stays close to
    # what stage 1 learnt while the NMN finds each robot's error; at the full rate the two drift
    # together to an equally good fit in which the GPN itself is shifted.
    stage2_gpn_lr_scale: float = 0.1
    # Share of stage 2, at its start, in which the GPN is held fixed and only the NMN learns, so
    # that the NMN is anchored to stage 1's GPN before the two adapt together.
    stage2_nmn_warmup: float = 0.5
    # Stage 2 learning rates of the NMN's shared layers and of its per-robot logits, relative to
    # `lr`. Pooled over robots, stage 1's noisy patch is already the best patch, so shared layers
    # that learn fast saturate the softmax on it before each robot's own error is found.
    stage2_nmn_shared_lr_scale: float = 0.1
    stage2_nmn_robot_lr_scale: float = 50.0
    # Augmentation of the patches in both stages (learner/augment.py): patches turned by 180
    # degrees (the same grasp).
    turn: bool = True
    # Augmentation: colour jitter of the patches.
    colour: bool = True
    # Twice this many threads (at least one) decode the images into the crop cache, each image
    # once per run.
    workers: int = 2
    # Seed of the initial weights, the order of the samples and the augmentation.
    seed: int = 0
    # cpu, or cuda (one GPU per process under torchrun).
    device: str = "cpu"
    # Train the Patch-Grasp baseline instead: the GPN alone for stage1 + stage2 epochs, no NMN.
    patch_only: bool = False
    # Folds of robots for the NMN's warm-up; 0: the paper's order. With k folds, each fold's
    # episodes are scored by a GPN trained (as in stage 1) on the other folds' robots alone; the NMN
    # warms up on those scores, and only then is the GPN's stage 1 run, on the patches the NMN
    # gives each grasp. Why: a GPN that sees a robot's grasps at their commanded patches can learn
    # that robot's error as part of what a good grasp looks like (where no accurate robot shares its
    # home and its images tell it apart), and then leaves its NMN no error to explain. A robot is
    # best judged by GPNs of most other robots: as many folds as robots, one robot out at a time
    # (more folds than robots are cut to that; a model of one robot is trained in the paper's
    # order). Costs k - 1 more stage 1s in epochs over the data.
    crossfit_folds: int = 0
    # Rounds of the fold GPNs (with crossfit_folds). In each after the first, every fold's GPN
    # trains on the other folds' grasps at the patches the NMN, warmed up on the round before,
    # says were executed, and the NMN warms up again on its scores. Why: a fold GPN trained on the
    # other robots' commanded patches learns part of their mean error as what a good grasp looks
    # like, and the left-out robot's NMN is pushed against it (an accurate robot given a shift
    # opposite the fleet's). Each round costs the folds' stage 1s once more.
    crossfit_rounds: int = 1

    def __post_init__(self) -> None:
        if self.crossfit_folds < 0 or self.crossfit_folds == 1:
            raise ValueError(f"crossfit_folds must be 0 (off) or at least 2, not {self.crossfit_folds}")
        if self.crossfit_rounds < 1 or (self.crossfit_rounds > 1 and not self.crossfit_folds):
            raise ValueError(
                f"crossfit_rounds must be at least 1, and above 1 only with crossfit_folds, "
                f"not {self.crossfit_rounds}"
            )
        if self.crossfit_folds and (self.stage2_nmn_warmup <= 0 or self.stage2_epochs < 1):
            raise ValueError(
                "crossfit_folds needs the NMN's warm-up: stage2_epochs >= 1 and stage2_nmn_warmup > 0"
            )


def robot_onehot(robot: torch.Tensor, n_robots: int, dropout: float = 0.0) -> torch.Tensor:
    """One-hot of robot indices; index -1 (unknown) and dropped-out rows are all zeros."""
    known = robot >= 0
    if dropout > 0:
        known = known & (torch.rand(robot.shape, device=robot.device) >= dropout)
    out = torch.zeros(robot.shape[0], n_robots, device=robot.device)
    rows = torch.nonzero(known).flatten()
    out[rows, robot[rows]] = 1.0
    return out


def _batches(n: int, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    order = rng.permutation(n)
    return [order[i : i + batch_size] for i in range(0, n, batch_size)]


def train(
    records: Sequence[EpisodeRecord],
    blob_root: Path,
    model_config: ModelConfig,
    config: TrainConfig,
    progress: Progress | None = None,
    *,
    cache_dir: Path | None = None,
) -> tuple[RobustGrasp, dict[str, list[float]]]:
    """Train Robust-Grasp (or Patch-Grasp) on `records`; returns the model and its loss curves.

    Images are decoded once into a crop cache under `cache_dir` (a temporary folder by default).
    """
    with tempfile.TemporaryDirectory(prefix="fleet-crops-", dir=cache_dir) as tmp:
        if not model_config.robot_ids:
            model_config.robot_ids = sorted({r.robot_id for r in records})
        if model_config.drift and model_config.drift_span_s <= 0:
            set_drift_clock(model_config, records)
        cache = CropCache(records, blob_root, model_config, Path(tmp), threads=max(1, config.workers * 2))
        return train_on_cache(cache, config, progress)


def set_drift_clock(model_config: ModelConfig, records: Sequence[EpisodeRecord]) -> None:
    """Age zero in the middle of `records`' times, one unit of age their span (ModelConfig.age)."""
    times = [r.time for r in records]
    model_config.drift_origin = (max(times) + min(times)) / 2
    model_config.drift_span_s = max(max(times) - min(times), 1.0)


class _Stage1Loss(nn.Module):
    """Stage 1 as a module (so DistributedDataParallel can wrap it): the GPN on one patch per grasp
    (the noisy patch, or the one the NMN picked)."""

    def __init__(self, gpn: nn.Module) -> None:
        super().__init__()
        self.gpn = gpn
        self.bce = nn.BCEWithLogitsLoss()

    def forward(self, patch: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        return self.bce(self.gpn(patch), labels)


class _Stage2Loss(nn.Module):
    """Stage 2 as a module: the marginalized success probability against the label."""

    def __init__(self, model: RobustGrasp, device: str) -> None:
        super().__init__()
        self.model = model
        self.device = device

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return stage2_loss(self.model, batch, self.device, dropout=self.model.config.robot_dropout)


def adam(params: Any, **kwargs: Any) -> torch.optim.Adam:
    """Adam as one fused kernel over all parameters: a third of the time of the per-tensor loop on
    CPU for a model of many small tensors (0.4 ms against 1.2 ms per step here)."""
    return torch.optim.Adam(params, fused=True, **kwargs)


def initial_model(model_config: ModelConfig, seed: int) -> RobustGrasp:
    """The network a training of this seed starts from (it seeds torch's generator for the rest of
    the run): what the training is judged against, so that what a ranking owes to the untrained
    network's own preferences is not counted as learnt."""
    torch.manual_seed(seed)
    return RobustGrasp(model_config)


def _streams(seed: int, rank: int, world: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(augmentation, order) random streams. Under torchrun: the same order of samples on every
    rank, augmentation from each rank's own stream. Alone: one stream for both, as it always was
    (seeded runs reproduce exactly)."""
    rng = np.random.default_rng(seed) if world == 1 else np.random.default_rng([seed, rank])
    return rng, rng if world == 1 else np.random.default_rng(seed)


def train_on_cache(
    cache: CropCache, config: TrainConfig, progress: Progress | None = None
) -> tuple[RobustGrasp, dict[str, list[float]]]:
    """Both stages on the crop cache. Under torchrun each rank takes its share of every batch."""
    model = initial_model(cache.config, config.seed).to(config.device)
    rank, world = distributed.rank_and_size()
    rng, order_rng = _streams(config.seed, rank, world)
    curves: dict[str, list[float]] = {"stage1": [], "stage2": []}
    everything = np.arange(len(cache))
    streams = (rng, order_rng)
    if config.patch_only:
        epochs = config.stage1_epochs + config.stage2_epochs
        curves["stage1"] = _stage1(
            model.gpn, cache, everything, epochs, config, streams, progress, "Patch-Grasp"
        )
        return model, curves
    folds = robot_fold_count(cache, config.crossfit_folds)
    if not folds:
        curves["stage1"] = _stage1(
            model.gpn, cache, everything, config.stage1_epochs, config, streams, progress, "stage 1 (GPN)"
        )
    step2 = distributed.wrap(_Stage2Loss(model, config.device))
    opt = adam(
        [
            {"params": model.gpn.parameters(), "lr": config.lr * config.stage2_gpn_lr_scale},
            {
                "params": [p for n, p in model.nmn.named_parameters() if not n.startswith(ROBOT_OWN)],
                "lr": config.lr * config.stage2_nmn_shared_lr_scale,
            },
            {
                "params": [p for n, p in model.nmn.named_parameters() if n.startswith(ROBOT_OWN)],
                "lr": config.lr * config.stage2_nmn_robot_lr_scale,
            },
        ]
    )

    def epoch_of_stage2(epoch: int, frozen: nn.Module | None, label: str = "") -> None:
        """One epoch of stage 2: the NMN alone on fixed GPN scores (`frozen`), or both networks."""
        opt.param_groups[0]["lr"] = 0.0 if frozen is not None else config.lr * config.stage2_gpn_lr_scale
        model.train()
        total, n, t0 = 0.0, 0, time.perf_counter()
        for rows in _batches(len(cache), config.batch_size, order_rng):
            if frozen is not None:
                batch = cache.batch(rows[rank::world], patches=None)
                loss = frozen(batch)
            else:
                batch = cache.batch(rows[rank::world], turn=config.turn, colour=config.colour, rng=rng)
                loss = step2(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(batch["label"])
            n += len(batch["label"])
        total, n = distributed.total(total, n)
        curves["stage2"].append(total / max(n, 1))
        if progress:
            progress(
                f"stage 2 (NMN, GPN fixed{label})" if frozen is not None else "stage 2 (GPN+NMN)",
                epoch + 1,
                config.stage2_epochs,
                total / max(n, 1),
                n / (time.perf_counter() - t0),
            )

    warmup = round(config.stage2_nmn_warmup * config.stage2_epochs)
    warmup = max(warmup, 1) if folds else warmup  # cross-fitting is the warm-up's scores
    if warmup:
        # The GPN is held fixed while the NMN warms up: score every candidate once, rather than in
        # every epoch (the 9 patches are most of stage 2's work).
        scores = (
            crossfit_probabilities(cache, config, folds, progress)
            if folds
            else gpn_probabilities(model.gpn, cache, config.device)
        )
        frozen = distributed.wrap(_NoiseLoss(model, scores, config.device))
        for epoch in range(warmup):
            epoch_of_stage2(epoch, frozen)
    for round_ in range(2, (config.crossfit_rounds if folds else 1) + 1):
        picks = nmn_probabilities(model, cache, config.device)
        scores = crossfit_probabilities(cache, config, folds, progress, picks=picks, round_=round_)
        frozen = distributed.wrap(_NoiseLoss(model, scores, config.device))
        for epoch in range(warmup):
            epoch_of_stage2(epoch, frozen, f", round {round_}")
    if folds:
        picks = nmn_probabilities(model, cache, config.device)
        curves["stage1"] = _stage1(
            model.gpn,
            cache,
            everything,
            config.stage1_epochs,
            config,
            streams,
            progress,
            "stage 1 (GPN on the NMN's patches)",
            picks=picks,
        )
    for epoch in range(warmup, config.stage2_epochs):
        epoch_of_stage2(epoch, None)
    return model, curves


def _stage1(
    gpn: nn.Module,
    cache: CropCache,
    rows: np.ndarray,
    epochs: int,
    config: TrainConfig,
    streams: tuple[np.random.Generator, np.random.Generator],
    progress: Progress | None,
    stage: str,
    *,
    picks: torch.Tensor | None = None,
) -> list[float]:
    """`epochs` of the GPN alone on one patch per grasp of the cache's `rows`: the commanded patch,
    or one drawn each epoch from `picks` (N, K), a distribution over every grasp's candidates.
    `streams`: (augmentation, order) random streams. Returns each epoch's loss."""
    rank, world = distributed.rank_and_size()
    rng, order_rng = streams
    step = distributed.wrap(_Stage1Loss(gpn))
    opt = adam(gpn.parameters(), lr=config.lr)
    curve = []
    for epoch in range(epochs):
        gpn.train()
        pick = None if picks is None else _draw(picks, rng)
        total, n, t0 = 0.0, 0, time.perf_counter()
        for batch_rows in _batches(len(rows), config.batch_size, order_rng):
            mine = rows[batch_rows[rank::world]]
            batch = cache.batch(
                mine,
                patches="commanded" if pick is None else "picked",
                pick=pick,
                turn=config.turn,
                colour=config.colour,
                rng=rng,
            )
            loss = step(batch["patches"].to(config.device), batch["label"].to(config.device))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(mine)
            n += len(mine)
        total, n = distributed.total(total, n)
        curve.append(total / max(n, 1))
        if progress:
            progress(stage, epoch + 1, epochs, total / max(n, 1), n / (time.perf_counter() - t0))
    return curve


def _draw(probabilities: torch.Tensor, rng: np.random.Generator) -> np.ndarray:
    """One candidate per row, drawn from each row's distribution."""
    cumulative = probabilities.double().cumsum(1).numpy()
    u = rng.random(len(cumulative)) * cumulative[:, -1]
    return np.minimum((cumulative < u[:, None]).sum(1), cumulative.shape[1] - 1)


# Tag of the cross-fitted GPNs' random streams, so that they are none of a seed's other streams.
CROSSFIT_STREAM = 0xC0F


def robot_folds(cache: CropCache, folds: int) -> np.ndarray:
    """Each episode's fold: its robot's, the robots (by id, in sorted order) dealt to `folds` folds
    in turn. Robots unknown to the model count by their ids like the others."""
    _, robot = np.unique([r.robot_id for r in cache.records], return_inverse=True)
    return robot.reshape(-1) % folds


def robot_fold_count(cache: CropCache, wanted: int) -> int:
    """Folds that cross-fitting uses: `wanted`, at most one per robot; 0 (the paper's order) where
    it is off or the cache has a single robot, which no other robot's GPN could score."""
    robots = len({r.robot_id for r in cache.records})
    if wanted and robots < 2:
        warnings.warn(f"crossfit_folds={wanted} with one robot: trained in the paper's order", stacklevel=3)
        return 0
    return min(wanted, robots)


def crossfit_probabilities(
    cache: CropCache,
    config: TrainConfig,
    folds: int,
    progress: Progress | None = None,
    *,
    picks: torch.Tensor | None = None,
    round_: int = 1,
) -> torch.Tensor:
    """(N, K): every episode's candidates scored by a GPN trained, as in stage 1, on the robots of
    the other folds alone (robot_folds): at their commanded patches, or at patches drawn from
    `picks` (N, K), the NMN's distribution over each grasp's candidates (round 2 on). Each fold's
    GPN has its own seeded streams, per round; torch's global stream is the same after as before,
    so the rest of the training does not depend on the folds."""
    fold = robot_folds(cache, folds)
    rank, world = distributed.rank_and_size()
    out = torch.zeros(len(cache), cache.config.candidates)
    device = torch.device(config.device)
    forked = (
        [device.index if device.index is not None else torch.cuda.current_device()]
        if device.type == "cuda"
        else []
    )
    with torch.random.fork_rng(devices=forked):
        for f in range(folds):
            torch_seed, streams = _fold_streams(config.seed, f, rank, world, round_)
            torch.manual_seed(torch_seed)
            gpn = GraspPredictionNetwork(cache.config).to(config.device)
            stage = f"stage 1 (GPN of fold {f + 1} of {folds}{f', round {round_}' if round_ > 1 else ''})"
            others = np.flatnonzero(fold != f)
            _stage1(gpn, cache, others, config.stage1_epochs, config, streams, progress, stage, picks=picks)
            mine = np.flatnonzero(fold == f)
            out[mine] = gpn_probabilities(gpn, cache, config.device, rows=mine)
    return out


def _fold_streams(
    seed: int, fold: int, rank: int, world: int, round_: int = 1
) -> tuple[int, tuple[np.random.Generator, np.random.Generator]]:
    """A fold GPN's torch seed and its (augmentation, order) streams, as `_streams` lays them out,
    all spawned from the seed, CROSSFIT_STREAM, the fold and (after the first) the round."""
    entropy = [seed, CROSSFIT_STREAM, fold] + ([round_] if round_ > 1 else [])
    torch_part, order_part, *rank_parts = np.random.SeedSequence(entropy).spawn(2 + world)
    order = np.random.default_rng(order_part)
    rng = order if world == 1 else np.random.default_rng(rank_parts[rank])
    return int(torch_part.generate_state(1)[0]), (rng, order)


@torch.no_grad()
def gpn_probabilities(
    gpn: nn.Module, cache: CropCache, device: str, rows: np.ndarray | None = None
) -> torch.Tensor:
    """(len(rows), K): the GPN's success probability of the candidates of the cache's `rows` (all
    by default), in the order given, in eval mode."""
    rows = np.arange(len(cache)) if rows is None else np.asarray(rows)
    order = np.argsort(rows, kind="stable")
    batch_size = max(1, PATCHES_PER_PASS // cache.config.candidates)
    was_training = gpn.training
    gpn.eval()
    out = torch.zeros(len(rows), cache.config.candidates)
    for start in range(0, len(rows), batch_size):
        part = order[start : start + batch_size]
        out[part] = torch.sigmoid(gpn.candidates(cache.batch(rows[part])["patches"].to(device))).cpu()
    gpn.train(was_training)
    return out


@torch.no_grad()
def nmn_probabilities(model: RobustGrasp, cache: CropCache, device: str) -> torch.Tensor:
    """(N, K): the NMN's distribution over every episode's candidates, in eval mode."""
    was_training = model.nmn.training
    model.nmn.eval()
    out = torch.zeros(len(cache), cache.config.candidates)
    for start in range(0, len(cache), PATCHES_PER_PASS):
        rows = np.arange(start, min(start + PATCHES_PER_PASS, len(cache)))
        batch = cache.batch(rows, patches=None)
        onehot = robot_onehot(batch["robot"].to(device), len(model.config.robot_ids))
        out[rows] = (
            model.nmn(batch["scene"].to(device), onehot, batch["uv"].to(device), batch["age"].to(device))
            .exp()
            .cpu()
        )
    model.nmn.train(was_training)
    return out


class _NoiseLoss(nn.Module):
    """Stage 2 while the GPN is held fixed: the marginalization over precomputed GPN probabilities."""

    def __init__(self, model: RobustGrasp, probabilities: torch.Tensor, device: str) -> None:
        super().__init__()
        self.nmn = model.nmn
        self.n_robots = len(model.config.robot_ids)
        self.dropout = model.config.robot_dropout
        self.probabilities = probabilities
        self.device = device

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        onehot = robot_onehot(batch["robot"].to(self.device), self.n_robots, self.dropout)
        noise = self.nmn(
            batch["scene"].to(self.device), onehot, batch["uv"].to(self.device), batch["age"].to(self.device)
        ).exp()
        p = marginalize(self.probabilities[batch["rows"]].to(self.device), noise).clamp(1e-6, 1 - 1e-6)
        return nn.functional.binary_cross_entropy(p, batch["label"].to(self.device))


def stage2_loss(
    model: RobustGrasp, batch: dict[str, torch.Tensor], device: str, dropout: float = 0.0
) -> torch.Tensor:
    """Binary cross-entropy of the marginalized success probability against the label."""
    onehot = robot_onehot(batch["robot"].to(device), len(model.config.robot_ids), dropout)
    patch_probs = torch.sigmoid(model.gpn.candidates(batch["patches"].to(device)))
    noise = model.nmn(
        batch["scene"].to(device), onehot, batch["uv"].to(device), batch["age"].to(device)
    ).exp()
    p = marginalize(patch_probs, noise).clamp(1e-6, 1 - 1e-6)
    return nn.functional.binary_cross_entropy(p, batch["label"].to(device))
