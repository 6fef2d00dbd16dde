"""The cross-fitted order of training (TrainConfig.crossfit_folds): the NMN warms up on scores from
GPNs that never saw the scored robot's grasps, then the GPN learns on the patches it names."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import make_dataset

from learner.config import ModelConfig
from learner.data import CropCache
from learner.evaluate import evaluate
from learner.networks import RobustGrasp
from learner.train import TrainConfig, _draw, crossfit_probabilities, gpn_probabilities, train
from learner.weights import state_equal

ROBOTS = {"r0": (0, 0), "r1": (8, 0), "r2": (0, 0), "r3": (0, 8)}


def test_folds_are_none_or_at_least_two_and_need_the_warm_up() -> None:
    for folds in (-1, 1):
        with pytest.raises(ValueError, match="crossfit_folds"):
            TrainConfig(crossfit_folds=folds)
    for no_warm_up in (dict(stage2_nmn_warmup=0.0), dict(stage2_epochs=0)):
        with pytest.raises(ValueError, match="warm-up"):
            TrainConfig(crossfit_folds=2, **no_warm_up)
    assert TrainConfig(crossfit_folds=3).crossfit_folds == 3
    for rounds, folds in ((0, 3), (2, 0)):
        with pytest.raises(ValueError, match="crossfit_rounds"):
            TrainConfig(crossfit_folds=folds, crossfit_rounds=rounds)
    assert TrainConfig(crossfit_folds=3, crossfit_rounds=2).crossfit_rounds == 2


def test_draw_takes_each_rows_candidate_by_its_weight() -> None:
    rng = np.random.default_rng(0)
    certain = torch.eye(9)[[4, 0, 8]]
    assert _draw(certain, rng).tolist() == [4, 0, 8]
    halves = torch.zeros(4000, 9)
    halves[:, 2] = halves[:, 6] = 0.5
    drawn = _draw(halves, rng)
    assert set(drawn.tolist()) == {2, 6} and abs((drawn == 2).mean() - 0.5) < 0.05


def test_a_picked_candidate_is_that_candidates_patch(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 12, robots=ROBOTS)
    cache = CropCache(records, tmp_path / "blobs", ModelConfig(robot_ids=sorted(ROBOTS)), tmp_path / "crops")
    pick = np.arange(12) % 9
    rows = np.array([7, 1, 10, 4])  # the batch comes in the cache's order: 1, 4, 7, 10
    every = cache.batch(np.arange(12))["patches"]
    picked = cache.batch(rows, patches="picked", pick=pick)["patches"]
    assert torch.equal(picked, every[[1, 4, 7, 10], [1, 4, 7, 1]])
    assert torch.equal(cache.batch(rows, patches="commanded")["patches"], every[[1, 4, 7, 10], 0])
    for patches, given in (("commanded", pick), ("picked", None)):
        with pytest.raises(ValueError, match="picked"):
            cache.batch(rows, patches=patches, pick=given)


def test_the_gpn_scores_rows_in_the_order_asked(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 10, robots=ROBOTS)
    cache = CropCache(records, tmp_path / "blobs", ModelConfig(robot_ids=sorted(ROBOTS)), tmp_path / "crops")
    gpn = RobustGrasp(cache.config).gpn
    every = gpn_probabilities(gpn, cache, "cpu")
    assert torch.equal(gpn_probabilities(gpn, cache, "cpu", rows=np.array([8, 2, 5])), every[[8, 2, 5]])


def test_cross_fitting_warms_the_nmn_up_before_the_gpn_learns(tmp_path: Path) -> None:
    """The order of the stages, each fold's GPN first; and a model of one robot, which no other
    robot's GPN could score, is trained in the paper's order, bit for bit, with a warning."""
    records = make_dataset(tmp_path, 96, robots=ROBOTS)
    blobs = tmp_path / "blobs"
    stages: list[str] = []

    def progress(stage: str, epoch: int, epochs: int, loss: float, rate: float) -> None:
        stages.append(f"{stage} {epoch}/{epochs}")

    how = TrainConfig(stage1_epochs=1, stage2_epochs=2, batch_size=32, workers=0, crossfit_folds=4)
    model, curves = train(records, blobs, ModelConfig(), how, progress)
    assert stages == [
        *(f"stage 1 (GPN of fold {f} of 4) 1/1" for f in (1, 2, 3, 4)),
        "stage 2 (NMN, GPN fixed) 1/2",
        "stage 1 (GPN on the NMN's patches) 1/1",
        "stage 2 (GPN+NMN) 2/2",
    ]
    assert len(curves["stage1"]) == 1 and len(curves["stage2"]) == 2
    torch.manual_seed(0)  # the seed's own initial network (learner.train.initial_model)
    untrained = RobustGrasp(model.config)
    assert not torch.equal(next(model.gpn.parameters()), next(untrained.gpn.parameters())), "the GPN learnt"

    stages.clear()
    twice, _ = train(records, blobs, ModelConfig(), replace(how, crossfit_rounds=2), progress)
    assert stages == [
        *(f"stage 1 (GPN of fold {f} of 4) 1/1" for f in (1, 2, 3, 4)),
        "stage 2 (NMN, GPN fixed) 1/2",
        *(f"stage 1 (GPN of fold {f} of 4, round 2) 1/1" for f in (1, 2, 3, 4)),
        "stage 2 (NMN, GPN fixed, round 2) 1/2",
        "stage 1 (GPN on the NMN's patches) 1/1",
        "stage 2 (GPN+NMN) 2/2",
    ]
    assert not state_equal(model, twice), "the second round's scores moved the NMN"

    alone = [r for r in records if r.robot_id == "r1"]
    paper, _ = train(alone, blobs, ModelConfig(), replace(how, crossfit_folds=0))
    with pytest.warns(UserWarning, match="one robot"):
        cut, _ = train(alone, blobs, ModelConfig(), how)
    assert state_equal(paper, cut)


def test_a_robots_scores_come_from_gpns_that_never_saw_its_grasps(tmp_path: Path) -> None:
    """Flip every label of r1: the scores of r1's fold (r1 and r3, robots dealt to two folds in
    turn) stay bit for bit, since the GPN that scores them trained on r0 and r2 alone; the other
    fold's scores move, since their GPN trained on r1's grasps."""
    records = make_dataset(tmp_path, 160, robots=ROBOTS)
    flipped = [replace(r, success=not r.success) if r.robot_id == "r1" else r for r in records]
    config = TrainConfig(stage1_epochs=1, batch_size=32, workers=0, crossfit_folds=2)
    scores = []
    for i, recs in enumerate((records, flipped)):
        cache = CropCache(recs, tmp_path / "blobs", ModelConfig(robot_ids=sorted(ROBOTS)), tmp_path / f"c{i}")
        before = torch.random.get_rng_state()
        scores.append(crossfit_probabilities(cache, config, folds=2))
        assert torch.equal(torch.random.get_rng_state(), before), "torch's stream is left as it was"
    fold = np.array([r.robot_id in ("r1", "r3") for r in records])
    assert scores[0].shape == (160, 9)
    assert torch.equal(scores[0][fold], scores[1][fold])
    assert not torch.allclose(scores[0][~fold], scores[1][~fold])


def test_a_later_rounds_gpns_learn_the_other_folds_at_the_nmns_patches(tmp_path: Path) -> None:
    """Round 2's fold GPNs train on patches drawn from the NMN's distribution (`picks`): moving r1's
    picks leaves the scores of r1's fold (r1 and r3) bit for bit, and moves the other fold's,
    whose GPN trained on r1's grasps at those patches."""
    records = make_dataset(tmp_path, 160, robots=ROBOTS)
    cache = CropCache(records, tmp_path / "blobs", ModelConfig(robot_ids=sorted(ROBOTS)), tmp_path / "c")
    config = TrainConfig(stage1_epochs=1, batch_size=32, workers=0, crossfit_folds=2)
    r1 = np.array([r.robot_id == "r1" for r in records])
    commanded = torch.eye(9)[[0] * len(records)]
    moved = commanded.clone()
    moved[r1] = torch.eye(9)[4]
    scores = [crossfit_probabilities(cache, config, 2, picks=p, round_=2) for p in (commanded, moved)]
    fold = np.array([r.robot_id in ("r1", "r3") for r in records])
    assert torch.equal(scores[0][fold], scores[1][fold])
    assert not torch.allclose(scores[0][~fold], scores[1][~fold])


