"""Choosing grasps with a trained model: what the agents run.

Candidate points on a grid over the detected objects (the whole image when there are none), each
at all 18 angle bins: the canonical patch of every (point, angle) is cut exactly as in training
(learner/patches.py) and scored by the GPN in batches; the best one wins, or, while collecting,
sometimes one of the top few (exploration).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from learner.angles import N_BINS, angle_of_bin
from learner.data import to_batch, to_tensor
from learner.errors import LearnerError
from learner.grasp_image import GraspImage
from learner.networks import PATCHES_PER_PASS, RobustGrasp
from learner.patches import candidate_offsets
from learner.score_cache import Box, ScoreCache

# Correct a robot's execution only while the NMN gives its commanded patch less than this weight.
STAY_THRESHOLD = 0.5


@dataclass(frozen=True)
class Grasp:
    u: float
    v: float
    angle_bin: int
    probability: float

    @property
    def theta_deg(self) -> float:
        return angle_of_bin(self.angle_bin)


def grid_points(width: int, height: int, step: float, boxes: Sequence[Box] = ()) -> np.ndarray:
    """(N, 2) pixel centres `step` apart inside the boxes (the whole image when there are none)."""
    areas = boxes or [(0.0, 0.0, float(width), float(height))]
    points = set()
    for u0, v0, u1, v1 in areas:
        us = [u for u in np.arange(np.floor(u0 / step) * step + step / 2, min(u1, width), step) if u >= u0]
        vs = [v for v in np.arange(np.floor(v0 / step) * step + step / 2, min(v1, height), step) if v >= v0]
        if us and vs:
            points.update((float(u), float(v)) for u in us for v in vs)
        else:  # a box smaller than the grid still gets its centre
            points.add(((u0 + u1) / 2, (v0 + v1) / 2))
    return np.array(sorted(points), float).reshape(-1, 2)


class GraspPlanner:
    """Chooses the best-scoring grasp in an image with a trained model: the learner's half of a
    grasp policy. The agent's `GraspPolicy` (agent/policy.py) is what an agent calls;
    agent/learned_policy.py adapts a planner to it, and the experiments call a planner directly."""

    def __init__(
        self,
        model: RobustGrasp,
        *,
        version: str | None = None,
        grid_step: float = 4,
        epsilon: float = 0.0,
        top_k: int = 5,
        seed: int | None = None,
        correct_robots: Collection[str] | None = None,
        scores: ScoreCache | None = None,
        batch_size: int = PATCHES_PER_PASS,
    ) -> None:
        if scores is not None and scores.model is not model:
            raise LearnerError("a score cache holds one model's scores: give the planner that model's")
        self.model = model.eval()
        # Shared by the planners of one model that judge the same scenes (learner/score_cache.py).
        self.scores = scores
        self.version = version
        # The robots whose correction held-out evidence supports (`correctable_robots`); None:
        # the model carries no such evidence, and the NMN's own confidence decides.
        self.correct_robots = None if correct_robots is None else frozenset(correct_robots)
        self.grid_step = grid_step
        self.batch_size = batch_size
        self.epsilon = epsilon
        self.top_k = top_k
        self.rng = np.random.default_rng(seed)

    @torch.no_grad()
    def score(
        self, rgb: np.ndarray, boxes: Sequence[Box] = (), depth: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 2) on the grid and the success probability (N, 18) of a grasp there at each
        angle bin. `depth` (HxW metres) is needed by a model that judges by depth."""
        # No detector: a coarse grid over everything (every point costs 18 patches through the GPN).
        step = self.grid_step if boxes else 4 * self.grid_step
        key = None
        if self.scores is not None:
            key = self.scores.key(rgb, boxes, depth, step)
            if (known := self.scores.get(key)) is not None:
                return known
        image = GraspImage.of(rgb, depth, self.model.config)
        h, w = rgb.shape[:2]
        centres = grid_points(w, h, step, boxes)
        patches = np.stack([image.patch(u, v, angle_of_bin(b)) for u, v in centres for b in range(N_BINS)])
        logits = torch.cat(
            [
                self.model.gpn(to_batch(patches[i : i + self.batch_size]))
                for i in range(0, len(patches), self.batch_size)
            ]
        )
        scored = centres, torch.sigmoid(logits).view(len(centres), N_BINS).numpy()
        return scored if key is None else self.scores.put(key, scored)

    def choose(
        self,
        rgb: np.ndarray,
        objects: Sequence[Box] = (),
        robot_id: str | None = None,
        correct_for_robot: bool = False,
        depth: np.ndarray | None = None,
        now: float | None = None,
    ) -> Grasp:
        """The best grasp; `now` (the robot's fleet clock) dates the robot's error for a model with
        a drift term (none: as it was at the newest training grasp)."""
        centres, scores = self.score(rgb, objects, depth)
        if correct_for_robot and robot_id is not None:
            centres = centres - self.correction(rgb, centres, robot_id, now)
        flat = np.argsort(scores.ravel())[::-1]
        pick = flat[0]
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            pick = flat[self.rng.integers(min(self.top_k, len(flat)))]
        i, b = divmod(int(pick), scores.shape[1])
        h, w = rgb.shape[:2]
        return Grasp(
            float(np.clip(centres[i, 0], 0, w - 1)),
            float(np.clip(centres[i, 1], 0, h - 1)),
            b,
            float(scores[i, b]),
        )

    def correction(
        self, rgb: np.ndarray, centres: np.ndarray, robot_id: str, now: float | None = None
    ) -> np.ndarray:
        """The shift (pixels) to command against, per centre: the NMN's expected offset where it is
        confident the robot does not grasp where it is told, and none otherwise.

        Do no harm: a robot unknown to the NMN gets the prior shared by all robots (mostly the
        biased ones'), not an error of its own, so it is never corrected. A known robot is corrected
        only where its held-out grasps showed that its error model predicts them better than "no
        error" (`correct_robots`, from the model's manifest); a model without that evidence
        corrects a robot only while its commanded patch keeps less than half the NMN's weight.
        (Measured: a robot missing by 2.5 px, which outcomes barely reveal, was given a 5.6 px
        shift in another direction, and correcting it cut its live success; docs/results.md.)
        """
        if robot_id not in self.model.config.robot_ids:
            return np.zeros_like(centres)
        if self.correct_robots is not None and robot_id not in self.correct_robots:
            return np.zeros_like(centres)
        shift, stay = self._shift_and_stay(rgb, centres, robot_id, now)
        if self.correct_robots is not None:
            return shift
        return shift if float(stay.mean()) < STAY_THRESHOLD else np.zeros_like(centres)

    def expected_shift(
        self, rgb: np.ndarray, centres: np.ndarray, robot_id: str, now: float | None = None
    ) -> np.ndarray:
        """NMN's expected executed offset (pixels) for each commanded centre of this robot."""
        return self._shift_and_stay(rgb, centres, robot_id, now)[0]

    @torch.no_grad()
    def _shift_and_stay(
        self, rgb: np.ndarray, centres: np.ndarray, robot_id: str, now: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """NMN's expected offset (N, 2) per centre, and its probability (N,) of the commanded patch."""
        c = self.model.config
        h, w = rgb.shape[:2]
        scene = to_tensor(cv2.resize(rgb, (c.scene_size, c.scene_size), interpolation=cv2.INTER_AREA))[
            None
        ].expand(len(centres), -1, -1, -1)
        onehot = self.model.robot_onehot([robot_id] * len(centres))
        uv = torch.tensor(centres / [w, h], dtype=torch.float32)
        age = torch.from_numpy(c.age(np.full(len(centres), c.trained_until if now is None else now)))
        noise = self.model.nmn(scene, onehot, uv, age).exp().numpy()
        return noise @ candidate_offsets(c.spacing, c.grid), noise[:, 0]


EVIDENCE_HI = "nmn_evidence_hi/"


def correctable_robots(metrics: Mapping[str, float]) -> set[str] | None:
    """The robots a model's manifest shows correction is supported for: the upper end of the
    interval of (Robust-Grasp minus no-error) held-out log-loss below zero. None where the
    manifest carries no such evidence (an older model)."""
    his = {k.removeprefix(EVIDENCE_HI): v for k, v in metrics.items() if k.startswith(EVIDENCE_HI)}
    if not his:
        return None
    return {robot for robot, hi in his.items() if hi < 0}
