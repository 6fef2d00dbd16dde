"""Augmentations of grasp crops, each with the label transform that keeps the grasp the same.

Geometric ones (rotation, mirror) move the angle bin with the image; they are for the GPN alone,
since turning the image also turns the robot's noise. Colour jitter changes nothing the label
depends on: it is what makes a GPN trained in a few homes look at shape rather than at the floor
and object colours of those homes.

Angles run from +u towards +v (clockwise on screen, v down).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from learner.angles import N_BINS, rotated_bin


def rotate(crops: np.ndarray, bins: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Each crop turned about its centre by a random multiple of 10 degrees, its bin shifted to match."""
    side = crops.shape[1]
    steps = rng.integers(N_BINS, size=len(crops))
    centre = ((side - 1) / 2, (side - 1) / 2)  # the middle between pixel centres
    # cv2 turns counter-clockwise on screen for a positive angle; our angles run clockwise on
    # screen, so turning the image by -10*steps adds `steps` bins.
    turned = np.stack([
        cv2.warpAffine(c, cv2.getRotationMatrix2D(centre, -10.0 * k, 1.0), (side, side), borderMode=cv2.BORDER_REPLICATE)
        for c, k in zip(crops, steps)
    ])
    return turned, np.array([rotated_bin(b, k) for b, k in zip(bins, steps)])


def mirrored_bin(index: int) -> int:
    """The bin of a grasp after the image is mirrored left to right: theta -> -theta (mod 180)."""
    return (N_BINS - index) % N_BINS


def mirror(crops: np.ndarray, bins: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Half of the crops mirrored left to right about their centre column, bins mirrored to match."""
    flip = rng.random(len(crops)) < 0.5
    out = crops.copy()
    out[flip] = crops[flip][:, :, ::-1]
    return out, np.where(flip, (N_BINS - bins) % N_BINS, bins)


def jitter_colour(images: torch.Tensor, rng: np.random.Generator, strength: float = 0.3) -> torch.Tensor:
    """(B, 3, H, W) in [-0.5, 0.5]: per image, channels shuffled, then gain, contrast and brightness.

    Shuffling the channels keeps every edge and shading an object has while making its colour
    (and the floor's) no clue to the outcome.
    """
    b = images.shape[0]
    perm = np.stack([rng.permutation(3) for _ in range(b)])
    idx = torch.from_numpy(perm)[:, :, None, None].expand(-1, -1, *images.shape[2:])
    x = images.gather(1, idx) + 0.5
    gain = torch.from_numpy(rng.uniform(1 - strength, 1 + strength, (b, 3, 1, 1))).float()
    contrast = torch.from_numpy(rng.uniform(1 - strength, 1 + strength, (b, 1, 1, 1))).float()
    bright = torch.from_numpy(rng.uniform(-strength / 3, strength / 3, (b, 1, 1, 1))).float()
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x * gain - mean) * contrast + mean + bright
    return x.clamp_(0.0, 1.0).sub_(0.5).contiguous(memory_format=torch.channels_last)
