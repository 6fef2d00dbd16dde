"""Learner speed: stage-2 training and scene inference, each beside the naive way, both backbones.

    .venv/bin/python bench/learner.py                       # about a minute
    .venv/bin/python bench/learner.py --resnet-patch 224 --steps 20 --episodes 4000

For each backbone it prints, in the same run:
  stage-2 training samples/s: the 9 candidate patches scored in one dense pass over their region,
      against cropping each of the 9 patches and running the backbone on each; and the ratio;
  scene inference: every patch window on a grid over a 128x128 scene at 18 angles, dense, against
      cropping each candidate and running the backbone on the batch of crops; and the ratio;
and, for the small backbone, end-to-end stage-1 and stage-2 training throughput with images
streamed from PNG files on disk, the time a full retraining on 28,000 episodes (5 + 25 epochs,
the paper's schedule) would take at that rate, and the peak memory.
"""

from __future__ import annotations

import argparse
import hashlib
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from learner.config import ModelConfig  # noqa: E402
from learner.data import EpisodeRecord  # noqa: E402
from learner.inference import GraspPolicy  # noqa: E402
from learner.networks import RobustGrasp, marginalize  # noqa: E402
from learner.patches import windows  # noqa: E402
from learner.train import TrainConfig, adam, train  # noqa: E402


def stage2_step(model: RobustGrasp, batch: dict, naive: bool, opt: torch.optim.Optimizer) -> None:
    c = model.config
    if naive:
        logits = torch.stack([model.gpn(w) for w in windows(batch["region"], c.patch_size, c.spacing)], 1)
    else:
        logits = model.gpn.candidates(batch["region"])
    noise = model.nmn(batch["scene"], batch["onehot"], batch["uv"]).exp()
    p = marginalize(torch.sigmoid(logits), noise, batch["bin"]).clamp(1e-6, 1 - 1e-6)
    loss = torch.nn.functional.binary_cross_entropy(p, batch["label"])
    opt.zero_grad()
    loss.backward()
    opt.step()


def stage2_setup(config: ModelConfig, batch_size: int) -> tuple[RobustGrasp, torch.optim.Optimizer, dict]:
    torch.manual_seed(0)
    model = RobustGrasp(config).train()
    opt = adam(model.parameters(), lr=1e-3)
    r = config.region_size
    batch = {
        "region": torch.randn(batch_size, 3, r, r), "scene": torch.randn(batch_size, 3, config.scene_size, config.scene_size),
        "onehot": model.robot_onehot(["r1"] * batch_size), "uv": torch.rand(batch_size, 2),
        "bin": torch.randint(0, 18, (batch_size,)), "label": torch.randint(0, 2, (batch_size,)).float(),
    }
    return model, opt, batch


