"""Where the floor lies in a depth image, and what a grasp's jaws meet on it.

A robot aims a grasp at the surface its depth camera reads under the commanded pixel and closes
its jaws at that point's place on the floor (sim_fleet/robot.py, as the paper's robots use their
point cloud). Under a camera that is not straight above, an object's top shows in the image away
from its place on the floor, towards the image's edge opposite the camera's nadir, and it hides a
strip of floor on that side (docs/learning.md, section 19). A pinhole camera sees the floor as a
plane whose inverse depth is affine in the pixel coordinates; fitted to each depth image
(`floor_coefficients`) and with the camera's field of view, it gives the nadir and, for every
point, where the floor below it shows (`FloorView`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

# Pixels within this share of their floor distance of the floor plane are the floor when the plane
# is refitted (15 mm at a metre); one farther below it is a missing reading.
FLOOR_BAND = 0.015
# The percentile of a row's inverse depths the floor is first taken at (see `_floor_coefficients`).
FLOOR_PERCENTILE = 25


def floor_coefficients(inverse: np.ndarray) -> np.ndarray | None:
    """(a, b, c): the floor's inverse depth a * i + b * j + c at pixel index (i, j) (column, row),
    from an image's inverse depths (NaN where missing); None where fewer than two rows or columns
    have readings in most of their pixels.

    A pinhole camera sees a plane with an inverse depth affine in the pixel coordinates. Objects
    stand above the floor, nearer (a larger inverse depth), and a sensor's missing pixels may read
    as far, below it. So the plane is first fitted to a low percentile of each row's and then each
    column's inverse depths, which stays on the floor while objects and missing pixels cover up to
    three quarters of a row (rows and columns mostly missing are left out), then three times to the
    pixels within FLOOR_BAND of it.
    """
    h, w = inverse.shape
    seen = np.isfinite(inverse)
    rows, cols = np.flatnonzero(seen.mean(axis=1) > 0.5), np.flatnonzero(seen.mean(axis=0) > 0.5)
    if len(rows) < 2 or len(cols) < 2:
        return None
    # A missing pixel counts as nearer than the floor here (np.percentile is vectorised where
    # np.nanpercentile loops), so the low percentile stays on the floor.
    near = np.where(seen, inverse, np.inf)
    b, c = np.polyfit(rows, np.percentile(near[rows], FLOOR_PERCENTILE, axis=1), 1)
    level = near - (b * np.arange(h)[:, None] + c)
    a, c_u = np.polyfit(cols, np.percentile(level[:, cols], FLOOR_PERCENTILE, axis=0), 1)
    plane = np.array([a, b, c + c_u])
    vv, uu = np.mgrid[0:h, 0:w]
    design = np.stack([uu.ravel(), vv.ravel(), np.ones(h * w)], axis=1)
    flat = inverse.ravel()
    for _ in range(3):
        with np.errstate(invalid="ignore"):  # NaN, a missing pixel, is never the floor
            floor = np.abs(flat / (design @ plane) - 1.0) < FLOOR_BAND
        if floor.sum() < 3:
            break
        plane = np.linalg.lstsq(design[floor], flat[floor], rcond=None)[0]
    return plane


@dataclass(frozen=True)
class FloorView:
    """Where one image's floor lies for its camera: the floor's inverse depth, a * u + b * v + c
    at continuous pixel (u, v) in 1/m, and the camera's focal length and principal point (pixels).

    It says where the camera's nadir (the point straight below it) lies in the image, and how far
    from a point the floor below it shows (`parallax`): what a grasp's jaws close on, when a robot
    aims at the surface its depth camera reads and closes on that point's place on the floor.
    """

    plane: tuple[float, float, float]
    focal_px: float
    centre: tuple[float, float]

    def _normal_over_height(self) -> np.ndarray:
        """The floor's unit normal (towards the floor) divided by the camera's height above it,
        in camera axes: a pinhole camera's floor plane n . X = H has the inverse depth
        (n_x (u - cx) / f + n_y (v - cy) / f + n_z) / H."""
        a, b, c = self.plane
        (cu, cv), f = self.centre, self.focal_px
        return np.array([a * f, b * f, c + a * cu + b * cv])

    def nadir(self) -> tuple[float, float]:
        """The pixel straight below the camera (the image of every vertical line's foot): where a
        point's floor lies towards. Outside the image for a camera tilted more than half its view."""
        m = self._normal_over_height()
        (cu, cv), f = self.centre, self.focal_px
        return cu + f * m[0] / m[2], cv + f * m[1] / m[2]

    def floor_inverse(self, u: np.ndarray | float, v: np.ndarray | float) -> np.ndarray | float:
        """The floor's inverse depth (1/m) at continuous pixel (u, v)."""
        a, b, c = self.plane
        return a * u + b * v + c

    def feet(
        self, u: np.ndarray | float, v: np.ndarray | float, depth_m: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where the floor below the surface seen at (u, v), `depth_m` away along the optical axis,
        shows in the image: the place a grasp aimed at that surface closes its jaws on. A point at
        height h above the floor, moved by h along the floor's normal, projects to the mean of its
        own pixel and the nadir weighted by its depth and h n_z; h is H (1 - z / z_floor)."""
        m = self._normal_over_height()
        lift = np.clip(1.0 - depth_m * self.floor_inverse(u, v), 0.0, None) * m[2] / float(m @ m)  # h n_z
        towards = lift / (depth_m + lift)
        nu, nv = self.nadir()
        return u + towards * (nu - u), v + towards * (nv - v)

    def parallax(self, u: float, v: float) -> np.ndarray:
        """(2,) pixels: how far, and which way, the floor below a point seen at (u, v) lies from it
        in the image, per share of the camera's height the point stands above the floor (to first
        order: a point at height share s has its floor s * parallax away). Towards the nadir; zero
        at it, and for a camera straight above, the vector to the image centre."""
        m = self._normal_over_height()
        a, b, c = self.plane
        # H n_z / z_floor(u, v): the floor's depth at the pixel against the camera's height.
        k = m[2] / float(m @ m) * (a * u + b * v + c)
        nu, nv = self.nadir()
        return k * np.array([nu - u, nv - v])


def floor_view(depth: np.ndarray, fov_deg: float) -> FloorView | None:
    """The FloorView of a depth image (metres along the optical axis; 0 or NaN where missing) from
    a camera whose view is `fov_deg` high, its principal point at the image centre and its pixels
    square; None where the image shows too little floor to fit, or a floor not in front of it."""
    z = np.asarray(depth, np.float64)
    valid = np.isfinite(z) & (z > 0)
    inverse = np.full(z.shape, np.nan)
    inverse[valid] = 1.0 / z[valid]
    coefficients = floor_coefficients(inverse)
    if coefficients is None:
        return None
    a, b, c = (float(x) for x in coefficients)
    h, w = z.shape
    # Pixel index i is continuous coordinate i + 0.5. The principal point is taken at the image
    # centre: the simulator's projection puts it half a pixel off, and its depth images fit the
    # centre better (the nadir within 0.3 px at tilts up to 22 degrees).
    view = FloorView((a, b, c - 0.5 * (a + b)), (h / 2) / math.tan(math.radians(fov_deg) / 2), (w / 2, h / 2))
    corners = [view.floor_inverse(u, v) for u in (0, w) for v in (0, h)]
    # A floor not in front of the camera, or a horizon in view (the floor's inverse depth reaching
    # zero), is no floor a grasp could be judged on.
    return view if view._normal_over_height()[2] > 0 and min(corners) > 0 else None


def floor_warp(rgb: np.ndarray, depth: np.ndarray, view: FloorView) -> tuple[np.ndarray, np.ndarray]:
    """The image (HxWx3) and its depth (HxW metres) with every point drawn where the floor below it
    shows (`FloorView.feet`): what a grasp's jaws would meet at each pixel. Where several points
    land on one pixel the highest wins; floor that no point lands on (hidden behind an object from
    the camera) is black, at the floor's depth; the floor and the pixels without a reading stay.

    Floor points stay where they are, so a robot's error (an offset on the floor) is the same
    offset here as in the image; an object's top moves to its place on the floor, towards the
    nadir, by as much as it stands above it.
    """
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w] + 0.5  # pixel centres
    # Where a point goes is read from the depth's median around it, as a robot reads where to aim:
    # a single noisy reading would move a floor pixel off the floor and leave a hole behind it.
    readings = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0)
    z = cv2.medianBlur(readings, 5).astype(np.float64)
    valid = (readings > 0) & (z > 0)
    share = np.where(valid, 1.0 - np.where(valid, z, 1.0) * view.floor_inverse(uu, vv), 0.0)
    moves = valid & (share > FLOOR_BAND)
    out_rgb = np.zeros_like(rgb)
    out_depth = (1.0 / view.floor_inverse(uu, vv)).astype(np.float32)
    out_rgb[~moves], out_depth[~moves] = rgb[~moves], depth[~moves]
    fu, fv = view.feet(uu[moves], vv[moves], z[moves])
    ti, tj = np.floor(fu).astype(np.int64), np.floor(fv).astype(np.int64)
    inside = (ti >= 0) & (ti < w) & (tj >= 0) & (tj < h)
    src_j, src_i = np.nonzero(moves)
    order = np.argsort(share[moves][inside], kind="stable")[::-1]  # highest first
    target = (tj[inside] * w + ti[inside])[order]
    _, first = np.unique(target, return_index=True)  # the highest point landing on each pixel
    keep = order[first]
    rows, cols = src_j[inside][keep], src_i[inside][keep]
    landed = np.zeros((h, w), bool)
    landed[tj[inside][keep], ti[inside][keep]] = True
    out_rgb[landed], out_depth[landed] = rgb[rows, cols], depth[rows, cols]
    _close_pinholes(out_rgb, out_depth, landed, moves & ~landed)
    return out_rgb, out_depth


def _close_pinholes(rgb: np.ndarray, depth: np.ndarray, landed: np.ndarray, hidden: np.ndarray) -> None:
    """Fill, in place, each hidden pixel that most of its 8 neighbours were drawn on from a moved
    point: rounding and the sensor's noise leave such pinholes inside an object's moved top, where
    no floor is hidden."""
    h, w = landed.shape
    pad = np.pad(landed, 1)
    shifts = [(dj, di) for dj in (-1, 0, 1) for di in (-1, 0, 1) if (dj, di) != (0, 0)]
    around = sum(pad[1 + dj : 1 + dj + h, 1 + di : 1 + di + w].astype(int) for dj, di in shifts)
    todo = hidden & (around >= 5)
    for dj, di in shifts:
        source = todo & pad[1 + dj : 1 + dj + h, 1 + di : 1 + di + w]
        j, i = np.nonzero(source)
        rgb[j, i], depth[j, i] = rgb[j + dj, i + di], depth[j + dj, i + di]
        todo &= ~source
