"""A trained Robust-Grasp model as the agent's grasp policy, with exploration for collection."""

from __future__ import annotations

from pathlib import Path

from agent.policy import GraspChoice
from agent.robot import Observation
from learner.inference import GraspPolicy as ModelPolicy
from learner.weights import load


class LearnedPolicy:
    """Best-scoring grasp on the detected objects; with probability `epsilon`, one of the top few."""

    def __init__(self, manifest_path: Path, *, expected_sha256: str | None = None, epsilon: float = 0.2, top_k: int = 10, seed: int | None = None) -> None:
        model, manifest = load(manifest_path, expected_sha256=expected_sha256)
        self.version: str | None = manifest["version"]
        self.inner = ModelPolicy(model, version=self.version, epsilon=epsilon, top_k=top_k, seed=seed)

    def choose(self, observation: Observation, robot_id: str) -> GraspChoice:
        g = self.inner.choose(observation.rgb, observation.objects, robot_id=robot_id)
        return GraspChoice(g.u, g.v, g.angle_bin, g.probability)
