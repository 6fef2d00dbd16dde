"""Planners of one model sharing a ScoreCache judge each scene once and choose as they would alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.config import ModelConfig
from learner.errors import LearnerError
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from learner.score_cache import ScoreCache

BOXES = [(12.0, 10.0, 40.0, 30.0), (30.0, 36.0, 56.0, 60.0)]


def model_and_scenes(n: int) -> tuple[RobustGrasp, list[np.ndarray]]:
    torch.manual_seed(0)
    model = RobustGrasp(ModelConfig(robot_ids=["r0", "r1"])).eval()
    rng = np.random.default_rng(0)
    return model, [rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(n)]


def gpn_calls(model: RobustGrasp) -> list[int]:
    calls: list[int] = []
    model.gpn.register_forward_hook(lambda *_: calls.append(1))
    return calls


def test_a_second_policy_of_the_model_scores_a_scene_without_the_gpn_and_chooses_alike() -> None:
    model, (rgb,) = model_and_scenes(1)
    calls = gpn_calls(model)
    cache = ScoreCache(model)
    plain = GraspPlanner(model, scores=cache)
    correcting = GraspPlanner(model, scores=cache)
    first = plain.choose(rgb, BOXES, robot_id="r1")
    judged = len(calls)
    assert judged > 0
    again = correcting.choose(rgb, BOXES, robot_id="r1", correct_for_robot=True)
    assert len(calls) == judged, "the second policy ran the GPN on a scene the cache holds"
    assert (cache.hits, cache.misses) == (1, 1)
    alone = GraspPlanner(model).choose(rgb, BOXES, robot_id="r1", correct_for_robot=True)
    assert again == alone
    assert (first.angle_bin, first.probability) == (alone.angle_bin, alone.probability)


def test_another_scene_other_boxes_or_depth_are_judged_anew() -> None:
    model, (a, b) = model_and_scenes(2)
    calls = gpn_calls(model)
    planner = GraspPlanner(model, scores=ScoreCache(model))
    planner.score(a, BOXES)
    n = len(calls)
    planner.score(b, BOXES)
    planner.score(a, BOXES[:1])
    assert len(calls) > n and planner.scores.misses == 3 and planner.scores.hits == 0
    centres, scores = planner.score(a, BOXES)
    assert planner.scores.hits == 1
    with pytest.raises(ValueError):
        scores[0, 0] = 1.0  # every policy reads the same arrays: none may change them
    key_rgb = ScoreCache.key(a, BOXES, None, 4)
    assert key_rgb != ScoreCache.key(a, BOXES, np.ones((64, 64), np.float32), 4)
    assert key_rgb != ScoreCache.key(a, BOXES, None, 16)


def test_the_cache_keeps_its_newest_scenes_and_belongs_to_one_model() -> None:
    model, scenes = model_and_scenes(3)
    cache = ScoreCache(model, size=2)
    planner = GraspPlanner(model, scores=cache)
    for rgb in scenes:
        planner.score(rgb, BOXES)
    assert len(cache) == 2
    planner.score(scenes[0], BOXES)  # the oldest went
    assert cache.hits == 0 and cache.misses == 4
    other = RobustGrasp(ModelConfig(robot_ids=["r0", "r1"]))
    with pytest.raises(LearnerError, match="one model"):
        GraspPlanner(other, scores=cache)
