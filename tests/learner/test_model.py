"""Robust-Grasp: the marginalization, its reduction to Patch-Grasp, gradients, weights, learning."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from support.synthetic import SHIFTS, make_dataset

from learner.angles import angle_of_bin, bin_of_angle
from learner.augment import turn_half
from learner.calibrate import calibrate
from learner.config import ModelConfig
from learner.data import CropCache, split
from learner.errors import LearnerError, OutdatedWeightsError, WeightsError
from learner.evaluate import evaluate
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp, marginalize
from learner.patches import candidate_offsets, candidate_patches, canonical_patch
from learner.train import TrainConfig, robot_onehot, stage2_loss, train
from learner.weights import load, save, state_equal


def test_angle_bins() -> None:
    assert [angle_of_bin(i) for i in (0, 9, 17)] == [-90.0, 0.0, 80.0]
    assert bin_of_angle(80.0) == 17 and bin_of_angle(90.0) == 0 and bin_of_angle(-94.0) == 0


def test_marginalization_equals_the_sum_on_hand_built_tensors() -> None:
    probs = torch.rand(3, 9)
    noise = torch.softmax(torch.randn(3, 9), 1)
    expected = torch.tensor([sum(float(probs[b, k] * noise[b, k]) for k in range(9)) for b in range(3)])
    assert torch.allclose(marginalize(probs, noise), expected, atol=1e-6)


def test_one_hot_noise_on_the_centre_patch_reduces_to_patch_grasp() -> None:
    config = ModelConfig(robot_ids=["r1"])
    model = RobustGrasp(config).eval()
    patches = torch.randn(5, 9, 3, config.patch_size, config.patch_size)
    probs = torch.sigmoid(model.gpn.candidates(patches))
    centre = torch.zeros(5, 9)
    centre[:, 0] = 1.0
    patch_grasp = torch.sigmoid(model.gpn(patches[:, 0]))
    assert torch.allclose(marginalize(probs, centre), patch_grasp, atol=1e-6)


def test_candidate_patches_are_each_centre_turned_by_the_angle() -> None:
    """A bright dot right of the grasp point (+u): at 0 degrees it lies right of the patch
    centre; at +90 degrees (the grasp closes along +v, down on screen) the patch is turned so
    that +v comes onto +u, and a dot below the point lies right of the centre."""
    image = np.zeros((64, 64, 3), np.uint8)
    image[31:33, 41:43] = 255  # 10 pixels right of (32, 32)
    image[41:43, 31:33] = 128  # 10 pixels below
    flat = canonical_patch(image, 32.0, 32.0, 0.0, 32)
    turned = canonical_patch(image, 32.0, 32.0, 90.0, 32)
    assert (
        flat[15:17, 25:27].min() == 255
        and turned[15:17, 25:27].mean() > 100
        and turned[15:17, 25:27].max() < 200
    )
    # Candidate k is the commanded patch of the point moved by offset k in the image.
    cands = candidate_patches(image, 32.0, 32.0, 30.0, 32, 8)
    for k, (du, dv) in enumerate(candidate_offsets(8)):
        assert np.array_equal(cands[k], canonical_patch(image, 32.0 + du, 32.0 + dv, 30.0, 32))


@pytest.mark.parametrize("patch_size", [8, 16])
def test_a_patch_the_small_backbone_cannot_take_is_refused(patch_size: int) -> None:
    with pytest.raises(LearnerError, match="patch"):
        ModelConfig(patch_size=patch_size)


def test_a_manifest_of_the_older_format_is_refused_with_the_way_out(tmp_path: Path) -> None:
    manifest = save(RobustGrasp(ModelConfig()), tmp_path, "v1")
    data = json.loads(manifest.read_text())
    data["format"] = "robust-grasp/1"
    manifest.write_text(json.dumps(data))
    with pytest.raises(WeightsError, match="retrain with `fleet train`"):
        load(manifest)
    # A newer Fleet's file is not "outdated": retraining would not help this one read it.
    manifest.write_text(json.dumps(data | {"format": "robust-grasp/9"}))
    with pytest.raises(WeightsError, match="not a robust-grasp/8 manifest") as refused:
        load(manifest)
    assert not isinstance(refused.value, OutdatedWeightsError)
    # A /4 file has no drift term, and a /3 one no depth_reference either; their depth models
    # measured from the grasp point, as the default does, so each loads as it was trained.
    depth = json.loads(save(RobustGrasp(ModelConfig(depth=True)), tmp_path, "v2").read_text())
    # No drift or field term: written as /4, without the keys of later formats, which an agent
    # before /5 would refuse.
    assert depth["format"] == "robust-grasp/4"
    later = {
        "drift",
        "drift_origin",
        "drift_span_s",
        "pixel_field",
        "view_channel",
        "parallax_channel",
        "floor_patches",
    }
    assert not (later | {"camera_fov_deg"}) & set(depth["config"])
    manifest.write_text(json.dumps(depth | {"format": "robust-grasp/4"}))
    model, read = load(manifest)
    assert read["format"] == "robust-grasp/4" and not model.config.drift
    del depth["config"]["depth_reference"]
    manifest.write_text(json.dumps(depth | {"format": "robust-grasp/3"}))
    model, read = load(manifest)
    assert read["format"] == "robust-grasp/3" and model.config.depth_reference == "point"


def test_gradients_reach_both_networks_in_stage_2(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 16)
    config = ModelConfig(robot_ids=sorted(SHIFTS))
    model = RobustGrasp(config).train()
    batch = CropCache(records, tmp_path / "blobs", config, tmp_path / "cache").batch(np.arange(16))
    stage2_loss(model, batch, "cpu").backward()
    # The NMN's last layers start at zero (a fixed prior), so the first step's gradient reaches them.
    assert model.nmn.fc[-1].weight.grad.abs().sum() > 0 and model.nmn.robot_skip.weight.grad.abs().sum() > 0
    assert model.gpn.backbone.body[0].weight.grad.abs().sum() > 0


def test_save_load_round_trips_bit_exactly_and_a_wrong_hash_is_refused(tmp_path: Path) -> None:
    model = RobustGrasp(ModelConfig(robot_ids=["a", "b"]))
    with torch.no_grad():
        model.gpn.head[0].bias.add_(1.0)
    manifest = save(model, tmp_path, "v1", metrics={"accuracy": 0.5})
    loaded, meta = load(manifest)
    assert state_equal(model, loaded) and meta["metrics"] == {"accuracy": 0.5}
    assert loaded.config.robot_ids == ["a", "b"]
    data = json.loads(manifest.read_text())
    data["sha256"] = "0" * 64
    manifest.write_text(json.dumps(data))
    with pytest.raises(WeightsError, match="does not match"):
        load(manifest)


def test_tampered_weight_file_is_refused(tmp_path: Path) -> None:
    manifest = save(RobustGrasp(ModelConfig()), tmp_path, "v1")
    weights = tmp_path / "v1.safetensors"
    raw = bytearray(weights.read_bytes())
    raw[-1] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(WeightsError):
        load(manifest)


def test_the_half_turn_augmentation_is_the_grasp_at_the_opposite_angle() -> None:
    """Turning a canonical patch by 180 degrees gives the canonical patch of theta + 180: the
    same grasp, so its label stays."""
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    for theta in (-90.0, -40.0, 0.0, 30.0, 80.0):
        patch = canonical_patch(image, 30.5, 33.5, theta, 32)
        opposite = canonical_patch(image, 30.5, 33.5, theta + 180.0, 32)
        assert np.abs(patch[::-1, ::-1].astype(int) - opposite).max() <= 1
    batch = np.stack([patch] * 64)[:, None]
    out = turn_half(batch, rng)
    turned = [not np.array_equal(o, b) for o, b in zip(out, batch, strict=True)]
    assert 10 < sum(turned) < 54 and all(
        np.array_equal(o[0], patch[::-1, ::-1]) for o, t in zip(out, turned, strict=True) if t
    )


def test_the_gpn_judges_a_grasp_the_same_from_either_side() -> None:
    """In eval mode the GPN scores a grasp by its patch both ways round, so a patch and its half
    turn (the canonical patches of theta and theta + 180, the test above) get one score, while
    one way round they differ."""
    from learner.data import to_batch

    torch.manual_seed(0)
    gpn = RobustGrasp(ModelConfig()).gpn.eval()
    with torch.no_grad():
        gpn.head[-1].weight.mul_(100.0)  # an untrained network is nearly symmetric already
    image = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    patch = canonical_patch(image, 30.5, 33.5, 30.0, 32)
    pair = to_batch(np.stack([patch, patch[::-1, ::-1]]))
    with torch.no_grad():
        one_way, both = gpn.one_way(pair), gpn(pair)
    assert abs(float(one_way[0] - one_way[1])) > 0.01
    assert abs(float(both[0] - both[1])) < 1e-4
    assert torch.allclose(both, one_way.mean().expand(2), atol=1e-5)


def test_split_keeps_held_out_homes_unseen() -> None:
    from learner.data import EpisodeRecord

    recs = [
        EpisodeRecord(f"e{i}", f"r{i % 2}", f"h{i % 3}", "0" * 64, 8, 8, 1, 1, 0, False) for i in range(12)
    ]
    train_set, test_set = split(recs, held_out_homes=["h2"])
    assert {r.home_id for r in test_set} == {"h2"} and "h2" not in {r.home_id for r in train_set}


@pytest.mark.slow
def test_nmn_learns_each_robots_shift_on_synthetic_data(tmp_path: Path) -> None:
    records = make_dataset(tmp_path / "train", 2400, seed=0)
    test_records = make_dataset(tmp_path / "test", 400, seed=1)
    model, curves = train(
        records,
        tmp_path / "train" / "blobs",
        ModelConfig(),
        TrainConfig(stage1_epochs=3, stage2_epochs=6, batch_size=64, workers=0, turn=False, seed=0),
    )
    assert curves["stage2"][-1] < curves["stage2"][0]
    result = evaluate(model, test_records, tmp_path / "test" / "blobs")
    for robot in SHIFTS:
        assert result.recovery[robot].top1 > 0.8, (robot, result.recovery[robot])
    patch_only, _ = train(
        records,
        tmp_path / "train" / "blobs",
        ModelConfig(),
        TrainConfig(
            stage1_epochs=3, stage2_epochs=6, batch_size=64, workers=0, turn=False, seed=0, patch_only=True
        ),
    )
    baseline = evaluate(patch_only, test_records, tmp_path / "test" / "blobs", patch_only=True)
    assert result.accuracy > baseline.accuracy

    # Run-time correction, doing no harm: a shifted robot is moved against its shift; an accurate
    # one, and one the NMN does not know (the shared prior), are left where they are told.
    policy, centres, scene = (
        GraspPlanner(model),
        np.array([[32.0, 32.0], [20.0, 40.0]]),
        np.full((64, 64, 3), 40, np.uint8),
    )
    assert np.allclose(policy.correction(scene, centres, "r1"), SHIFTS["r1"], atol=2.0)
    assert (
        not policy.correction(scene, centres, "r0").any()
        and not policy.correction(scene, centres, "never-seen").any()
    )

    # A robot that joins later, shifted like r1: 200 of its grasps calibrate it alone, in seconds.
    newcomer = make_dataset(tmp_path / "new", 200, seed=2, robots={"r9": SHIFTS["r1"]})
    before = model.nmn(*_nmn_inputs(model, test_records, tmp_path / "test" / "blobs"))
    calibrated, report = calibrate(model, "r9", newcomer, tmp_path / "new" / "blobs")
    assert report.new_robot and report.loss_after < report.loss_before
    assert np.hypot(report.shift_px[0] - SHIFTS["r1"][0], report.shift_px[1] - SHIFTS["r1"][1]) < 1.5, report
    after = calibrated.nmn(*_nmn_inputs(calibrated, test_records, tmp_path / "test" / "blobs"))
    assert torch.allclose(before, after, atol=1e-6), "every other robot's noise model is unchanged"
    assert (
        evaluate(
            calibrated,
            make_dataset(tmp_path / "new-test", 100, seed=3, robots={"r9": SHIFTS["r1"]}),
            tmp_path / "new-test" / "blobs",
        )
        .recovery["r9"]
        .top1
        > 0.8
    )


@torch.no_grad()
def _nmn_inputs(
    model: RobustGrasp, records: list, blobs: Path
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The NMN's inputs for `records` under `model`'s robot ids (one-hot, scene, pixel)."""
    model.eval()
    with tempfile.TemporaryDirectory() as tmp:
        batch = CropCache(records, blobs, model.config, Path(tmp)).batch(
            np.arange(len(records)), patches=None
        )
    return batch["scene"], robot_onehot(batch["robot"], len(model.config.robot_ids)), batch["uv"]


def test_unseen_robot_gets_the_shared_prior_and_inference_works(tmp_path: Path) -> None:
    records = make_dataset(tmp_path, 8)
    model = RobustGrasp(ModelConfig(robot_ids=["r0"])).eval()
    assert model.robot_onehot(["never-seen"]).sum() == 0
    result = evaluate(model, records, tmp_path / "blobs")
    assert result.n == 8
    policy = GraspPlanner(model, epsilon=0.0)
    rgb = np.zeros((64, 64, 3), np.uint8)
    grasp = policy.choose(rgb, objects=[(10, 10, 30, 30)], robot_id="never-seen", correct_for_robot=True)
    assert 0 <= grasp.u < 64 and 0 <= grasp.v < 64 and 0 <= grasp.angle_bin < 18
    centres, scores = policy.score(np.zeros((128, 128, 3), np.uint8))
    assert scores.shape == (len(centres), 18) and len(centres) == 8 * 8  # no detector: every 16 pixels
