"""The depth a cheap RGB-D camera gives in a sunlit home: the renderer's depth made noisy.

The paper's robots carry commodity RGB-D cameras, and in homes with natural light their depth is
noisy (the reason it gives for DexNet's low success there). A simulated robot's depth image is
what such a sensor reads, so a depth heuristic and a model that judges by depth both see what a
real robot would: per-pixel Gaussian noise, and missing pixels, which the sensor reports as far
away.
"""

from __future__ import annotations

import numpy as np

# Standard deviation of the per-pixel depth noise (metres), and the share of pixels missing.
SIGMA_M = 0.006
DROPOUT = 0.08


def noisy_depth(
    depth: np.ndarray, rng: np.random.Generator, sigma_m: float = SIGMA_M, dropout: float = DROPOUT
) -> np.ndarray:
    """HxW metres: Gaussian noise plus missing pixels (read as the farthest depth in view)."""
    noisy = (depth + rng.normal(0, sigma_m, depth.shape)).astype(np.float32)
    noisy[rng.random(depth.shape) < dropout] = depth.max()
    return noisy