@pytest.mark.slow
def test_a_biased_robot_whose_camera_tells_it_apart_keeps_its_error_out_of_the_gpn(tmp_path: Path) -> None:
    """r1 misses by one candidate, and its camera tints its images: a GPN trained on r1's grasps
    at their commanded patches can learn r1's error as what a good grasp looks like in a tinted
    image. In the paper's order it does, and r1's NMN is left at "no error". With one robot out at
    a time (three folds for three robots), r1's NMN names its candidate, and the accurate robots'
    stay at theirs. With two folds, the accurate robots' fold would be scored by a GPN of r1's
    grasps alone, which names r1's error for them: a robot is judged only by GPNs of most others."""
    robots, tint = {"r0": (0, 0), "r1": (8, 0), "r2": (0, 0)}, {"r1": (120, 0, 0)}
    records = make_dataset(tmp_path / "train", 1500, robots=robots, tint=tint)
    test_records = make_dataset(tmp_path / "test", 300, seed=1, robots=robots, tint=tint)
    top1 = {}
    for folds in (0, 3):
        how = TrainConfig(
            stage1_epochs=6, stage2_epochs=6, workers=0, turn=False, seed=0, crossfit_folds=folds
        )
        model, _ = train(records, tmp_path / "train" / "blobs", ModelConfig(), how)
        recovery = evaluate(model, test_records, tmp_path / "test" / "blobs").recovery
        top1[folds] = {robot: recovery[robot].top1 for robot in robots}
    assert top1[0]["r1"] < 0.2, top1
    assert min(top1[3].values()) > 0.8, top1
