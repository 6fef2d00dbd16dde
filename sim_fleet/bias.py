"""Each robot's structured execution error (the paper's noise) and the 9 candidate patches.

executed = commanded + offset + (scale and rotation error) x (distance from the image centre)
           + small random jitter,
all on the ground plane, in metres. The 9 candidate patches are the commanded one (index 0) and
its 8 neighbours on a 3x3 grid `spacing` pixels apart (equidistant in the max-norm), in ring
order from +u counter-clockwise on screen: (+1,0) (+1,+1) (0,+1) (-1,+1) (-1,0) (-1,-1) (0,-1)
(+1,-1) in units of spacing, u to the right, v down. A grid rather than a circle, so that a
convolutional network scores all 9 from one pass (learner/patches.py uses the same layout). The
executed position's patch is the nearest candidate centre: the simulator's ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class RobotBias:
    # Constant offset of the executed grasp on the ground (metres, world x and y of the robot frame).
    offset_m: tuple[float, float] = (0.0, 0.0)
    # Relative scale error of the calibration: grows with the distance from the image centre.
    scale: float = 0.0
    # Rotation error of the calibration about the image centre (degrees).
    rotation_deg: float = 0.0
    # Standard deviation of random jitter per grasp (metres).
    jitter_m: float = 0.002

    @property
    def accurate(self) -> bool:
        return self.offset_m == (0.0, 0.0) and self.scale == 0.0 and self.rotation_deg == 0.0

    def systematic(self, xy: np.ndarray, centre: np.ndarray, yaw: float) -> np.ndarray:
        """Where the robot really goes for believed point `xy`, without jitter.

        The offset is fixed in the robot's frame (yaw of its base), as a miscalibrated arm would be.
        """
        c, s = math.cos(yaw), math.sin(yaw)
        r = math.radians(self.rotation_deg)
        cr, sr = math.cos(r), math.sin(r)
        d = np.asarray(xy, float) - centre
        warped = (1.0 + self.scale) * np.array([cr * d[0] - sr * d[1], sr * d[0] + cr * d[1]])
        ox, oy = self.offset_m
        return centre + warped + np.array([c * ox - s * oy, s * ox + c * oy])

    def execute(self, xy: np.ndarray, centre: np.ndarray, yaw: float, rng: np.random.Generator) -> np.ndarray:
        return self.systematic(xy, centre, yaw) + rng.normal(0.0, self.jitter_m, 2)


def candidate_offsets(spacing: float) -> np.ndarray:
    """(9, 2) pixel offsets (du, dv) of the candidate patch centres from the commanded one."""
    return np.array(GRID, float) * spacing


GRID = ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))


def patch_index(commanded_uv: tuple[float, float], executed_uv: tuple[float, float], spacing: float) -> int:
    """Index of the candidate patch whose centre is nearest to where the grasp really went."""
    delta = np.asarray(executed_uv, float) - np.asarray(commanded_uv, float)
    return int(np.argmin(np.linalg.norm(candidate_offsets(spacing) - delta, axis=1)))
