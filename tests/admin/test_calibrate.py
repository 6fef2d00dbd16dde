"""`fleet robots calibrate`: a robot that joined after the last training gets its own noise
parameters in the current model, as a new promoted version (learner/calibrate.py fits them;
tests/learner/test_model.py shows the fit recovers a robot's shift)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from support.episodes import make_episode
from support.synthetic import make_dataset
from support.waiting import wait_for

from fleet.admin import roster
from fleet.coordinator.model_registry import ModelRegistry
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


@pytest.mark.slow
def test_a_new_robot_is_calibrated_into_the_current_model(tmp_path: Path) -> None:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    roster.apply(sessions, roster.simulated_fleet({"r1": "home-a", "r9": "home-b"}))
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
    roster.apply(sessions, roster.simulated_fleet({"r1": "home-a", "r9": "home-b"}))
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
    # Fitted on the first four fifths of its 25 grasps; the newest fifth measures the fit.
    assert "r9 calibrated on 20 episodes" in current.note and load(Path(current.path))[
        0
    ].config.robot_ids == ["r1", "r9"]


def _as_episodes(records: list, blobs: Path, start: float) -> list:
    """Synthetic learner records (tests/support/synthetic.py) as wire episodes of robot r9, in time order."""
    from fleet.protocol import Grasp
    from learner.angles import angle_of_bin

    return [
        make_episode(
            "r9",
            home_id="home-b",
            seed=int(start) + i,
            time=start + i,
            image_png=(blobs / r.image_sha256[:2] / r.image_sha256).read_bytes(),
            grasp=Grasp(u=r.u, v=r.v, theta_deg=angle_of_bin(r.angle_bin), angle_bin=r.angle_bin),
            success=r.success,
        )
        for i, r in enumerate(records)
    ]


@pytest.mark.slow
def test_a_known_robot_is_recalibrated_only_if_it_predicts_its_newest_grasps_better(
    tmp_path: Path, endpoint: str
) -> None:
    """Recalibration (a drifting robot) holds its newest grasps out of the fit: a fit that does
    not predict them better than the current model is not even registered."""
    from fleet.calibration import calibrate_robot
    from learner.train import TrainConfig, train

    # A model whose GPN knows the synthetic world (a grasp succeeds on the disc), and which has a
    # slot for r9 still at the shared prior.
    world = make_dataset(tmp_path / "world", 600, seed=0, robots={"r0": (0, 0)})
    torch.manual_seed(0)
    model, _ = train(
        world,
        tmp_path / "world" / "blobs",
        ModelConfig(robot_ids=["r0", "r9"]),
        TrainConfig(stage1_epochs=3, stage2_epochs=1, batch_size=64, workers=0, turn=False, seed=0),
    )
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    roster.apply(sessions, roster.simulated_fleet({"r9": "home-b"}))
    store = EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True)
    models = ModelRegistry(sessions)
    models.register(save(model, tmp_path / "models", "v1", dataset={}))
    models.promote("v1")

    def grasps(n: int, shift: tuple[int, int], seed: int) -> list:
        folder = tmp_path / f"r9-{seed}"
        return make_dataset(folder, n, seed=seed, robots={"r9": shift})

    # r9 grasped where it was told for 80 grasps, then its mount bent: its newest 20 miss by 8 px.
    # A fit on the window's first four fifths learns the old error, which the newest fifth refutes.
    old, bent = grasps(80, (0, 0), 1), grasps(20, (8, 0), 2)
    store.store_batch(_as_episodes(old, tmp_path / "r9-1" / "blobs", 1000.0))
    store.store_batch(_as_episodes(bent, tmp_path / "r9-2" / "blobs", 2000.0))
    kwargs = dict(episodes=100, promote=False, check_share=0.2, require_better=True)
    stale = calibrate_robot(sessions, models, tmp_path / "blobs", tmp_path / "models", "r9", **kwargs)
    assert stale.version is None and not stale.better, stale.check_logloss
    assert [m.version for m in models.list()] == ["v1"], "nothing registered"
    # A hundred grasps later, its whole window shows the new error: the fit predicts the newest better.
    store.store_batch(_as_episodes(grasps(100, (8, 0), 3), tmp_path / "r9-3" / "blobs", 3000.0))
    fresh = calibrate_robot(sessions, models, tmp_path / "blobs", tmp_path / "models", "r9", **kwargs)
    assert fresh.better and fresh.version is not None, fresh.check_logloss
    assert fresh.version in [m.version for m in models.list()] and fresh.report.shift_px[0] > 4.0
    engine.dispose()

    # The coordinator does the same by itself: 50 more grasps of r9 after it started, and it
    # recalibrates r9 on its latest 100 and promotes the result, which predicts them better.
    config = CoordinatorConfig(
        data_dir=tmp_path,
        listen=[endpoint],
        tick_s=0.2,
        retrain=RetrainConfig(
            after_episodes=10_000, min_episodes=10_000, calibrate_after=100, recalibrate_every=50
        ),
    )
    with Coordinator(config) as coordinator:
        # Its first round counts r9's grasps so far; the next 50 are the ones that make it due.
        wait_for(lambda: "r9" in coordinator.calibrator._grasps_at_fit, 30, "r9's grasps counted")
        engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
        EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True).store_batch(
            _as_episodes(grasps(50, (8, 0), 4), tmp_path / "r9-4" / "blobs", 4000.0)
        )
        engine.dispose()
        current = wait_for(
            lambda: (m := coordinator.registry.current()) is not None and "newest grasps" in m.note and m,
            90,
            "r9 recalibrated by the coordinator",
        )
    assert "r9 calibrated on 80 episodes" in current.note, current.note
