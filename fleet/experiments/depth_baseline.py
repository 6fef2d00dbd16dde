"""A non-learned grasp from depth (the paper's DexNet stand-in): the object's centroid and
principal axis in the robot's depth image, as noisy as a cheap sensor in a sunny home makes it
(sim_fleet/depth_noise.py)."""

from __future__ import annotations

import numpy as np

from learner.patches import height_above_floor

# A pixel belongs to an object when it stands this share of the camera's height above the floor
# (2-2.6 cm at the simulated cameras' 0.75-1.05 m): three times the share the sensor's noise
# (6 mm, sim_fleet/depth_noise.py) reaches at the nearest floor, so noise is rarely taken for one.
RAISED_SHARE = 0.025


def depth_grasp(depth: np.ndarray, box: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(u, v, theta_deg): centroid of the raised pixels in `box`, closing across the principal axis.

    Raised means above the image's fitted floor plane, not nearer than its median depth: a tilted
    camera sees the floor recede towards the image's top, so near floor in a box low in the image
    would read as object.
    """
    height = np.nan_to_num(height_above_floor(depth), nan=0.0)
    u0, v0, u1, v1 = (int(round(x)) for x in box)
    window = height[max(v0, 0) : v1, max(u0, 0) : u1]
    vs, us = np.nonzero(window > RAISED_SHARE)
    if len(us) < 3:
        return (u0 + u1) / 2, (v0 + v1) / 2, 0.0
    pts = np.stack([us + max(u0, 0), vs + max(v0, 0)], 1).astype(float)
    centre = pts.mean(0)
    _, vecs = np.linalg.eigh(np.cov((pts - centre).T))
    minor = vecs[:, 0]
    theta = float(np.degrees(np.arctan2(minor[1], minor[0])))
    theta = (theta + 90.0) % 180.0 - 90.0
    return float(centre[0]), float(centre[1]), float(np.clip(round(theta / 10) * 10, -90, 80))
