"""Confidence intervals for proportions."""

from __future__ import annotations

import math


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (95% for z = 1.96) of a proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def fmt(successes: int, n: int) -> str:
    lo, hi = wilson(successes, n)
    return f"{100 * successes / max(n, 1):.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] (n={n})"
