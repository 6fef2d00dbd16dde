"""Why a biased robot's noise network can stay at "no error": one paper-scale seed's Robust-Grasp /
Home retrained on the store that seed collected, its NMN watched epoch by epoch.

    .venv/bin/python docs/paper-seeds/diagnose_nmn.py STORE [--seed 0] [--robots r3,r6] [--episodes N]
        [--crossfit K] [--lab]

STORE is a paper-scale run's store (WORK_DIR/seed-N/store of `fleet experiment paper --seeds N`).
The model is trained exactly as that run trained it (the same episodes, settings, seed, and one
thread, as in its worker process). Printed: after every epoch of stage 2, each watched robot's mean
NMN distribution on its own training grasps (its two heaviest candidates and the expected shift);
then, per watched robot, the GPN's AUC at the commanded patch and at the executed one (simulator
ground truth) on its training and its held-out grasps, and its shift after calibrating the robot
alone (learner/calibrate.py, the rest frozen) on half of its held-out grasps, judged on the other
half. A GPN that ranks a biased robot's training grasps as well at the commanded patch as at the
executed one has absorbed the robot's error, and leaves its NMN nothing to explain. `--crossfit K`
trains as `fleet experiment paper --crossfit-folds K` would (learner/train.py's cross-fitted order).
`--lab` also judges the Lab's held-out grasps, whose robots the Home model never saw and whose scene
is like none of its homes: as Robust-Grasp judges them (through its NMN's distribution for a robot
it does not know) and by its GPN alone at the commanded patch (the Lab's robots are accurate), and
the NMN's mean distribution there beside an unseen home's accurate robot's.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

import learner.train as training
from fleet.experiments.collection import store_records
from fleet.experiments.paper import (
    PaperConfig,
    _first,
    _held_out,
    executed,
    noise_settings,
    patch_inputs,
    training_of,
)
from learner.calibrate import calibrate
from learner.config import ModelConfig
from learner.data import CropCache
from learner.evaluate import Evaluator, NoiseRecovery
from learner.patches import candidate_offsets


def px(xy: tuple[float, float] | np.ndarray) -> str:
    return f"{xy[0]:+.1f},{xy[1]:+.1f}"


def shifts(rec: NoiseRecovery) -> str:
    """Predicted against true mean shift, and the error between them."""
    return f"{px(rec.predicted_shift_px)} against true {px(rec.true_shift_px)} ({rec.shift_error_px:.1f} px)"


def watch(cache: CropCache, model: torch.nn.Module, robots: list[str]) -> str:
    """Each robot's mean NMN distribution over its grasps in `cache`: top two and expected shift."""
    offsets = candidate_offsets(model.config.spacing, model.config.grid)
    parts = []
    for rid in robots:
        rows = np.array([i for i, r in enumerate(cache.records) if r.robot_id == rid][:512])
        batch = cache.batch(rows, patches=None)
        onehot = training.robot_onehot(batch["robot"], len(model.config.robot_ids))
        was = model.nmn.training
        model.nmn.eval()
        with torch.no_grad():
            p = model.nmn(batch["scene"], onehot, batch["uv"], batch["age"]).exp().mean(0).numpy()
        model.nmn.train(was)
        top = np.argsort(p)[::-1][:2]
        parts.append(f"{rid}: #{top[0]} {p[top[0]]:.2f}, #{top[1]} {p[top[1]]:.2f}, shift {px(p @ offsets)}")
    return "; ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("store", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robots", default="r3,r6")
    ap.add_argument("--episodes", type=int, default=0, help="training episodes (default: the scale's)")
    ap.add_argument("--crossfit", type=int, default=0, help="folds of robots (0: the paper's order)")
    ap.add_argument("--lab", action="store_true", help="also judge the Lab's held-out grasps")
    args = ap.parse_args()
    robots = args.robots.split(",")
    torch.set_num_threads(1)  # as in the experiment's worker processes
    config = PaperConfig.at_scale("paper", seed=args.seed, depth=True, depth_reference="point")
    recs, blobs = store_records(args.store)
    home = [r for r in recs if r.home_id.startswith("home-")]
    train_set = [r for r in home if not _held_out(r, config.held_out_share)]
    test_set = [r for r in home if _held_out(r, config.held_out_share)]
    train_set = _first(train_set, min(len(train_set), args.episodes or config.episodes))
    print(f"{len(train_set)} training and {len(test_set)} held-out Home episodes (seed {args.seed})")

    seen: dict[str, object] = {}
    run_on_cache = training.train_on_cache

    def capture(cache: CropCache, cfg: training.TrainConfig, progress: object = None) -> object:
        seen["cache"] = cache
        return run_on_cache(cache, cfg, progress)

    made = training.initial_model

    def capture_model(model_config: ModelConfig, seed: int) -> object:
        seen["model"] = made(model_config, seed)
        return seen["model"]

    t0 = time.time()

    def progress(stage: str, epoch: int, epochs: int, loss: float, rate: float) -> None:
        line = f"[{(time.time() - t0) / 60:4.1f} min] {stage} {epoch}/{epochs} loss {loss:.4f}"
        if stage.startswith("stage 2"):
            line += " | " + watch(seen["cache"], seen["model"], robots)
        print(line, flush=True)

    training.train_on_cache, training.initial_model = capture, capture_model
    model_config = ModelConfig(
        robot_ids=sorted({r.robot_id for r in train_set}), **patch_inputs(config), **noise_settings(config)
    )
    how = dataclasses.replace(training_of(config, patch_only=False), crossfit_folds=args.crossfit)
    model, _ = training.train(train_set, blobs, model_config, how, progress)

    with Evaluator(blobs) as judge:
        if args.lab:
            lab = [r for r in recs if r.home_id == "lab" and _held_out(r, config.held_out_share)]
            u1 = [r for r in recs if r.robot_id == "u1"]
            whole, alone = judge(model, lab), judge(model, lab, patch_only=True)
            print(
                f"Lab, {len(lab)} held-out grasps: AUC {whole.scores.auc.value:.3f} as Robust-Grasp judges "
                f"them, {alone.scores.auc.value:.3f} by its GPN alone at the commanded patch"
            )
            for rid, rec in sorted((whole.recovery | judge(model, u1).recovery).items()):
                top = np.argsort(rec.mean_distribution)[::-1][:3]
                weights = ", ".join(f"#{k} {rec.mean_distribution[k]:.2f}" for k in top)
                print(f"{rid} (unknown to the NMN): {weights}; shift {shifts(rec)}")
        for rid in robots:
            mine_train = [r for r in train_set if r.robot_id == rid]
            mine_test = [r for r in test_set if r.robot_id == rid]
            aucs = {
                name: judge(model, rs, patch_only=True).scores.auc
                for name, rs in (
                    ("training, commanded", mine_train),
                    ("training, executed", executed(mine_train)),
                    ("held out, commanded", mine_test),
                    ("held out, executed", executed(mine_test)),
                )
            }
            print(f"{rid}: GPN AUC " + "; ".join(f"{k} {v.value:.3f}" for k, v in aucs.items()))
            rec = judge(model, mine_test).recovery[rid]
            print(f"{rid}: as trained, held-out shift {shifts(rec)}")
            half = len(mine_test) // 2
            # From its trained parameters, and from none (the robot as new, at the shared prior).
            for how, rename in (("from its trained parameters", rid), ("as a new robot", f"{rid}-new")):
                first, rest = (
                    [dataclasses.replace(r, robot_id=rename) for r in rs]
                    for rs in (mine_test[:half], mine_test[half:])
                )
                fitted, cal = calibrate(model, rename, first, blobs)
                later = judge(fitted, rest).recovery[rename]
                print(
                    f"{rid}: calibrated {how} on {half} held-out grasps: loss {cal.loss_before:.4f} -> "
                    f"{cal.loss_after:.4f}; on the other {len(rest)}: shift {shifts(later)}"
                )


if __name__ == "__main__":
    main()
