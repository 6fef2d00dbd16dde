"""The depth heuristic finds an object on a tilted camera's floor, wherever it is in the image."""

from __future__ import annotations

import numpy as np

from fleet.experiments.depth_baseline import depth_grasp
from sim_fleet.depth_noise import noisy_depth

SIZE = 96
CAMERA_M = 0.9


def _tilted_floor() -> np.ndarray:
    """A floor receding from 0.70 m at the bottom row to 0.95 m at the top (inverse depth affine
    in v, as a pinhole camera sees a plane)."""
    rows = np.arange(SIZE, dtype=np.float64)[:, None]
    return 1.0 / (1 / 0.95 + (1 / 0.70 - 1 / 0.95) * rows / (SIZE - 1)) * np.ones((1, SIZE))


def test_the_heuristic_grasps_a_bar_low_in_the_image_across_its_axis() -> None:
    depth = _tilted_floor()
    # A bar 3 cm high lying along u, low in the image, where the floor is nearer than its median,
    # in the top left of its box: floor taken for object would pull the grasp to the box's centre
    # (54, 75), as nearer-than-the-median did (measured: 53.4, 74.4).
    depth[64:70, 30:60] *= 1 - 0.03 / CAMERA_M
    depth = noisy_depth(depth.astype(np.float32), np.random.default_rng(0))
    u, v, theta = depth_grasp(depth, (24, 58, 84, 92))
    assert abs(u - 44.5) < 1.5 and abs(v - 66.5) < 1.5, (u, v)
    assert min(abs(theta - 90.0), abs(theta + 90.0)) <= 10.0, theta  # closing along v, across the bar
