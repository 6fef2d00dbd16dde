"""The robot's camera: where it looks, rendering with the TinyRenderer, and pixel <-> world.

Pixel coordinates are continuous: u to the right in [0, W), v down in [0, H); pixel (i, j)
covers [i, i + 1) x [j, j + 1), its centre at (i + 0.5, j + 0.5). The TinyRenderer samples each
pixel at a corner of that convention's cell (+u and -v by half a pixel from the projection's),
which `RENDER_OFFSET` accounts for: a floor point maps to the pixel that really shows it
(tests/sim_fleet/test_conventions.py turns an object and finds its patch again to the pixel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

FOV_DEG = 30.0
RENDER_OFFSET = (0.5, -0.5)  # where the renderer draws a point, minus where the projection puts it (pixels)
NEAR, FAR = 0.05, 3.0


@dataclass(frozen=True)
class CameraPose:
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]

    @staticmethod
    def mounted(base_xy: tuple[float, float], yaw: float, height: float, tilt_deg: float) -> CameraPose:
        """A camera `height` above the base, tilted `tilt_deg` from straight down, facing `yaw`."""
        forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        reach = height * math.tan(math.radians(tilt_deg))
        eye = (base_xy[0], base_xy[1], height)
        target = (base_xy[0] + forward[0] * reach, base_xy[1] + forward[1] * reach, 0.0)
        return CameraPose(eye, target, tuple(forward))


class Camera:
    def __init__(self, pose: CameraPose, width: int, height: int) -> None:
        self.pose = pose
        self.width = width
        self.height = height
        self.view = p.computeViewMatrix(pose.eye, pose.target, pose.up)
        self.projection = p.computeProjectionMatrixFOV(FOV_DEG, width / height, NEAR, FAR)
        # pybullet's matrices are column-major OpenGL matrices.
        m = np.array(self.projection).reshape(4, 4).T @ np.array(self.view).reshape(4, 4).T
        self._world_to_clip = m
        self._clip_to_world = np.linalg.inv(m)

    def render(self, client: int, light: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB (HxWx3 uint8), depth in metres (HxW float32) and segmentation (HxW int32)."""
        _, _, rgba, depth_buffer, seg = p.getCameraImage(
            self.width,
            self.height,
            self.view,
            self.projection,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            physicsClientId=client,
            **light,
        )
        rgb = np.asarray(rgba, np.uint8).reshape(self.height, self.width, 4)[..., :3]
        d = np.asarray(depth_buffer, np.float32).reshape(self.height, self.width)
        depth = FAR * NEAR / (FAR - (FAR - NEAR) * d)
        return np.ascontiguousarray(rgb), depth, np.asarray(seg, np.int32).reshape(self.height, self.width)

    def _ray(self, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
        """Where pixel (u, v)'s ray crosses the near and the far plane (world points)."""
        u, v = u - RENDER_OFFSET[0], v - RENDER_OFFSET[1]
        ndc = np.array([2.0 * u / self.width - 1.0, 1.0 - 2.0 * v / self.height])
        near = self._clip_to_world @ np.array([ndc[0], ndc[1], -1.0, 1.0])
        far = self._clip_to_world @ np.array([ndc[0], ndc[1], 1.0, 1.0])
        return near[:3] / near[3], far[:3] / far[3]

    def pixel_to_floor(self, u: float, v: float, z: float = 0.0) -> np.ndarray:
        """The point at height z that pixel (u, v) sees: (x, y)."""
        a, b = self._ray(u, v)
        t = (z - a[2]) / (b[2] - a[2])
        return (a + t * (b - a))[:2]

    def pixel_to_point(self, u: float, v: float, depth_m: float) -> np.ndarray:
        """The world point (x, y, z) that pixel (u, v) sees at depth `depth_m` (along the view
        axis, what `render` gives): where a robot that reads its depth camera aims."""
        a, b = self._ray(u, v)
        ray = b - a
        eye = np.asarray(self.pose.eye, float)
        forward = np.asarray(self.pose.target, float) - eye
        forward /= np.linalg.norm(forward)
        return eye + ray * (depth_m / float(ray @ forward))

    def floor_to_pixel(self, xy: np.ndarray, z: float = 0.0) -> tuple[float, float]:
        clip = self._world_to_clip @ np.array([xy[0], xy[1], z, 1.0])
        ndc = clip[:3] / clip[3]
        return float((ndc[0] + 1.0) * self.width / 2.0 + RENDER_OFFSET[0]), float(
            (1.0 - ndc[1]) * self.height / 2.0 + RENDER_OFFSET[1]
        )

    def image_angle_to_yaw(self, u: float, v: float, theta_deg: float) -> float:
        """World yaw of a direction at angle theta in the image (from +u towards +v) at (u, v)."""
        t = math.radians(theta_deg)
        a = self.pixel_to_floor(u, v)
        b = self.pixel_to_floor(u + 4.0 * math.cos(t), v + 4.0 * math.sin(t))
        return math.atan2(b[1] - a[1], b[0] - a[0])
