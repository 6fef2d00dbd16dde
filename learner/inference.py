"""Choosing grasps with a trained model: what the agents run.

Every patch window on a grid over the image is scored at all 18 angles in one dense pass of the
GPN (shifted copies of the image give a finer grid); candidates outside the detected objects are
dropped; the best one wins, or, while collecting, sometimes one of the top few (exploration).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from learner.angles import angle_of_bin
from learner.data import to_tensor
from learner.networks import RobustGrasp
from learner.patches import candidate_offsets


@dataclass(frozen=True)
class Grasp:
    u: float
    v: float
    angle_bin: int
    probability: float

    @property
    def theta_deg(self) -> float:
        return angle_of_bin(self.angle_bin)


class GraspPolicy:
    def __init__(self, model: RobustGrasp, *, version: str | None = None, grid_step: int = 4, epsilon: float = 0.0, top_k: int = 5, seed: int | None = None) -> None:
        self.model = model.eval()
        self.version = version
        self.grid_step = grid_step
        self.epsilon = epsilon
        self.top_k = top_k
        self.rng = np.random.default_rng(seed)

    @torch.no_grad()
    def score(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Success probabilities (N, 18) of patches centred at `centres` (N, 2) on a grid over the image."""
        c = self.model.config
        half = c.patch_size // 2
        padded = cv2.copyMakeBorder(rgb, half, half, half, half, cv2.BORDER_REPLICATE)
        step = c.spacing
        shifts = [(du, dv) for dv in range(0, step, self.grid_step) for du in range(0, step, self.grid_step)]
        hp, wp = padded.shape[0] - step, padded.shape[1] - step
        batch = torch.stack([to_tensor(padded[dv : dv + hp, du : du + wp]) for du, dv in shifts])
        probs = torch.sigmoid(self.model.gpn.dense(batch))  # (S, 18, h, w)
        centres, scores = [], []
        h, w = probs.shape[2:]
        vs, us = np.mgrid[0:h, 0:w]
        for s, (du, dv) in enumerate(shifts):
            centres.append(np.stack([us.ravel() * step + du, vs.ravel() * step + dv], 1))
            scores.append(probs[s].reshape(18, -1).T.numpy())
        return np.concatenate(centres).astype(float), np.concatenate(scores)

    def choose(self, rgb: np.ndarray, objects: Sequence[tuple[float, float, float, float]] = (), robot_id: str | None = None, correct_for_robot: bool = False) -> Grasp:
        centres, scores = self.score(rgb)
        if objects:
            inside = np.zeros(len(centres), bool)
            for u0, v0, u1, v1 in objects:
                inside |= (centres[:, 0] >= u0) & (centres[:, 0] < u1) & (centres[:, 1] >= v0) & (centres[:, 1] < v1)
            if inside.any():
                centres, scores = centres[inside], scores[inside]
        if correct_for_robot and robot_id is not None:
            centres = centres - self.expected_shift(rgb, centres, robot_id)
        flat = np.argsort(scores.ravel())[::-1]
        pick = flat[0]
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            pick = flat[self.rng.integers(min(self.top_k, len(flat)))]
        i, b = divmod(int(pick), scores.shape[1])
        h, w = rgb.shape[:2]
        return Grasp(float(np.clip(centres[i, 0], 0, w - 1)), float(np.clip(centres[i, 1], 0, h - 1)), b, float(scores[i, b]))

    @torch.no_grad()
    def expected_shift(self, rgb: np.ndarray, centres: np.ndarray, robot_id: str) -> np.ndarray:
        """NMN's expected executed offset (pixels) for each commanded centre of this robot."""
        c = self.model.config
        h, w = rgb.shape[:2]
        scene = to_tensor(cv2.resize(rgb, (c.scene_size, c.scene_size), interpolation=cv2.INTER_AREA))[None].expand(len(centres), -1, -1, -1)
        onehot = self.model.robot_onehot([robot_id] * len(centres))
        uv = torch.tensor(centres / [w, h], dtype=torch.float32)
        noise = self.model.nmn(scene, onehot, uv).exp().numpy()
        return noise @ candidate_offsets(c.spacing)
