"""An observation as a model cuts its grasp patches from it: prepared once per image.

Training (learner/data.py), the planner (learner/inference.py) and the diagnostics cut patches of
many grasps from one image. What a model's patches carry is in its ModelConfig (depth and what it
is measured from, the view and parallax channels, floor patches); this is the one place that
turns an observation into those patches, so that the learner and the robots cut them alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from learner.config import ModelConfig
from learner.errors import LearnerError
from learner.floor_frame import FloorView, floor_view, floor_warp
from learner.patches import POINT_WINDOW_HALF, candidate_patches, depth_image, grasp_patch


@dataclass(frozen=True)
class GraspImage:
    config: ModelConfig
    rgb: np.ndarray  # HxWx3 uint8; for floor patches, as the floor below each point shows it
    depth: np.ndarray | None  # the model's `depth_image`, of the warped depth for floor patches
    observed_depth: np.ndarray | None  # HxW metres as observed: where the robot aims
    floor: FloorView | None  # None where the model needs none or the image shows no floor

    @classmethod
    def of(cls, rgb: np.ndarray, depth_m: np.ndarray | None, config: ModelConfig) -> GraspImage:
        """`depth_m` (HxW metres along the optical axis) is needed by a model that judges by depth."""
        if not config.depth:
            return cls(config, rgb, None, None, None)
        if depth_m is None:
            raise LearnerError("this model judges grasps by depth too; the observation has no depth image")
        needs_floor = config.parallax_channel or config.floor_patches
        floor = floor_view(depth_m, config.camera_fov_deg) if needs_floor else None
        image, depth = rgb, depth_m
        if config.floor_patches and floor is not None:
            image, depth = floor_warp(rgb, depth_m, floor)
        return cls(config, image, depth_image(depth, config.depth_reference), depth_m, floor)

    def centre(self, u: float, v: float) -> tuple[float, float]:
        """Where the patch of a grasp commanded at (u, v) is centred: at (u, v), or for floor
        patches where its jaws close, the floor below the surface the robot aims at there (the
        median depth around the pixel, as a robot reads it)."""
        if not self.config.floor_patches or self.floor is None or self.observed_depth is None:
            return u, v
        d, r = self.observed_depth, POINT_WINDOW_HALF
        i, j = int(np.clip(v, 0, d.shape[0] - 1)), int(np.clip(u, 0, d.shape[1] - 1))
        window = d[max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1]
        readings = window[np.isfinite(window) & (window > 0)]
        if readings.size == 0:
            return u, v
        fu, fv = self.floor.feet(u, v, float(np.median(readings)))
        return float(fu), float(fv)

    def patch(
        self, u: float, v: float, theta_deg: float, offset: tuple[float, float] = (0.0, 0.0)
    ) -> np.ndarray:
        """(P, P, C): the canonical patch of the grasp commanded at (u, v) and theta_deg, moved by
        `offset` pixels from its centre (where an execution error would take it)."""
        c, (cu, cv) = self.config, self.centre(u, v)
        return grasp_patch(
            self.rgb,
            self.depth,
            cu + offset[0],
            cv + offset[1],
            theta_deg,
            c.patch_size,
            c.depth_reference,
            c.view_channel,
            parallax=c.parallax_channel,
            floor=self.floor,
        )

    def candidates(
        self, u: float, v: float, theta_deg: float, offset: tuple[float, float] = (0.0, 0.0)
    ) -> np.ndarray:
        """(K, P, P, C): the canonical patches of the noise model's candidates of that grasp, all
        moved by `offset` as `patch` moves its one."""
        c, (cu, cv) = self.config, self.centre(u, v)
        return candidate_patches(
            self.rgb,
            cu + offset[0],
            cv + offset[1],
            theta_deg,
            c.patch_size,
            c.spacing,
            c.grid,
            self.depth,
            c.depth_reference,
            c.view_channel,
            parallax=c.parallax_channel,
            floor=self.floor,
        )
