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


def model_and_scenes(n: int, **config: object) -> tuple[RobustGrasp, list[np.ndarray]]:
    torch.manual_seed(0)
    model = RobustGrasp(ModelConfig(robot_ids=["r0", "r1"], **config)).eval()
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


def test_a_scene_met_again_gets_its_own_scores_and_another_scene_or_boxes_are_judged_anew() -> None:
    model, (a, b) = model_and_scenes(2)
    planner = GraspPlanner(model, scores=ScoreCache(model))
    planner.score(a, BOXES)
    planner.score(b, BOXES)
    planner.score(a, BOXES[:1])
    assert planner.scores.misses == 3 and planner.scores.hits == 0
    centres, scores = planner.score(a, BOXES)
    assert planner.scores.hits == 1
    alone_centres, alone_scores = GraspPlanner(model).score(a, BOXES)
    np.testing.assert_array_equal(centres, alone_centres)
    np.testing.assert_array_equal(scores, alone_scores)
    with pytest.raises(ValueError):
        scores[0, 0] = 1.0  # every policy reads the same arrays: none may change them


def test_a_depth_model_judges_another_depth_image_anew_and_an_rgb_model_ignores_it() -> None:
    model, (rgb,) = model_and_scenes(1, depth=True)
    near, far = np.full((64, 64), 0.8, np.float32), np.full((64, 64), 0.9, np.float32)
    far[20:40, 20:40] = 0.7
    planner = GraspPlanner(model, scores=ScoreCache(model))
    planner.score(rgb, BOXES, near)
    _, scores = planner.score(rgb, BOXES, far)
    assert planner.scores.misses == 2
    np.testing.assert_array_equal(scores, GraspPlanner(model).score(rgb, BOXES, far)[1])
    rgb_model, _ = model_and_scenes(0)
    rgb_cache = ScoreCache(rgb_model)
    assert rgb_cache.key(rgb, BOXES, near, 4) == rgb_cache.key(rgb, BOXES, far, 4)
    assert rgb_cache.key(rgb, BOXES, None, 4) != rgb_cache.key(rgb, BOXES, None, 16)


def test_the_cache_keeps_the_scenes_met_last_and_belongs_to_one_model() -> None:
    model, (a, b, c) = model_and_scenes(3)
    cache = ScoreCache(model, size=2)
    planner = GraspPlanner(model, scores=cache)
    planner.score(a, BOXES)
    planner.score(b, BOXES)
    planner.score(a, BOXES)  # met again: now the newest
    planner.score(c, BOXES)  # b, the one met longest ago, goes
    assert len(cache) == 2 and (cache.hits, cache.misses) == (1, 3)
    planner.score(a, BOXES)
    planner.score(b, BOXES)
    assert (cache.hits, cache.misses) == (2, 4)
    other = RobustGrasp(ModelConfig(robot_ids=["r0", "r1"]))
    with pytest.raises(LearnerError, match="one model"):
        GraspPlanner(other, scores=cache)
