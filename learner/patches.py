"""The 9 candidate patches and cropping them from a scene.

Candidate 0 is the commanded (noisy) patch; 1..8 are its neighbours on a 3x3 grid `spacing`
pixels apart, in ring order (+1,0) (+1,+1) (0,+1) (-1,+1) (-1,0) (-1,-1) (0,-1) (+1,-1) in units
of spacing (u right, v down). On a grid, all 9 are windows of one region of side
patch + 2 x spacing, which a convolutional network scores in one pass.
"""

from __future__ import annotations

import numpy as np

GRID = ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
N_CANDIDATES = 9


def candidate_offsets(spacing: float) -> np.ndarray:
    """(9, 2) offsets (du, dv) in pixels of the candidate centres from the commanded one."""
    return np.array(GRID, float) * spacing


def crop(image: np.ndarray, u: float, v: float, size: int) -> np.ndarray:
    """The size x size window of `image` centred at (u, v), replicating the border outside it."""
    h, w = image.shape[:2]
    u0 = int(round(u - size / 2))
    v0 = int(round(v - size / 2))
    us = np.clip(np.arange(u0, u0 + size), 0, w - 1)
    vs = np.clip(np.arange(v0, v0 + size), 0, h - 1)
    return image[vs[:, None], us[None, :]]


def windows(region_chw: "np.ndarray", patch: int, spacing: int) -> list:
    """The 9 candidate patches cut out of a region, in candidate order (for the naive path)."""
    out = []
    for du, dv in GRID:
        top = spacing + dv * spacing
        left = spacing + du * spacing
        out.append(region_chw[..., top : top + patch, left : left + patch])
    return out
