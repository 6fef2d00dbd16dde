"""`fleet robots calibrate`: a robot that joined after the last training gets its own noise
parameters in the current model, as a new promoted version (learner/calibrate.py fits them;
tests/learner/test_model.py shows the fit recovers a robot's shift)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch
from conftest import wait_for
from episodes import make_episode

from fleet.admin import registry
from fleet.coordinator.registry import ModelRegistry
from fleet.coordinator.retraining import RetrainConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import load, save


def _fleet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleet", *args], capture_output=True, text=True, timeout=300)


def test_a_new_robot_is_calibrated_into_the_current_model(tmp_path: Path) -> None:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    registry.apply(sessions, registry.simulated_fleet({"r1": "home-a", "r9": "home-b"}))
    store = EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True)
    store.store_batch([make_episode("r9", home_id="home-b", seed=i, success=i % 3 == 0) for i in range(40)])
    models = ModelRegistry(sessions)
    base = save(
        RobustGrasp(ModelConfig(robot_ids=["r1"])),
        tmp_path / "models",
        "v1",
        dataset={"homes": ["home-a"], "robots": ["r1"]},
    )
    models.register(base)
    models.promote("v1")

    too_few = _fleet("robots", "calibrate", "r9", "--episodes", "10", "--data-dir", str(tmp_path))
    assert too_few.returncode == 1 and "at least 20" in too_few.stderr
    done = _fleet("robots", "calibrate", "r9", "--episodes", "30", "--data-dir", str(tmp_path))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "with r9 added on 30 episodes" in done.stdout and "promoted" in done.stdout
    current = models.current()
    assert current.version != "v1" and "r9 calibrated on 30 episodes" in current.note
    model, manifest = load(Path(current.path))
    assert model.config.robot_ids == ["r1", "r9"]
    assert (
        manifest["dataset"]["homes"] == ["home-a", "home-b"]
        and manifest["dataset"]["calibrated_from"] == "v1"
    )
    # The GPN is the base model's, weight for weight.
    old, _ = load(base)
    assert all(
        torch.equal(a, b)
        for a, b in zip(old.gpn.state_dict().values(), model.gpn.state_dict().values(), strict=True)
    )
    engine.dispose()


def test_the_coordinator_calibrates_a_robot_it_does_not_know_once_it_has_grasped_enough(
    tmp_path: Path, endpoint: str
) -> None:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    registry.apply(sessions, registry.simulated_fleet({"r1": "home-a", "r9": "home-b"}))
    EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True).store_batch(
        [make_episode("r9", home_id="home-b", seed=i) for i in range(30)]
    )
    models = ModelRegistry(sessions)
    models.register(
        save(
            RobustGrasp(ModelConfig(robot_ids=["r1"])),
            tmp_path / "models",
            "v1",
            dataset={"homes": ["home-a"]},
        )
    )
    models.promote("v1")
    engine.dispose()
    # Retraining on, but not due (it needs 10,000 new episodes); calibration after 25 grasps.
    config = CoordinatorConfig(
        data_dir=tmp_path,
        listen=[endpoint],
        tick_s=0.2,
        retrain=RetrainConfig(after_episodes=10_000, min_episodes=10_000, calibrate_after=25),
    )
    with Coordinator(config) as coordinator:
        current = wait_for(
            lambda: (m := coordinator.registry.current()) is not None and m.version != "v1" and m,
            60,
            "the calibrated model",
        )
    assert "r9 calibrated on 25 episodes" in current.note and load(Path(current.path))[
        0
    ].config.robot_ids == ["r1", "r9"]


def test_a_known_robot_is_recalibrated_only_if_it_predicts_its_newest_grasps_better(tmp_path: Path) -> None:
    """Recalibration (a drifting robot) holds its newest grasps out of the fit: a fit that does
    not predict them better than the current model is not even registered."""
    from fleet.calibration import calibrate_robot

    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    registry.apply(sessions, registry.simulated_fleet({"r9": "home-b"}))
    store = EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True)
    # What the robot did before (all failures) and what it does now (all successes): a fit on the
    # first four fifths learns the past, which the newest fifth contradicts.
    store.store_batch(
        [make_episode("r9", home_id="home-b", seed=i, success=i >= 40, time=1000.0 + i) for i in range(50)]
    )
    # An untrained GPN scores every candidate alike, leaving a noise fit nothing to choose: make
    # its scores spread (0.01 to 0.99), so that where the robot's grasps land matters.
    model = RobustGrasp(ModelConfig(robot_ids=["r9"]))
    with torch.no_grad():
        model.gpn.head[-1].weight.mul_(300.0)
    models = ModelRegistry(sessions)
    models.register(save(model, tmp_path / "models", "v1", dataset={}))
    models.promote("v1")
    kwargs = dict(episodes=50, promote=False, check_share=0.2)
    stale = calibrate_robot(sessions, models, tmp_path / "blobs", tmp_path / "models", "r9", **kwargs)
    assert stale.version is None and not stale.better and stale.check_logloss[1] >= stale.check_logloss[0]
    assert [m.version for m in models.list()] == ["v1"], "nothing registered"
    # Now its whole window agrees with its newest grasps: the fit predicts them better and is registered.
    store.store_batch(
        [make_episode("r9", home_id="home-b", seed=100 + i, success=True, time=2000.0 + i) for i in range(50)]
    )
    fresh = calibrate_robot(sessions, models, tmp_path / "blobs", tmp_path / "models", "r9", **kwargs)
    assert fresh.better and fresh.version is not None and fresh.check_logloss[1] < fresh.check_logloss[0]
    assert fresh.version in [m.version for m in models.list()]
    engine.dispose()
