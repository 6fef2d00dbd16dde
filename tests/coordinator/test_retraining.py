"""Retraining runs in another process: ingest keeps acknowledging while a model trains."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from agent.agent import Agent, AgentConfig
from conftest import wait_for
from fleet.coordinator.retraining import RetrainConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from scripted_robot import ScriptedRobot


def test_ingest_keeps_acknowledging_while_a_training_runs(tmp_path: Path, endpoint: str) -> None:
    retrain = RetrainConfig(after_episodes=60, min_episodes=60, train_args=["--stage1-epochs", "2", "--stage2-epochs", "2", "--workers", "1"])
    config = CoordinatorConfig(require_consent=False, data_dir=tmp_path / "coord", listen=[endpoint], retrain=retrain, tick_s=0.2)
    stop = threading.Event()
    agents = [
        Agent(AgentConfig(robot_id=f"r{i}", connect=[endpoint], outbox_path=tmp_path / f"r{i}" / "outbox.db", collect=True, grasp_interval_s=0.02), ScriptedRobot(f"r{i}", seed=i))
        for i in range(2)
    ]
    threads = [threading.Thread(target=a.run, args=(stop,)) for a in agents]
    try:
        with Coordinator(config) as c:
            for t in threads:
                t.start()
            wait_for(lambda: c.retrainer.running, 60, "a training to start")
            acked_at_start = sum(a.acknowledged for a in agents)
            acked_during: list[int] = []
            while c.retrainer.running:
                acked_during.append(sum(a.acknowledged for a in agents))
                time.sleep(0.2)
            assert acked_during and acked_during[-1] > acked_at_start + 20, (acked_at_start, acked_during[-1:])
            wait_for(lambda: c.registry.current() is not None, 30, "the trained model registered and promoted")
            assert c.registry.current().episodes_used >= 50
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)
