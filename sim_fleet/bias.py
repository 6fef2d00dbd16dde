"""Each robot's structured execution error (the paper's noise) and the 9 candidate patches.

executed = commanded + offset(t) + (scale and rotation error) x (distance from the image centre)
           + small random jitter,
all on the ground plane, in metres. The offset may change over a robot's life: it can drift
with operating hours (a camera mount that sags) or with grasps made (a gripper that wears), and
jump once after a number of grasps (a bump).
The 9 candidate patches are the commanded one (index 0) and its 8 neighbours on a 3x3 grid
`spacing` pixels apart (equidistant in the max-norm), in ring order from +u counter-clockwise on
screen: (+1,0) (+1,+1) (0,+1) (-1,+1) (-1,0) (-1,-1) (0,-1) (+1,-1) in units of spacing, u to the
right, v down. A grid rather than a circle, so that a convolutional network scores all 9 from one
pass (learner/patches.py uses the same layout). The executed position's patch is the nearest
candidate centre: the simulator's ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

# The keys of a fleet file's `bias` table (fleet/admin/fleet_file.py checks the same set; a test
# ties the two): what each one means is RobotBias's field of that name.
PAIRS = ("offset_m", "drift_m_per_hour", "drift_m_per_100_grasps", "step_offset_m")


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
    # Drift of the offset per operating hour of the robot (metres per hour, x and y).
    drift_m_per_hour: tuple[float, float] = (0.0, 0.0)
    # Drift of the offset per 100 grasps made (metres, x and y). Unlike hours, which run on the
    # fleet clock (60x the wall time in the experiments, so a loaded machine drifts further per
    # grasp), grasps make a drift that is the same on every machine.
    drift_m_per_100_grasps: tuple[float, float] = (0.0, 0.0)
    # A step change of the offset (metres) from the `step_after_grasps`-th grasp on; 0: none.
    step_after_grasps: int = 0
    step_offset_m: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str = "bias") -> RobotBias:
        """The bias a fleet file's table declares; an unknown key or a wrong type is refused by name."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ValueError(
                f"{where}: unknown key{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(map(repr, unknown))} (known: {', '.join(sorted(known))})"
            )
        values: dict[str, Any] = {}
        for key, value in table.items():
            if key in PAIRS:
                if not (
                    isinstance(value, (list, tuple))
                    and len(value) == 2
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
                ):
                    raise ValueError(f"{where}.{key} must be two numbers (metres), not {value!r}")
                values[key] = (float(value[0]), float(value[1]))
            elif key == "step_after_grasps":
                if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                    raise ValueError(f"{where}.{key} must be a whole number of grasps >= 0, not {value!r}")
                values[key] = value
            else:
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    raise ValueError(f"{where}.{key} must be a number, not {value!r}")
                values[key] = float(value)
        return cls(**values)

    def to_table(self) -> dict[str, Any]:
        """The fleet-file table of this bias (what `from_table` reads)."""
        return {
            f.name: list(getattr(self, f.name)) if f.name in PAIRS else getattr(self, f.name)
            for f in fields(self)
        }

    @property
    def accurate(self) -> bool:
        return (
            self.offset_m == (0.0, 0.0) and self.scale == 0.0 and self.rotation_deg == 0.0 and not self.drifts
        )

    @property
    def drifts(self) -> bool:
        return (
            self.drift_m_per_hour != (0.0, 0.0)
            or self.drift_m_per_100_grasps != (0.0, 0.0)
            or (self.step_after_grasps > 0 and self.step_offset_m != (0.0, 0.0))
        )

    def offset_at(self, hours: float = 0.0, grasps: int = 0) -> tuple[float, float]:
        """The offset after `hours` of operation and `grasps` grasps (metres, robot frame)."""
        ox, oy = self.offset_m
        dx, dy = self.drift_m_per_hour
        gx, gy = self.drift_m_per_100_grasps
        sx, sy = (
            self.step_offset_m if self.step_after_grasps and grasps >= self.step_after_grasps else (0.0, 0.0)
        )
        worn = grasps / 100.0
        return ox + dx * hours + gx * worn + sx, oy + dy * hours + gy * worn + sy

    def systematic(
        self, xy: np.ndarray, centre: np.ndarray, yaw: float, *, hours: float = 0.0, grasps: int = 0
    ) -> np.ndarray:
        """Where the robot really goes for believed point `xy`, without jitter.

        The offset is fixed in the robot's frame (yaw of its base), as a miscalibrated arm would be.
        """
        c, s = math.cos(yaw), math.sin(yaw)
        r = math.radians(self.rotation_deg)
        cr, sr = math.cos(r), math.sin(r)
        d = np.asarray(xy, float) - centre
        warped = (1.0 + self.scale) * np.array([cr * d[0] - sr * d[1], sr * d[0] + cr * d[1]])
        ox, oy = self.offset_at(hours, grasps)
        return centre + warped + np.array([c * ox - s * oy, s * ox + c * oy])

    def execute(
        self,
        xy: np.ndarray,
        centre: np.ndarray,
        yaw: float,
        rng: np.random.Generator,
        *,
        hours: float = 0.0,
        grasps: int = 0,
    ) -> np.ndarray:
        return self.systematic(xy, centre, yaw, hours=hours, grasps=grasps) + rng.normal(
            0.0, self.jitter_m, 2
        )


def candidate_offsets(spacing: float) -> np.ndarray:
    """(9, 2) pixel offsets (du, dv) of the candidate patch centres from the commanded one."""
    return np.array(GRID, float) * spacing


GRID = ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))


def patch_index(commanded_uv: tuple[float, float], executed_uv: tuple[float, float], spacing: float) -> int:
    """Index of the candidate patch whose centre is nearest to where the grasp really went."""
    delta = np.asarray(executed_uv, float) - np.asarray(commanded_uv, float)
    return int(np.argmin(np.linalg.norm(candidate_offsets(spacing) - delta, axis=1)))
