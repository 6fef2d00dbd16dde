"""Learner speed: training and scene inference for both backbones, each beside the slower way.

    .venv/bin/python bench/learner.py                       # about a minute
    .venv/bin/python bench/learner.py --resnet-patch 224 --steps 20 --episodes 4000

For each backbone it prints, in the same run:
  stage-2 samples/s while the NMN warms up on precomputed GPN scores, against the joint step that
      scores all 9 candidate patches through the GPN (what the warm-up would cost without the
      precompute), and the ratio;
  scene inference: every (point, angle) on a 4-pixel grid over a detected object, 18 angles, in
      batches of canonical patches, against one patch at a time; a scene of the simulator's size
      at the planner's patches per GPN pass, against 2,048 a pass; and the GPN judging each patch
      both ways round (the patch and its half turn), against one way round; and an episode's
      patches prepared and a scene scored with the parallax channel and with floor patches,
      against plain RGB-D; five models judged on the same episodes, each cutting its own crops,
      against an Evaluator cutting them once, and a patch-only judgement against Robust-Grasp's;
and, for the small backbone, end-to-end stage-1 and stage-2 throughput with images streamed from
PNG files on disk, the time a retraining on 28,000 episodes would take at those rates (5 + 25
epochs, the paper's schedule, half of stage 2 as the NMN's warm-up), and the peak memory.
"""

from __future__ import annotations

import argparse
import dataclasses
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

# Run as `python bench/learner.py`, this file's folder comes first on the path, and the file's own
# name would hide the learner package it measures: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import learner.evaluate as evaluate_module
from learner.config import ModelConfig
from learner.data import EpisodeRecord, to_batch
from learner.evaluate import Evaluator, evaluate
from learner.grasp_image import GraspImage
from learner.inference import GraspPlanner
from learner.networks import PATCHES_PER_PASS, RobustGrasp, marginalize
from learner.patches import canonical_patch
from learner.train import TrainConfig, adam, train


def stage2_step(model: RobustGrasp, batch: dict, warm_up: bool, opt: torch.optim.Optimizer) -> None:
    if warm_up:
        probs = batch["probabilities"]
    else:
        probs = torch.sigmoid(model.gpn.candidates(batch["patches"]))
    noise = model.nmn(batch["scene"], batch["onehot"], batch["uv"]).exp()
    p = marginalize(probs, noise).clamp(1e-6, 1 - 1e-6)
    loss = torch.nn.functional.binary_cross_entropy(p, batch["label"])
    opt.zero_grad()
    loss.backward()
    opt.step()


def stage2_setup(config: ModelConfig, batch_size: int) -> tuple[RobustGrasp, torch.optim.Optimizer, dict]:
    torch.manual_seed(0)
    model = RobustGrasp(config).train()
    opt = adam(model.parameters(), lr=1e-3)
    p = config.patch_size
    batch = {
        "patches": torch.randn(batch_size, 9, 3, p, p),
        "probabilities": torch.rand(batch_size, 9),
        "scene": torch.randn(batch_size, 3, config.scene_size, config.scene_size),
        "onehot": model.robot_onehot(["r1"] * batch_size),
        "uv": torch.rand(batch_size, 2),
        "label": torch.randint(0, 2, (batch_size,)).float(),
    }
    return model, opt, batch


