"""Live trials of one model's policies: each scoring its own scenes, against a shared ScoreCache.

    .venv/bin/python bench/live.py                  # 3 policies x 10 trials, RGB-D (under a minute)
    .venv/bin/python bench/live.py --trials 50 --floor-patches

The experiments judge one model as several policies on the same scenes: without correction, with
it where held-out evidence supports it, and with it where the NMN is confident (the noise
experiment's three cells of the paper's grid). This script runs those cells through
`live_success` as the experiments do, once with a planner each and once with the planners sharing
one `ScoreCache` (learner/score_cache.py), and prints seconds per trial each way, their ratio,
the share of the trials' time spent scoring scenes, and whether both ways made the same grasps
(the successes per cell agree). The network is untrained: its speed is the trained one's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from fleet.experiments.live import live_success, model_chooser
from learner.config import ModelConfig
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from learner.score_cache import ScoreCache
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home

ROBOT = "r1"
# (correct_robots, correct): the noise experiment's cells of one model on one robot.
CELLS = {"uncorrected": (None, False), "supported": ({ROBOT}, True), "confident": (None, True)}


def run_cells(model: RobustGrasp, trials: int, shared: bool) -> tuple[float, float, dict[str, list]]:
    """Wall seconds of all cells, the seconds spent scoring, and each cell's grasps, then its
    (successes, trials)."""
    scoring = 0.0
    original = GraspPlanner.score

    def timed(self: GraspPlanner, *args, **kwargs):
        nonlocal scoring
        t0 = time.perf_counter()
        try:
            return original(self, *args, **kwargs)
        finally:
            scoring += time.perf_counter() - t0

    GraspPlanner.score = timed
    cache = ScoreCache(model, size=trials) if shared else None
    home, bias = make_home("home-1", 0), RobotBias(offset_m=(0.02, 0.0), jitter_m=0.002)
    results: dict[str, list] = {}
    t0 = time.perf_counter()
    try:
        for name, (robots, correct) in CELLS.items():
            choose = model_chooser(GraspPlanner(model, seed=0, correct_robots=robots, scores=cache), correct)
            grasps = results[name] = []

            def noted(obs, robot, choose=choose, grasps=grasps):
                grasps.append(choose(obs, robot))
                return grasps[-1]

            grasps.append(live_success(noted, ROBOT, [home], bias, trials, seed=1))
    finally:
        GraspPlanner.score = original
    return time.perf_counter() - t0, scoring, results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=10, help="live trials per cell")
    ap.add_argument("--floor-patches", action="store_true", help="a model with floor patches (RGB-D)")
    args = ap.parse_args()
    torch.manual_seed(0)
    model = RobustGrasp(ModelConfig(robot_ids=[ROBOT], depth=True, floor_patches=args.floor_patches))
    n = args.trials * len(CELLS)
    print(
        f"{len(CELLS)} policies of one model, {args.trials} trials each; floor patches {args.floor_patches}"
    )
    alone_wall, alone_scoring, alone = run_cells(model, args.trials, shared=False)
    shared_wall, shared_scoring, shared = run_cells(model, args.trials, shared=True)
    for way, wall, scoring in (
        ("a planner each", alone_wall, alone_scoring),
        ("one ScoreCache", shared_wall, shared_scoring),
    ):
        print(f"{way + ':':16s}{wall / n:.2f} s a trial ({scoring / wall:.0%} of it scoring scenes)")
    print(f"ratio: {alone_wall / shared_wall:.2f}x faster with the cache")
    print(
        "successes per cell, alone / shared: "
        + ", ".join(f"{k} {alone[k][-1][0]}/{shared[k][-1][0]} of {args.trials}" for k in CELLS)
        + ("; the same grasps both ways" if alone == shared else "; NOT the same grasps both ways")
    )


if __name__ == "__main__":
    main()
