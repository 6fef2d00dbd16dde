"""The registry's gate, and weight push: every online agent swaps in the promoted model; one that
was offline catches up when it returns. Real Zenoh on loopback, real SQLite, real safetensors."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from sqlalchemy import select
from support.scripted_robot import ScriptedRobot
from support.synthetic import make_dataset
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.errors import RegistryError
from fleet.coordinator.model_registry import ModelRegistry
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.schema import RobotRow
from fleet.training import train_model
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.train import TrainConfig
from learner.weights import save


def _model(folder: Path, version: str, logloss: float, baseline: float | None = None) -> Path:
    # Held-out figures that beat a constant (the base rate's log-loss is 0.69 at a 50% success rate).
    metrics = {
        "heldout_accuracy": 0.7,
        "heldout_logloss": logloss,
        "heldout_base_logloss": 0.69,
        "heldout_auc": 0.8,
        "heldout_auc_lo": 0.75,
        "heldout_auc_hi": 0.85,
        # Above the untrained network its training started from, too (fleet/coordinator/model_registry.py).
        "untrained_heldout_auc": 0.5,
        "heldout_auc_vs_untrained": 0.3,
        "heldout_auc_vs_untrained_lo": 0.25,
        "heldout_n": 500.0,
    }
    if baseline is not None:
        metrics["baseline_heldout_logloss"] = baseline
    return save(RobustGrasp(ModelConfig(robot_ids=["r1"])), folder, version, metrics=metrics)


def test_a_worse_model_is_not_promoted_and_rollback_restores(tmp_path: Path) -> None:
    registry = ModelRegistry(session_factory(open_engine(sqlite_url(tmp_path / "fleet.db"))))
    registry.register(_model(tmp_path, "v1", 0.50))
    assert registry.judge("v1", margin=0.01).promoted
    registry.register(_model(tmp_path, "v2", 0.52, baseline=0.50))
    verdict = registry.judge("v2", margin=0.01)
    assert not verdict.promoted and registry.current().version == "v1"
    assert registry.get("v2").status == "rejected"
    registry.register(_model(tmp_path, "v3", 0.45, baseline=0.50))
    assert registry.judge("v3", margin=0.01).promoted and registry.current().version == "v3"
    # Better, but not by the margin.
    registry.register(_model(tmp_path, "v4", 0.445, baseline=0.45))
    assert not registry.judge("v4", margin=0.01).promoted
    assert registry.rollback() == "v1" and registry.current().version == "v1"
    with pytest.raises(RegistryError):
        registry.promote("nope")


@pytest.mark.slow
def test_after_an_upgrade_a_current_model_of_an_older_weight_format_is_replaced(tmp_path: Path) -> None:
    registry = ModelRegistry(session_factory(open_engine(sqlite_url(tmp_path / "fleet.db"))))
    old = _model(tmp_path, "v1", 0.30)
    registry.register(old)
    assert registry.judge("v1", margin=0.01).promoted
    manifest = json.loads(old.read_text())
    old.write_text(json.dumps(manifest | {"format": "robust-grasp/1"}))
    # A world the GPN can learn (a disc under the grasp), so that the new model beats a constant.
    records = make_dataset(tmp_path, 1000, robots={"r1": (0, 0)})
    config = TrainConfig(stage1_epochs=4, stage2_epochs=1, batch_size=64, workers=0, turn=False)
    trained = train_model(
        records[:800],
        records[800:],
        tmp_path / "blobs",
        tmp_path / "models",
        ModelConfig(robot_ids=["r1"]),
        config,
        version="v2",
        baseline=old,
    )
    assert trained.evaluation is not None
    registry.register(trained.manifest_path)
    verdict = registry.judge("v2", margin=0.01)
    assert verdict.promoted and "format" in verdict.reason and registry.current().version == "v2"


def _agent(tmp_path: Path, endpoint: str, robot_id: str) -> Agent:
    config = AgentConfig(
        robot_id=robot_id, connect=[endpoint], outbox_path=tmp_path / robot_id / "outbox.db", heartbeat_s=0.2
    )
    return Agent(config, ScriptedRobot(robot_id))


@pytest.mark.slow
def test_promotion_reaches_every_online_agent_and_an_offline_one_catches_up(
    tmp_path: Path, endpoint: str
) -> None:
    stop = threading.Event()
    threads: list[threading.Thread] = []

    def start(agent: Agent) -> None:
        t = threading.Thread(target=agent.run, args=(stop,))
        t.start()
        threads.append(t)

    try:
        with Coordinator(
            CoordinatorConfig(
                require_consent=False, data_dir=tmp_path / "coord", listen=[endpoint], tick_s=0.2
            )
        ) as c:
            online = [_agent(tmp_path, endpoint, f"r{i}") for i in range(2)]
            for a in online:
                start(a)

            def versions() -> dict[str, str | None]:
                with c.db() as db:
                    return {r.robot_id: r.model_version for r in db.scalars(select(RobotRow))}

            wait_for(lambda: len(versions()) == 2, 20, "both agents' heartbeats")
            c.registry.register(_model(tmp_path / "models", "v1", 0.5))
            c.registry.promote("v1")
            wait_for(lambda: versions() == {"r0": "v1", "r1": "v1"}, 60, "both agents on v1")
            assert all(a.policy.version == "v1" for a in online)
            # Promoted while r2 was away: it asks for the current model when it connects.
            late = _agent(tmp_path, endpoint, "r2")
            start(late)
            wait_for(lambda: versions().get("r2") == "v1", 60, "the late agent on v1")
            # A rollback by command reaches them too.
            c.registry.register(_model(tmp_path / "models", "v2", 0.4))
            c.registry.promote("v2")
            wait_for(lambda: set(versions().values()) == {"v2"}, 60, "all agents on v2")
            c.registry.rollback()
            wait_for(lambda: set(versions().values()) == {"v1"}, 60, "all agents back on v1")
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)


@pytest.mark.slow
def test_a_model_trained_outside_the_coordinator_is_registered_then_promoted(tmp_path: Path) -> None:
    """`fleet train` writes a manifest; `fleet models register` adds it; a tampered one is refused."""
    import subprocess
    import sys

    def fleet(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "fleet", "models", *args, "--data-dir", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=120,
        )

    open_engine(sqlite_url(tmp_path / "fleet.db")).dispose()  # the store's schema, as a coordinator leaves it
    manifest = _model(tmp_path / "models", "v7", 0.5)
    tampered = _model(tmp_path / "other", "v8", 0.5)
    (tampered.parent / json.loads(tampered.read_text())["weights"]).write_bytes(b"not weights")
    refused = fleet("register", str(tampered))
    assert refused.returncode != 0 and "v8" not in fleet("list").stdout
    done = fleet("register", str(manifest))
    assert done.returncode == 0 and "v7 registered" in done.stdout, done.stdout + done.stderr
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    registry = ModelRegistry(session_factory(engine))
    assert registry.current() is None and [m.status for m in registry.list()] == ["candidate"]
    assert fleet("promote", "v7").returncode == 0
    assert registry.current().version == "v7"
    engine.dispose()