def training_rates(config: ModelConfig, batch_size: int, steps: int, rounds: int) -> tuple[float, float, list[float]]:
    """Stage-2 samples/s dense and naive, timed in alternating rounds so that both ways see the
    same machine (a shared 2-core machine drifts by tens of percent within a minute): the medians
    of the rounds, and each round's ratio."""
    ways = {naive: stage2_setup(config, batch_size) for naive in (False, True)}
    for naive, (model, opt, batch) in ways.items():
        for _ in range(2):  # warm up: first steps allocate and pick kernels
            stage2_step(model, batch, naive, opt)
    per_round = max(1, steps // rounds)
    seconds: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(rounds):
        for naive, (model, opt, batch) in ways.items():
            t0 = time.perf_counter()
            for _ in range(per_round):
                stage2_step(model, batch, naive, opt)
            seconds[naive].append((time.perf_counter() - t0) / per_round)
    dense, naive = (batch_size / statistics.median(seconds[k]) for k in (False, True))
    return dense, naive, [n / d for d, n in zip(seconds[False], seconds[True])]


@torch.no_grad()
def inference_times(config: ModelConfig, repeats: int) -> tuple[float, float, int]:
    model = RobustGrasp(config).eval()
    policy = GraspPolicy(model, grid_step=max(4, config.spacing // 2))
    rgb = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    policy.score(rgb)
    t0 = time.perf_counter()
    for _ in range(repeats):
        centres, scores = policy.score(rgb)
    dense = (time.perf_counter() - t0) / repeats
    from learner.data import to_tensor
    from learner.patches import crop

    t0 = time.perf_counter()
    for _ in range(repeats):
        crops = torch.stack([to_tensor(crop(rgb, u, v, config.patch_size)) for u, v in centres])
        torch.sigmoid(model.gpn(crops))
    naive = (time.perf_counter() - t0) / repeats
    return dense, naive, len(centres)


def write_episodes(folder: Path, n: int, size: int = 128) -> list[EpisodeRecord]:
    rng = np.random.default_rng(0)
    records = []
    for i in range(n):
        img = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
        ok, png = cv2.imencode(".png", img)
        data = png.tobytes()
        sha = hashlib.sha256(data).hexdigest()
        path = folder / sha[:2] / sha
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        records.append(EpisodeRecord(f"e{i}", f"r{i % 4}", f"h{i % 3}", sha, size, size, float(rng.uniform(0, size)), float(rng.uniform(0, size)), int(rng.integers(18)), bool(rng.random() < 0.3)))
    return records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20, help="training steps timed per way and backbone (ResNet-18: a quarter)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds the timed steps are split into")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--small-patch", type=int, default=32, help="small backbone patch side (a multiple of 8, at least 24)")
    ap.add_argument("--resnet-patch", type=int, default=64, help="ResNet-18 patch side (the paper: 224)")
    ap.add_argument("--episodes", type=int, default=1500, help="episodes on disk for the end-to-end run")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device cpu")
    configs = {
        f"small@{args.small_patch}": ModelConfig(backbone="small", patch_size=args.small_patch, robot_ids=["r1", "r2"]),
        f"resnet18@{args.resnet_patch}": ModelConfig(backbone="resnet18", patch_size=args.resnet_patch, spacing=32, scene_size=64, robot_ids=["r1", "r2"]),
    }
    for name, config in configs.items():
        bs = args.batch_size if config.backbone == "small" else max(4, args.batch_size // 8)
        steps = args.steps if config.backbone == "small" else max(2, args.steps // 4)
        fast, naive, ratios = training_rates(config, bs, steps, rounds=min(args.rounds, steps))
        print(f"{name:14s} stage-2 training: {fast:8.0f} samples/s dense, {naive:8.0f} naive (9 crops), ratio {fast / naive:.2f} (rounds {min(ratios):.2f}-{max(ratios):.2f})")
        dense_s, naive_s, n = inference_times(config, repeats=3 if config.backbone == "small" else 1)
        print(f"{name:14s} scene inference ({n} patches x 18 angles): {1000 * dense_s:7.1f} ms dense, {1000 * naive_s:7.1f} ms naive (crops), ratio {naive_s / dense_s:.2f}")

    with tempfile.TemporaryDirectory(prefix="fleet-bench-learner-") as tmp:
        records = write_episodes(Path(tmp), args.episodes)
        rates: dict[str, float] = {}

        def progress(stage: str, epoch: int, epochs: int, loss: float, rate: float) -> None:
            rates[stage.split(" ")[0] + " " + stage.split(" ")[1]] = rate

        train(records, Path(tmp), ModelConfig(patch_size=args.small_patch), TrainConfig(stage1_epochs=1, stage2_epochs=1, workers=args.workers, batch_size=args.batch_size), progress)
    s1, s2 = rates["stage 1"], rates["stage 2"]
    full = 28_000 * (5 / s1 + 25 / s2)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"end to end from PNG files ({args.workers} loader workers): stage 1 {s1:.0f} samples/s, stage 2 {s2:.0f} samples/s")
    print(f"projected full retraining on 28,000 episodes (5 + 25 epochs): {full / 60:.1f} min; peak RSS {peak:.0f} MB (trainer + loaders)")


if __name__ == "__main__":
    main()
