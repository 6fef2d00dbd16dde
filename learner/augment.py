"""Augmentations of canonical grasp patches that keep the label what it was.

In a canonical patch the grasp closes along the patch's u axis (learner/patches.py). Turning the
patch by 180 degrees is the very same grasp: the jaws are symmetric, and the canonical patch of a
grasp at theta + 180 is exactly the patch at theta turned (tests/sim_fleet/test_conventions.py).
Each candidate is turned about its own centre, so the candidates stay where the noise model
expects them. (A mirror would be a mirrored world, which the simulator cannot build to check.)
Colour jitter changes nothing the outcome depends on: it is what makes a GPN trained in a few
homes look at shape rather than at the colours of those homes.
"""

from __future__ import annotations

import numpy as np
import torch


def turn_half(patches: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(B, ..., P, P, C) uint8: half of the samples' patches turned by 180 degrees."""
    out = patches.copy()
    turn = rng.random(len(patches)) < 0.5
    out[turn] = out[turn][..., ::-1, ::-1, :]
    return out


def jitter_colour(images: torch.Tensor, rng: np.random.Generator, strength: float = 0.3) -> torch.Tensor:
    """(B, ..., C, H, W) in [-0.5, 0.5]: per sample, the colour channels (the first 3) shuffled,
    then gain, contrast and brightness; the channels after RGB (depth, view) are left as they are.

    Shuffling the channels keeps every edge and shading an object has while making its colour
    (and the floor's) no clue to the outcome. All patches of one sample get the same change.
    """
    if images.shape[-3] > 3:
        colour = jitter_colour(images[..., :3, :, :].contiguous(), rng, strength)
        return torch.cat([colour, images[..., 3:, :, :]], dim=-3)
    b = images.shape[0]
    x = images.reshape(b, -1, 3, *images.shape[-2:]) + 0.5  # (B, K, 3, H, W)
    perm = torch.from_numpy(np.stack([rng.permutation(3) for _ in range(b)]))
    x = x.gather(2, perm[:, None, :, None, None].expand_as(x))
    gain = torch.from_numpy(rng.uniform(1 - strength, 1 + strength, (b, 1, 3, 1, 1))).float()
    contrast = torch.from_numpy(rng.uniform(1 - strength, 1 + strength, (b, 1, 1, 1, 1))).float()
    bright = torch.from_numpy(rng.uniform(-strength / 3, strength / 3, (b, 1, 1, 1, 1))).float()
    mean = x.mean(dim=(2, 3, 4), keepdim=True)
    x = (x * gain - mean) * contrast + mean + bright
    return x.clamp_(0.0, 1.0).sub_(0.5).reshape(images.shape)
