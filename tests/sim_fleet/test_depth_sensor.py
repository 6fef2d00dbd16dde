"""The simulated robot's depth sensor: noisy as a cheap RGB-D camera in a sunlit home, on a
stream of its own, so that turning the noise off changes no grasp."""

from __future__ import annotations

import numpy as np

from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig


def _run(config: SimRobotConfig) -> tuple[list[np.ndarray], list[np.ndarray], list[tuple]]:
    robot = SimRobot("r1", make_home("home-1", 0), RobotBias(offset_m=(0.02, 0.0)), config=config)
    rgbs, depths, results = [], [], []
    try:
        for _ in range(4):
            obs = robot.observe()
            rgbs.append(obs.rgb)
            depths.append(obs.depth)
            (u0, v0, u1, v1) = obs.objects[0] if obs.objects else (40, 40, 80, 80)
            r = robot.grasp((u0 + u1) / 2, (v0 + v1) / 2, 0.0)
            results.append((r.success, r.executed_uv))
    finally:
        robot.close()
    return rgbs, depths, results


def test_depth_is_noisy_and_its_noise_changes_no_grasp() -> None:
    noisy = _run(SimRobotConfig(seed=3))
    exact = _run(SimRobotConfig(seed=3, depth_noise_m=0.0, depth_dropout=0.0))
    assert noisy[2] == exact[2]  # the same grasps, executed where they were, with the same outcomes
    assert all(np.array_equal(a, b) for a, b in zip(noisy[0], exact[0], strict=True))
    depth, truth = noisy[1][0], exact[1][0]
    missing = depth == truth.max()  # dropped pixels read as the farthest depth in view
    assert 0.06 < missing.mean() < 0.10
    assert 0.005 < float((depth - truth)[~missing].std()) < 0.007
