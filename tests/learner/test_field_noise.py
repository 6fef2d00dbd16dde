"""A noise model with a per-robot field over the image: a robot whose error grows away from the
image centre (a calibration's scale or rotation) is given that error where the grasp is, where the
paper's constant per-robot term can only give its average."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import make_dataset

from learner.calibrate import calibrate, with_robot
from learner.config import ModelConfig
from learner.data import EpisodeRecord
from learner.evaluate import evaluate, field_candidates, noise_recovery
from learner.networks import RobustGrasp
from learner.patches import candidate_offsets, nearest_candidate
from learner.train import TrainConfig, train
from learner.weights import load, save

PIXELS = torch.tensor([[0.1, 0.5], [0.9, 0.5], [0.5, 0.1]])


def _noise(model: RobustGrasp, robots: list[str], pixels: torch.Tensor = PIXELS) -> torch.Tensor:
    scenes = torch.zeros(len(pixels), 3, 32, 32)
    with torch.no_grad():
        return model.nmn(scenes, model.robot_onehot(robots * len(pixels))[: len(pixels)], pixels)


def test_the_field_term_starts_at_zero_and_is_each_robots_own() -> None:
    plain = RobustGrasp(ModelConfig(robot_ids=["a", "b"])).eval()
    model = RobustGrasp(ModelConfig(robot_ids=["a", "b"], pixel_field=True)).eval()
    model.load_state_dict(plain.state_dict(), strict=False)
    # Untrained, the field changes nothing: the prior is the paper's, wherever the grasp is.
    assert torch.allclose(_noise(model, ["a"]), _noise(plain, ["a"]))
    with torch.no_grad():
        model.nmn.robot_field.weight[1, 0] = 4.0  # robot a: candidate 1 (+u) likelier towards +u
    a = _noise(model, ["a"]).exp()
    assert a[1, 1] > a[0, 1] + 0.2, a  # right of centre against left of it
    assert torch.allclose(a[2], _noise(plain, ["a"])[2].exp())  # at the centre column, no change
    # Robot b's field, and the unknown robot's (no one-hot), are untouched by a's.
    assert torch.allclose(_noise(model, ["b"]), _noise(plain, ["b"]))
    unknown = torch.zeros(len(PIXELS), 2)
    with torch.no_grad():
        assert torch.allclose(
            model.nmn(torch.zeros(3, 3, 32, 32), unknown, PIXELS),
            plain.nmn(torch.zeros(3, 3, 32, 32), unknown, PIXELS),
        )


def test_a_new_robot_gets_a_field_of_its_own_and_the_others_keep_theirs(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = RobustGrasp(ModelConfig(robot_ids=["a", "b"], pixel_field=True)).eval()
    with torch.no_grad():
        model.nmn.robot_field.weight.normal_()
    grown = with_robot(model, "new")
    assert grown.nmn.robot_field.weight.shape[1] == 6
    assert not grown.nmn.robot_field.weight[:, 4:].any()
    assert torch.allclose(_noise(grown, ["a"]), _noise(model, ["a"]))
    records = make_dataset(tmp_path, 120, seed=3, robots={"new": (8, 0)})
    calibrated, report = calibrate(model, "new", records, tmp_path / "blobs", epochs=5)
    assert report.new_robot
    field = calibrated.nmn.robot_field.weight
    assert field[:, 4].abs().sum() > 0 and field[:, 5].abs().sum() > 0, "the new robot's field, u and v"
    assert torch.equal(field[:, :4], grown.nmn.robot_field.weight[:, :4]), "and no other robot's"


# The config keys of the formats before /6, as the Fleet of each wrote them (a Fleet refuses a
# key it does not know, so a file in an older format must hold these and no others).
KEYS_4 = {
    "backbone",
    "patch_size",
    "spacing",
    "grid",
    "noise",
    "scene_size",
    "robot_ids",
    "nmn_hidden",
    "robot_dropout",
    "depth",
    "depth_reference",
    "pretrained_path",
}
KEYS_5 = KEYS_4 | {"drift", "drift_origin", "drift_span_s"}


def test_a_field_model_is_written_as_format_6_and_the_others_as_before(tmp_path: Path) -> None:
    model = RobustGrasp(ModelConfig(robot_ids=["a"], pixel_field=True, drift=True, drift_span_s=9.0))
    with torch.no_grad():
        model.nmn.robot_field.weight.normal_()
    manifest = json.loads(save(model, tmp_path, "f1").read_text())
    assert manifest["format"] == "robust-grasp/6" and set(manifest["config"]) == KEYS_5 | {"pixel_field"}
    loaded, _ = load(tmp_path / "f1.json")
    assert loaded.config.pixel_field and loaded.config.drift_span_s == 9.0
    assert torch.equal(loaded.nmn.robot_field.weight, model.nmn.robot_field.weight)
    # Without a field, a drift model stays /5 and a plain one /4, each with its format's keys only.
    for config, fmt, keys in ((ModelConfig(drift=True), "5", KEYS_5), (ModelConfig(), "4", KEYS_4)):
        written = json.loads(save(RobustGrasp(config), tmp_path, f"v{fmt}").read_text())
        assert written["format"] == f"robust-grasp/{fmt}" and set(written["config"]) == keys, written


def test_the_pixel_alone_tells_the_candidate_of_an_error_that_is_a_field_not_of_jitter() -> None:
    """Half a spacing off at the image centre: which candidate a grasp reached is decided by where
    it is when a scale error moves it (the field finds it), by chance when only jitter does."""
    rng = np.random.default_rng(0)
    pixels = rng.uniform(0, 128, (400, 2))
    scaled = np.array([4.0, 0.0]) + 0.1 * (pixels - 64) + rng.normal(0, 0.5, (400, 2))
    jittered = np.array([4.0, 0.0]) + rng.normal(0, 1.5, (400, 2))
    for truth, lo, hi in ((scaled, 0.95, 1.0), (jittered, 0.3, 0.7)):
        true = nearest_candidate(truth, 8.0)
        near = np.linalg.norm(truth - candidate_offsets(8.0)[true], axis=1) <= 8.0 / 3  # well defined
        share = (field_candidates(pixels, truth, 8.0) == true)[near].mean()
        assert near.sum() > 50 and lo <= share <= hi, (near.sum(), share, lo, hi)
    assert field_candidates(pixels[:5], scaled[:5], 8.0) is None


def test_held_out_recovery_reports_what_the_pixel_alone_decides() -> None:
    """noise_recovery fits each robot's field on its own grasps: half a spacing off at the centre,
    a robot with a scale error is told apart by where its grasps are, one with jitter alone is not."""
    rng = np.random.default_rng(1)
    records, noise = [], np.full((900, 9), 1 / 9)
    for i in range(900):
        robot = ("scaled", "jittered", "flat")[i % 3]
        u, v = rng.uniform(0, 128, 2)
        du, dv = {"scaled": (4.0 + 0.1 * (u - 64), 0.0), "jittered": (4.0, 0.0), "flat": (8.0, 0.0)}[robot]
        du, dv = du + rng.normal(0, 1.5 if robot == "jittered" else 0.5), dv + rng.normal(0, 0.5)
        records.append(
            EpisodeRecord(
                f"e{i}", robot, "h", "0" * 64, 128, 128, u, v, 0, True, executed_u=u + du, executed_v=v + dv
            )
        )
    recovery = noise_recovery(records, noise, 8.0)
    assert recovery["scaled"].well_defined_field_top1 > 0.95, recovery["scaled"]
    assert 0.3 < recovery["jittered"].well_defined_field_top1 < 0.7, recovery["jittered"]
    assert recovery["flat"].well_defined_field_top1 == 1.0, recovery["flat"]


@pytest.mark.slow
def test_a_robot_whose_error_grows_across_the_image_is_given_it_where_the_grasp_is(tmp_path: Path) -> None:
    """Robot "s" is half a spacing off (+4 px in u) at the image centre, and its scale error adds a
    fifth of a grasp's distance from the centre: about +1 px at the image's left, +7 at its right,
    near a different candidate on each side. One distribution per robot (the paper's) can only put
    it between them on both sides; the field puts it where it is. (Measured while writing this
    test: the paper's NMN predicted +3.3 px on both sides, errors of 1.9 and 3.5 px.)"""
    robots = {"r0": (0, 0), "s": (4, 0), "r2": (0, 0), "r3": (8, 0)}
    records = make_dataset(tmp_path / "train", 1600, seed=0, robots=robots, scale={"s": 0.2})
    test_records = make_dataset(tmp_path / "test", 1600, seed=1, robots=robots, scale={"s": 0.2})
    config = TrainConfig(stage1_epochs=2, stage2_epochs=4, batch_size=64, workers=0, turn=False, seed=0)
    model, _ = train(records, tmp_path / "train" / "blobs", ModelConfig(pixel_field=True), config)
    sides = [
        [r for r in test_records if r.robot_id == "s" and (r.u < 22 if left else r.u > 42)] for left in (1, 0)
    ]
    left, right = (evaluate(model, side, tmp_path / "test" / "blobs").recovery["s"] for side in sides)
    assert right.true_shift_px[0] - left.true_shift_px[0] > 4.0, (left, right)
    assert left.shift_error_px < 1.5 and right.shift_error_px < 1.5, (left, right)
