"""A trained Robust-Grasp model as the agent's grasp policy, with exploration for collection."""

from __future__ import annotations

from pathlib import Path

from agent.policy import GraspChoice
from agent.robot import Observation
from learner.inference import GraspPlanner, correctable_robots
from learner.weights import load


class LearnedPolicy:
    """Best-scoring grasp on the detected objects; with probability `epsilon`, one of the top few.

    With `correct_execution`, the commanded pixel is moved against this robot's error as the NMN
    predicts it, so that the grasp lands where the GPN wanted it (the paper drops the NMN at run
    time; a fleet that knows its robots can use it).
    """

    def __init__(
        self,
        manifest_path: Path,
        *,
        expected_sha256: str | None = None,
        epsilon: float = 0.2,
        top_k: int = 10,
        correct_execution: bool = True,
        seed: int | None = None,
    ) -> None:
        model, manifest = load(manifest_path, expected_sha256=expected_sha256)
        self.version: str | None = manifest["version"]
        self.correct_execution = correct_execution
        self.inner = GraspPlanner(
            model,
            version=self.version,
            epsilon=epsilon,
            top_k=top_k,
            seed=seed,
            correct_robots=correctable_robots(manifest.get("metrics", {})),
        )

    def choose(self, observation: Observation, robot_id: str) -> GraspChoice:
        g = self.inner.choose(
            observation.rgb,
            observation.objects,
            robot_id=robot_id,
            correct_for_robot=self.correct_execution,
            depth=observation.depth,
            now=observation.time,
        )
        return GraspChoice(g.u, g.v, g.angle_bin, g.probability)
