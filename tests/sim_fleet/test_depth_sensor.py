"""The simulated robot's depth sensor: noisy as a cheap RGB-D camera in a sunlit home, on a
stream of its own. The robot aims its grasps by that depth (the median of a small window), so the
noise moves a grasp by under a pixel: the first picture (before any grasp moved anything) is the
same with and without it, and so is the jitter."""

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


def test_depth_is_noisy_and_moves_a_grasp_by_under_a_pixel() -> None:
    noisy = _run(SimRobotConfig(seed=3))
    exact = _run(SimRobotConfig(seed=3, depth_noise_m=0.0, depth_dropout=0.0))
    moved = [np.linalg.norm(np.subtract(a[1], b[1])) for a, b in zip(noisy[2], exact[2], strict=True)]
    assert max(moved) < 1.0, moved  # aimed by the median depth, dropped pixels outvoted
    assert np.array_equal(noisy[0][0], exact[0][0])  # later scenes are what slightly other grasps left
    depth, truth = noisy[1][0], exact[1][0]
    missing = depth == truth.max()  # dropped pixels read as the farthest depth in view
    assert 0.06 < missing.mean() < 0.10
    assert 0.005 < float((depth - truth)[~missing].std()) < 0.007
