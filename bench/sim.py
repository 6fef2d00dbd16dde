"""Simulator speed and the random policy's success rate.

    .venv/bin/python bench/sim.py                    # 3 homes + the lab, 2 robots each, 40 grasps each
    .venv/bin/python bench/sim.py --grasps 200 --homes 6

Prints grasp attempts per second in this one process (one core), the share of the time spent in
physics, in rendering and in the rest, the random policy's success per home and per robot
(accurate and biased) beside the paper's 18.6% for its home data, the share of pictures taken
while an object still moved (it should be none: what the camera sees is what the grasp meets),
and the simulator oracle's success: the best of K random grasps, each tried in a saved physics
state, on fresh scenes of novel objects (the ceiling a learned policy is measured against).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pybullet as p

# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from agent.policy import RandomGraspPolicy
from sim_fleet import camera, world
from sim_fleet.bias import RobotBias
from sim_fleet.config import random_bias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig

TIMES: dict[str, float] = defaultdict(float)


def timed(cls: type, name: str, bucket: str) -> None:
    original = getattr(cls, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            TIMES[bucket] += time.perf_counter() - t0

    setattr(cls, name, wrapper)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--homes", type=int, default=3, help="homes besides the lab")
    ap.add_argument("--grasps", type=int, default=40, help="grasp attempts per robot")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--oracle-k", type=int, default=10, help="random grasps the oracle tries per scene")
    ap.add_argument(
        "--oracle-scenes", type=int, default=40, help="fresh scenes of novel objects for the oracle"
    )
    args = ap.parse_args()
    timed(world.World, "step", "physics")
    timed(camera.Camera, "render", "rendering")
    rng = np.random.default_rng(args.seed)
    policy = RandomGraspPolicy(args.seed)
    homes = [make_home("lab", args.seed, kind="lab")] + [
        make_home(f"home-{i + 1}", args.seed) for i in range(args.homes)
    ]
    results: dict[tuple[str, str], list[bool]] = {}
    moving: list[bool] = []
    total, t0 = 0, time.perf_counter()
    for home in homes:
        for kind, bias in (("accurate", RobotBias()), ("biased", random_bias(rng))):
            robot = SimRobot(f"{home.home_id}-{kind}", home, bias, config=SimRobotConfig(seed=args.seed))
            outcomes = []
            for _ in range(args.grasps):
                obs = robot.observe()
                moving.append(
                    max(
                        np.linalg.norm(p.getBaseVelocity(b, physicsClientId=robot.world.client)[0])
                        for b in robot.world.in_scene
                    )
                    > 0.05
                )
                choice = policy.choose(obs, robot.robot_id)
                outcomes.append(robot.grasp(choice.u, choice.v, choice.theta_deg).success)
            results[(home.home_id, kind)] = outcomes
            total += len(outcomes)
            robot.close()
    elapsed = time.perf_counter() - t0
    rest = elapsed - TIMES["physics"] - TIMES["rendering"]
    print(
        f"{total} grasp attempts in {elapsed:.1f} s: {total / elapsed:.1f} attempts/s per process (one core)"
    )
    print(
        f"time: physics {TIMES['physics'] / elapsed:.0%}, "
        f"rendering {TIMES['rendering'] / elapsed:.0%}, rest {rest / elapsed:.0%}"
    )
    print("random-policy success (paper's home data: 18.6%):")
    for kind in ("accurate", "biased"):
        row = [f"{h.home_id} {np.mean(results[(h.home_id, kind)]):.0%}" for h in homes]
        print(f"  {kind:9s} " + "  ".join(row))
    homes_only = [o for (h, _), v in results.items() if h != "lab" for o in v]
    print(f"  all homes, all robots: {np.mean(homes_only):.1%} of {len(homes_only)}")
    print(f"pictures taken while an object moved faster than 5 cm/s: {np.mean(moving):.1%} of {len(moving)}")
    oracle(args)


def oracle(args: argparse.Namespace) -> None:
    from fleet.experiments.live import live_success, oracle_chooser, random_chooser

    homes = [make_home(f"eval-{i}", args.seed + 100, novel_objects=True) for i in range(2)]
    best = live_success(
        oracle_chooser(args.seed, args.oracle_k), "oracle", homes, RobotBias(), args.oracle_scenes, args.seed
    )
    single = live_success(
        random_chooser(args.seed), "oracle", homes, RobotBias(), args.oracle_scenes, args.seed
    )
    print(
        f"novel objects, the same {args.oracle_scenes} fresh scenes: one random grasp "
        f"{single[0] / single[1]:.1%}, the oracle (best of {args.oracle_k}) {best[0] / best[1]:.1%}"
    )


if __name__ == "__main__":
    main()
