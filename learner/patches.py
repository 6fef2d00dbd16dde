"""Grasp patches: cut from the scene turned so that the grasp closes along the patch's u axis.

A grasp is a point and an angle. The GPN sees the patch centred at the point and turned by the
angle (its "canonical" patch), so that one network judges every angle: what it learns from a
grasp at 30 degrees serves one at 120 degrees on a turned object. (Measured: with one output per
angle bin on unturned patches, the paper's head, held-out AUC in unseen homes was 0.70 on 16,000
episodes; on turned patches 0.76; docs/learning.md.)

The 9 candidate patches of the noise model are the commanded point (index 0) and its 8
neighbours on a 3x3 grid `spacing` pixels apart in the image, in ring order (+1,0) (+1,+1)
(0,+1) (-1,+1) (-1,0) (-1,-1) (0,-1) (+1,-1) in units of spacing (u right, v down); each is
turned by the grasp's angle about its own centre. The grid is in the image, where the robot's
error is.

Pixel coordinates are continuous: pixel i covers [i, i + 1), so its centre is at i + 0.5.
Angles run from +u towards +v (clockwise on screen, v down).
"""

from __future__ import annotations

import cv2
import numpy as np

GRID = ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
N_CANDIDATES = 9


def candidate_offsets(spacing: float) -> np.ndarray:
    """(9, 2) offsets (du, dv) in pixels of the candidate centres from the commanded one."""
    return np.array(GRID, float) * spacing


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


def candidate_patches(
    image: np.ndarray, u: float, v: float, theta_deg: float, size: int, spacing: float
) -> np.ndarray:
    """(9, size, size, C): the canonical patch of each candidate centre, in candidate order."""
    return np.stack(
        [canonical_patch(image, u + du, v + dv, theta_deg, size) for du, dv in candidate_offsets(spacing)]
    )