def training_rates(
    config: ModelConfig, batch_size: int, steps: int, rounds: int
) -> tuple[float, float, list[float]]:
    """Stage-2 samples/s warming up and joint, timed in alternating rounds so that both see the
    same machine (a shared 2-core machine drifts by tens of percent within a minute): the medians
    of the rounds, and each round's ratio."""
    ways = {warm: stage2_setup(config, batch_size) for warm in (True, False)}
    for warm, (model, opt, batch) in ways.items():
        for _ in range(2):  # warm up the kernels: first steps allocate and pick them
            stage2_step(model, batch, warm, opt)
    per_round = max(1, steps // rounds)
    seconds: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(rounds):
        for warm, (model, opt, batch) in ways.items():
            t0 = time.perf_counter()
            for _ in range(per_round):
                stage2_step(model, batch, warm, opt)
            seconds[warm].append((time.perf_counter() - t0) / per_round)
    warm, joint = (batch_size / statistics.median(seconds[k]) for k in (True, False))
    return warm, joint, [j / w for w, j in zip(seconds[True], seconds[False], strict=True)]


@torch.no_grad()
def inference_times(config: ModelConfig, repeats: int) -> tuple[float, float, int]:
    """Seconds per scene batched and one patch at a time, and the patches scored."""
    model = RobustGrasp(config).eval()
    policy = GraspPlanner(model, grid_step=4)
    rgb = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    boxes = [(40.0, 40.0, 80.0, 80.0)]  # a 40-pixel object: about 100 points x 18 angles
    policy.score(rgb, boxes)
    t0 = time.perf_counter()
    for _ in range(repeats):
        centres, _ = policy.score(rgb, boxes)
    batched = (time.perf_counter() - t0) / repeats
    t0 = time.perf_counter()
    for u, v in centres:
        for b in range(18):
            model.gpn(to_batch(canonical_patch(rgb, u, v, -90.0 + 10 * b, config.patch_size)[None]))
    one_by_one = time.perf_counter() - t0
    return batched, one_by_one, len(centres) * 18


@torch.no_grad()
def depth_cost(config: ModelConfig, repeats: int) -> tuple[float, float]:
    """Seconds to score one scene (cut every canonical patch and judge it) from RGB, and from RGB
    and depth (a fourth channel: the depth image cut the same way and coded, learner/patches.py)."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    depth = rng.uniform(0.7, 0.9, (128, 128)).astype(np.float32)
    boxes = [(40.0, 40.0, 80.0, 80.0)]
    times = []
    for with_depth in (False, True):
        policy = GraspPlanner(RobustGrasp(dataclasses.replace(config, depth=with_depth)).eval())
        policy.score(rgb, boxes, depth)
        t0 = time.perf_counter()
        for _ in range(repeats):
            policy.score(rgb, boxes, depth)
        times.append((time.perf_counter() - t0) / repeats)
    return times[0], times[1]


def tilted_floor(size: int) -> np.ndarray:
    """Depth (metres) of a floor under a camera 0.9 m up tilted 15 degrees (a 30-degree field of
    view), with a box 10 cm tall in the middle: the floor fit and the warp have their real work."""
    f, tilt = size / 2 / np.tan(np.radians(15)), np.radians(15)
    vv = np.mgrid[0:size, 0:size][0] + 0.5
    inverse = (np.cos(tilt) + np.sin(tilt) * (vv - size / 2) / f) / 0.9  # the floor's, n . X = H
    depth = (1 / inverse).astype(np.float32)
    box = slice(size * 50 // 128, size * 70 // 128)
    depth[box, box] *= 1 - 0.1 / 0.9  # the box's top
    return depth


def floor_frame_cost(config: ModelConfig, repeats: int) -> dict[str, tuple[float, float]]:
    """Seconds to prepare one episode for training (the image and its 9 candidate patches) and to
    score one scene, from RGB and depth, with the parallax channel, and with floor patches
    (learner/floor_frame.py), on the `tilted_floor`."""
    rgb = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    depth = tilted_floor(128)
    boxes = [(40.0, 40.0, 80.0, 80.0)]
    options = {
        "RGB-D": {},
        "parallax channel": {"parallax_channel": True, "camera_fov_deg": 30.0},
        "floor patches": {"floor_patches": True, "camera_fov_deg": 30.0},
    }
    out = {}
    for name, extra in options.items():
        c = dataclasses.replace(config, depth=True, **extra)
        policy = GraspPlanner(RobustGrasp(c).eval())
        policy.score(rgb, boxes, depth)
        t0 = time.perf_counter()
        for _ in range(repeats):
            policy.score(rgb, boxes, depth)
        scene = (time.perf_counter() - t0) / repeats
        t0 = time.perf_counter()
        for _ in range(20 * repeats):
            GraspImage.of(rgb, depth, c).candidates(60.0, 60.0, 30.0)
        out[name] = ((time.perf_counter() - t0) / (20 * repeats), scene)
    return out


def both_ways_cost(config: ModelConfig, repeats: int) -> tuple[float, float]:
    """Seconds for one scene's canonical patches through the GPN one way round (as training
    sees them) and both ways (as it judges: the patch and its half turn, learner/networks.py)."""
    gpn = RobustGrasp(config).gpn.eval()
    rgb = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    patches = to_batch(
        np.stack(
            [
                canonical_patch(rgb, u, u, -90.0 + 10 * b, config.patch_size)
                for u in range(40, 80, 4)
                for b in range(18)
            ]
        )
    )
    times = {}
    with torch.no_grad():
        for name, run in (("one way", gpn.one_way), ("both ways", gpn)):
            run(patches)
            t0 = time.perf_counter()
            for _ in range(repeats):
                run(patches)
            times[name] = (time.perf_counter() - t0) / repeats
    return times["one way"], times["both ways"]


@torch.no_grad()
def pass_size_cost(config: ModelConfig, repeats: int, baseline: int = 2048) -> tuple[float, float, int]:
    """Seconds to score a scene as large as the simulator's (224 pixels, an object of 48: about
    2,600 canonical patches) at the planner's patches per GPN pass and at `baseline` per pass,
    and the patches scored."""
    model = RobustGrasp(config).eval()
    rgb = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)
    boxes = [(80.0, 80.0, 128.0, 128.0)]
    times = []
    for size in (PATCHES_PER_PASS, baseline):
        policy = GraspPlanner(model, grid_step=4, batch_size=size)
        centres, _ = policy.score(rgb, boxes)
        t0 = time.perf_counter()
        for _ in range(repeats):
            policy.score(rgb, boxes)
        times.append((time.perf_counter() - t0) / repeats)
    return times[0], times[1], len(centres) * 18


def evaluation_cost(config: ModelConfig, episodes: int, models: int = 5) -> dict[str, float]:
    """Seconds to judge `models` models of one kind of patch on the same held-out episodes (as the
    paper experiment judges five on each set; 128-px images, the simulator's): each cutting its
    own crops (`evaluate`), against one Evaluator cutting them once; and one patch-only judgement
    (the GPN on the commanded patch) against Robust-Grasp's (all 9 candidates), and Robust-Grasp's
    at 256 episodes a pass (2,304 patches) instead of PATCHES_PER_PASS."""
    with tempfile.TemporaryDirectory(prefix="fleet-bench-eval-") as tmp:
        records = write_episodes(Path(tmp), episodes, depth=config.depth)
        nets = [RobustGrasp(dataclasses.replace(config, robot_ids=[f"r{i}"])) for i in range(models)]
        out = {}
        t0 = time.perf_counter()
        for net in nets:
            evaluate(net, records, Path(tmp))
        out["each its own crops"] = time.perf_counter() - t0
        with Evaluator(Path(tmp)) as judge:
            t0 = time.perf_counter()
            for net in nets:
                judge(net, records)
            out["crops cut once"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            judge(nets[0], records)
            out["robust, crops cut"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            judge(nets[0], records, patch_only=True)
            out["patch-only, crops cut"] = time.perf_counter() - t0
            evaluate_module.PATCHES_PER_PASS = 256 * config.candidates
            try:
                t0 = time.perf_counter()
                judge(nets[0], records)
                out["robust, 256 episodes a pass"] = time.perf_counter() - t0
            finally:
                evaluate_module.PATCHES_PER_PASS = PATCHES_PER_PASS
    return out


def write_blob(folder: Path, image: np.ndarray) -> str:
    """The image as a PNG blob in the store's layout; its sha256."""
    data = cv2.imencode(".png", image)[1].tobytes()
    sha = hashlib.sha256(data).hexdigest()
    path = folder / sha[:2] / sha
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return sha


def write_episodes(folder: Path, n: int, size: int = 128, depth: bool = False) -> list[EpisodeRecord]:
    """Episodes of random images (with the `tilted_floor`'s depth image, in millimetres, if asked)."""
    rng = np.random.default_rng(0)
    depth_sha = write_blob(folder, (1000 * tilted_floor(size)).astype(np.uint16)) if depth else None
    records = []
    for i in range(n):
        sha = write_blob(folder, rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
        records.append(
            EpisodeRecord(
                f"e{i}",
                f"r{i % 4}",
                f"h{i % 3}",
                sha,
                size,
                size,
                float(rng.uniform(0, size)),
                float(rng.uniform(0, size)),
                int(rng.integers(18)),
                bool(rng.random() < 0.3),
                depth_sha256=depth_sha,
            )
        )
    return records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--steps",
        type=int,
        default=20,
        help="training steps timed per way and backbone (ResNet-18: a quarter)",
    )
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds the timed steps are split into")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--small-patch", type=int, default=32, help="small backbone patch side (at least 24)")
    ap.add_argument("--resnet-patch", type=int, default=64, help="ResNet-18 patch side (the paper: 224)")
    ap.add_argument("--episodes", type=int, default=1500, help="episodes on disk for the end-to-end run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--eval-episodes", type=int, default=100, help="held-out episodes the evaluation is timed on"
    )
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device cpu")
    configs = {
        f"small@{args.small_patch}": ModelConfig(
            backbone="small", patch_size=args.small_patch, robot_ids=["r1", "r2"]
        ),
        f"resnet18@{args.resnet_patch}": ModelConfig(
            backbone="resnet18",
            patch_size=args.resnet_patch,
            spacing=32,
            scene_size=64,
            robot_ids=["r1", "r2"],
        ),
    }
    for name, config in configs.items():
        bs = args.batch_size if config.backbone == "small" else max(4, args.batch_size // 8)
        steps = args.steps if config.backbone == "small" else max(2, args.steps // 4)
        warm, joint, ratios = training_rates(config, bs, steps, rounds=min(args.rounds, steps))
        print(
            f"{name:14s} stage 2: {warm:8.0f} samples/s in the NMN warm-up (GPN scores precomputed), "
            f"{joint:6.0f} joint (9 patches through the GPN), "
            f"ratio {warm / joint:.1f} (rounds {min(ratios):.1f}-{max(ratios):.1f})"
        )
        if config.backbone == "small":
            batched, single, n = inference_times(config, repeats=3)
            print(
                f"{name:14s} scene inference ({n} canonical patches): {1000 * batched:7.1f} ms batched, "
                f"{1000 * single:7.1f} ms one at a time, ratio {single / batched:.1f}"
            )
            ours, large, n = pass_size_cost(config, repeats=3)
            print(
                f"{name:14s} scene of {n} patches: {1000 * ours:7.1f} ms at {PATCHES_PER_PASS} "
                f"patches a GPN pass, {1000 * large:7.1f} ms at 2048, ratio {large / ours:.2f}"
            )
            rgb_only, rgbd = depth_cost(config, repeats=3)
            print(
                f"{name:14s} scene scoring: {1000 * rgb_only:7.1f} ms from RGB, "
                f"{1000 * rgbd:7.1f} ms from RGB and depth, ratio {rgbd / rgb_only:.2f}"
            )
            costs = floor_frame_cost(config, repeats=3)
            base_prep, base_scene = costs["RGB-D"]
            for option, (prep, scene) in costs.items():
                print(
                    f"{name:14s} {option:17s} {1000 * prep:6.2f} ms to prepare an episode's patches "
                    f"(ratio {prep / base_prep:.2f}), {1000 * scene:7.1f} ms to score a scene "
                    f"(ratio {scene / base_scene:.2f})"
                )
            floor = {"depth": True, "floor_patches": True, "camera_fov_deg": 30.0}
            for inputs, extra in (("RGB", {}), ("floor patches", floor)):
                cost = evaluation_cost(dataclasses.replace(config, **extra), args.eval_episodes)
                each, once = cost["each its own crops"], cost["crops cut once"]
                print(
                    f"{name:14s} {inputs}: 5 models judged on {args.eval_episodes} episodes: {each:6.1f} s "
                    f"each cutting its own crops, {once:6.1f} s on crops cut once, ratio {each / once:.2f}"
                )
                robust, patch = cost["robust, crops cut"], cost["patch-only, crops cut"]
                print(
                    f"{name:14s} {inputs}: one judgement on cut crops: {robust:6.2f} s Robust-Grasp "
                    f"(9 candidates), {patch:6.2f} s patch-only (the commanded patch), "
                    f"ratio {robust / patch:.1f}"
                )
                large = cost["robust, 256 episodes a pass"]
                print(
                    f"{name:14s} {inputs}: Robust-Grasp's judgement {robust:6.2f} s at "
                    f"{PATCHES_PER_PASS // config.candidates} episodes a pass, {large:6.2f} s at 256, "
                    f"ratio {large / robust:.2f}"
                )
            one, both = both_ways_cost(config, repeats=5)
            print(
                f"{name:14s} GPN on 180 patches: {1000 * one:7.1f} ms one way round, "
                f"{1000 * both:7.1f} ms both ways (as it judges), ratio {both / one:.1f}"
            )

    with tempfile.TemporaryDirectory(prefix="fleet-bench-learner-") as tmp:
        records = write_episodes(Path(tmp), args.episodes)
        rates: dict[str, float] = {}

        def progress(stage: str, epoch: int, epochs: int, loss: float, rate: float) -> None:
            rates[stage] = rate

        train(
            records,
            Path(tmp),
            ModelConfig(patch_size=args.small_patch),
            TrainConfig(stage1_epochs=1, stage2_epochs=2, workers=args.workers, batch_size=args.batch_size),
            progress,
        )
    s1, s2w, s2 = rates["stage 1 (GPN)"], rates["stage 2 (NMN, GPN fixed)"], rates["stage 2 (GPN+NMN)"]
    full = 28_000 * (5 / s1 + 12.5 / s2w + 12.5 / s2)
    peak = (
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    )
    print(
        f"end to end from PNG files ({args.workers} loader workers): "
        f"stage 1 {s1:.0f} samples/s, stage 2 {s2w:.0f} warming up, {s2:.0f} joint"
    )
    print(
        "projected retraining on 28,000 episodes (5 + 25 epochs, half of stage 2 warm-up): "
        f"{full / 60:.1f} min; peak RSS {peak:.0f} MB"
    )


if __name__ == "__main__":
    main()
