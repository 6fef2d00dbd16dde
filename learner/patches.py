"""Grasp patches: cut from the scene turned so that the grasp closes along the patch's u axis.

A grasp is a point and an angle. The GPN sees the patch centred at the point and turned by the
angle (its "canonical" patch), so that one network judges every angle: what it learns from a
grasp at 30 degrees serves one at 120 degrees on a turned object. (Measured: with one output per
angle bin on unturned patches, the paper's head, held-out AUC in unseen homes was 0.70 on 16,000
episodes; on turned patches 0.76; docs/learning.md.)

The candidate patches of the noise model are the commanded point (index 0) and its neighbours
on a side x side grid `spacing` pixels apart in the image (the paper's: 3x3, 9 candidates), in
ring order: ring 1 is (+1,0) (+1,+1) (0,+1) (-1,+1) (-1,0) (-1,-1) (0,-1) (+1,-1) in units of
spacing (u right, v down), and each wider ring runs the same way, from +u towards +v. Each
candidate is turned by the grasp's angle about its own centre. The grid is in the image, where
the robot's error is. A finer or wider grid (5x5) expresses errors below one spacing, or beyond
it, that the paper's cannot.

A model may also judge the grasp by depth (`ModelConfig.depth`): its patch then has a fourth
channel, the depth image cut the same way and coded as millimetres nearer the camera than the
floor under each pixel (`height_above_floor`, `depth_code`), so that what the channel says is what
stands on the floor around the grasp (an edge the jaws would meet, an object narrower than the
opening), not how far the camera is or how it is tilted. (Measured in `fleet experiment paper
--scale medium`, seed 0: a GPN trained on the executed patches of 5,967 Home grasps ranks the
unseen homes' novel objects at AUC 0.799 from RGB and 0.887 from RGB and the robots' noisy depth;
docs/learning.md, sections 13 and 14.)

Pixel coordinates are continuous: pixel i covers [i, i + 1), so its centre is at i + 0.5.
Angles run from +u towards +v (clockwise on screen, v down).
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def candidate_grid(side: int = 3) -> tuple[tuple[int, int], ...]:
    """The cells (du, dv) of a side x side grid in ring order: the centre, then ring after ring
    outwards, each from +u turning towards +v."""
    if side < 3 or side % 2 == 0:
        raise ValueError(f"the candidate grid's side must be odd and at least 3, not {side}")
    cells = [
        (du, dv) for du in range(-(side // 2), side // 2 + 1) for dv in range(-(side // 2), side // 2 + 1)
    ]

    def ring_then_angle(cell: tuple[int, int]) -> tuple[int, float]:
        du, dv = cell
        return max(abs(du), abs(dv)), math.atan2(dv, du) % (2 * math.pi)

    return tuple(sorted(cells, key=ring_then_angle))


GRID = candidate_grid(3)  # the paper's 9 candidates


def candidate_offsets(spacing: float, side: int = 3) -> np.ndarray:
    """(side^2, 2) offsets (du, dv) in pixels of the candidate centres from the commanded one."""
    return np.array(candidate_grid(side), float) * spacing


def nearest_candidate(offsets_px: np.ndarray, spacing: float, side: int = 3) -> np.ndarray:
    """(N,) index of the candidate whose centre is nearest to each executed offset (N, 2)."""
    centres = candidate_offsets(spacing, side)
    return np.linalg.norm(np.asarray(offsets_px, float)[:, None, :] - centres[None], axis=2).argmin(1)


def canonical_matrix(u: float, v: float, theta_deg: float, size: int) -> np.ndarray:
    """The 2x3 affine map from image to patch pixel indices: (u, v) to the patch centre, the
    direction theta to the patch's +u axis."""
    # cv2 turns counter-clockwise on screen for a positive angle; theta runs clockwise on screen,
    # so turning by +theta brings the direction theta onto +u.
    m = cv2.getRotationMatrix2D((u - 0.5, v - 0.5), theta_deg, 1.0)
    m[:, 2] += ((size - 1) / 2 - (u - 0.5), (size - 1) / 2 - (v - 0.5))
    return m


