"""The discretized grasp angle: 18 bins, 10 degrees apart, from -90 to +80 degrees.

A parallel-jaw grasp at theta is the same grasp as at theta + 180, so angles wrap modulo 180.
"""

from __future__ import annotations

N_BINS = 18
BIN_DEG = 10.0


def angle_of_bin(index: int) -> float:
    return -90.0 + BIN_DEG * (index % N_BINS)


def bin_of_angle(theta_deg: float) -> int:
    return int(round((theta_deg + 90.0) / BIN_DEG)) % N_BINS
