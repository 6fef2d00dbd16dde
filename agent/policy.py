"""How an agent chooses its next grasp.

`RandomGraspPolicy` is the paper's data-collection policy: a random detected object (or a random
pixel when there is no detector), a random point on it, a random angle bin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from agent.robot import Observation

N_ANGLE_BINS = 18


def angle_of_bin(index: int) -> float:
    """Degrees of angle bin `index`: 18 bins, 10 degrees apart, from -90 to +80."""
    return -90.0 + 10.0 * index


@dataclass(frozen=True)
class GraspChoice:
    u: float
    v: float
    angle_bin: int
    probability: float | None = None  # the policy's success estimate, when it has one

    @property
    def theta_deg(self) -> float:
        return angle_of_bin(self.angle_bin)


class GraspPolicy(Protocol):
    version: str | None  # the model version, None for a non-learned policy

    def choose(self, observation: Observation, robot_id: str) -> GraspChoice: ...


class RandomGraspPolicy:
    version: str | None = None

    def __init__(self, seed: int | list[int] | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def choose(self, observation: Observation, robot_id: str) -> GraspChoice:
        h, w = observation.rgb.shape[:2]
        if observation.objects:
            u0, v0, u1, v1 = observation.objects[self.rng.integers(len(observation.objects))]
            u = self.rng.uniform(u0, u1)
            v = self.rng.uniform(v0, v1)
        else:
            u, v = self.rng.uniform(0, w), self.rng.uniform(0, h)
        u = float(np.clip(u, 0, w - 1))
        v = float(np.clip(v, 0, h - 1))
        return GraspChoice(u, v, int(self.rng.integers(N_ANGLE_BINS)))