def canonical_patch(image: np.ndarray, u: float, v: float, theta_deg: float, size: int) -> np.ndarray:
    """The size x size patch of `image` centred at (u, v), turned so theta lies along +u."""
    return cv2.warpAffine(
        image,
        canonical_matrix(u, v, theta_deg, size),
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


# The depth code: millimetres nearer the camera than the floor, the floor at this value (so that
# 64 mm below it, where the sensor's missing pixels read, and 191 mm above fit in a byte).
DEPTH_ZERO = 64
# Pixels within this distance of the floor plane (metres) are the floor when the plane is refitted.
FLOOR_BAND_M = 0.015


def height_above_floor(depth: np.ndarray) -> np.ndarray:
    """HxW metres each pixel of a depth image (metres along the optical axis) lies nearer the
    camera than the floor plane at that pixel.

    Why not relative to the grasp point: a camera tilted towards the floor sees the floor recede
    towards the top of the image, so a patch's depth relative to its own centre shows where the
    image's top lies however the patch is turned, and a GPN trained on a fleet whose robots mostly
    miss one way learnt to expect the object on that side of the grasp: in seed 0 of the medium
    experiment it judged an accurate robot's held-out grasps better 8 px up from where they were
    made than where they were, and the NMN gave that robot an error it does not have
    (docs/learning.md, section 14). Relative to the floor, the tilt is gone.

    A pinhole camera sees a plane with an inverse depth affine in the pixel coordinates. The floor
    fills most of each row and column, so the plane is first fitted to the row and the column
    medians, then three times to the pixels within FLOOR_BAND_M of it (objects stand above it; the
    sensor's missing pixels read as far, below it).
    """
    z = np.asarray(depth, np.float64)
    h, w = z.shape
    inverse = 1.0 / np.maximum(z, 1e-3)
    rows, cols = np.arange(h), np.arange(w)
    b, c = np.polyfit(rows, np.median(inverse, axis=1), 1)
    a, c_u = np.polyfit(cols, np.median(inverse - (b * rows[:, None] + c), axis=0), 1)
    plane = np.array([a, b, c + c_u])
    vv, uu = np.mgrid[0:h, 0:w]
    design = np.stack([uu.ravel(), vv.ravel(), np.ones(h * w)], axis=1)
    flat = inverse.ravel()
    for _ in range(3):
        nearer_m = (flat - design @ plane) * z.ravel() ** 2  # to first order in the distance
        floor = np.abs(nearer_m) < FLOOR_BAND_M
        if floor.sum() < 3:
            break
        plane = np.linalg.lstsq(design[floor], flat[floor], rcond=None)[0]
    floor_z = 1.0 / np.maximum(design @ plane, 1e-6)
    return (floor_z - z.ravel()).reshape(h, w).astype(np.float32)


def depth_code(heights: np.ndarray) -> np.ndarray:
    """A canonical patch of heights above the floor (P, P; metres) as uint8: DEPTH_ZERO plus
    millimetres, clipped to one byte."""
    return np.clip(np.round(heights * 1000.0) + DEPTH_ZERO, 0, 255).astype(np.uint8)


def grasp_patch(
    rgb: np.ndarray, heights: np.ndarray | None, u: float, v: float, theta_deg: float, size: int
) -> np.ndarray:
    """(size, size, 3) canonical RGB patch of a grasp, or (size, size, 4) with its depth code when
    the image's `heights` above the floor (`height_above_floor`, HxW metres) are given."""
    patch = canonical_patch(rgb, u, v, theta_deg, size)
    if heights is None:
        return patch
    coded = depth_code(canonical_patch(np.asarray(heights, np.float32), u, v, theta_deg, size))
    return np.concatenate([patch, coded[..., None]], axis=2)


def candidate_patches(
    image: np.ndarray,
    u: float,
    v: float,
    theta_deg: float,
    size: int,
    spacing: float,
    side: int = 3,
    heights: np.ndarray | None = None,
) -> np.ndarray:
    """(side^2, size, size, C): the canonical patch of each candidate centre, in candidate order
    (C = 4, with the depth code, when the image's `heights` above the floor are given)."""
    return np.stack(
        [
            grasp_patch(image, heights, u + du, v + dv, theta_deg, size)
            for du, dv in candidate_offsets(spacing, side)
        ]
    )
