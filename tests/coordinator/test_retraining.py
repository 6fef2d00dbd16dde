"""Retraining runs in another process: ingest keeps acknowledging while a model trains; a model of
coin-flip outcomes is refused by the gate."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.retraining import RetrainConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig


@pytest.mark.slow
def test_ingest_keeps_acknowledging_while_a_training_runs(tmp_path: Path, endpoint: str) -> None:
    retrain = RetrainConfig(
        after_episodes=60,
        min_episodes=60,
        train_args=["--stage1-epochs", "2", "--stage2-epochs", "2", "--workers", "1"],
    )
    config = CoordinatorConfig(
        require_consent=False, data_dir=tmp_path / "coord", listen=[endpoint], retrain=retrain, tick_s=0.2
    )
    stop = threading.Event()
    agents = [
        Agent(
            AgentConfig(
                robot_id=f"r{i}",
                connect=[endpoint],
                outbox_path=tmp_path / f"r{i}" / "outbox.db",
                collect=True,
                grasp_interval_s=0.02,
            ),
            ScriptedRobot(f"r{i}", seed=i),
        )
        for i in range(2)
    ]
    threads = [threading.Thread(target=a.run, args=(stop,)) for a in agents]
    try:
        with Coordinator(config) as c:
            for t in threads:
                t.start()
            wait_for(lambda: c.retrainer.running, 60, "a training to start")
            acked_at_start = sum(a.acknowledged for a in agents)

            def acked_while_training() -> bool:
                acked = sum(a.acknowledged for a in agents)
                assert c.retrainer.running, (
                    f"the training ended after only {acked - acked_at_start} more acks"
                )
                return acked > acked_at_start + 20

            wait_for(acked_while_training, 120, "20 more episodes acknowledged while the training runs")
            wait_for(
                lambda: any(m.status != "candidate" for m in c.registry.list()),
                120,
                "the trained model registered and judged",
            )
            [model] = c.registry.list()
            assert model.episodes_used >= 50
            # The scripted robot's outcomes are coin flips: nothing to learn, so the gate refuses
            # the model as no better than a constant.
            assert model.status == "rejected" and ("base-rate" in model.note or "AUC" in model.note), (
                model.note
            )
            assert c.registry.current() is None
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)
