"""An agent's own limits against the sessions a coordinator's scheduler starts, over real Zenoh."""

from __future__ import annotations

import logging
import sqlite3
import threading
from pathlib import Path

import pytest
from sqlalchemy import func, select
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.scheduler import SchedulerConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.store.schema import CollectionSession, EpisodeRow


def test_max_episodes_caps_a_session_the_scheduler_starts(
    tmp_path: Path, endpoint: str, caplog: pytest.LogCaptureFixture
) -> None:
    """`--collect --max-episodes 4` is a cap: a scheduled session of 50 grasps does not lift it."""
    caplog.set_level(logging.INFO, logger="fleet.agent")
    config = CoordinatorConfig(
        require_consent=False,
        data_dir=tmp_path / "coord",
        listen=[endpoint],
        scheduler=SchedulerConfig(target_grasps=50),
        tick_s=0.2,
    )
    with Coordinator(config) as c:
        robot = ScriptedRobot("r0")
        agent = Agent(
            AgentConfig(
                robot_id="r0",
                connect=[endpoint],
                outbox_path=tmp_path / "r0" / "outbox.db",
                collect=True,
                max_episodes=4,
                heartbeat_s=0.2,
                grasp_interval_s=0.02,
            ),
            robot,
        )
        stop = threading.Event()
        thread = threading.Thread(target=agent.run, args=(stop,))
        thread.start()
        try:
            wait_for(
                lambda: "--max-episodes (4) reached" in caplog.text,
                30,
                "the agent to end the scheduler's session at its cap",
            )
            wait_for(lambda: agent.acknowledged == 4, 30, "the four episodes acknowledged")
        finally:
            stop.set()
            thread.join(timeout=30)
        assert not thread.is_alive()
        with c.db() as db:
            scheduled = list(db.scalars(select(CollectionSession.target_grasps)))
            stored = db.scalar(select(func.count()).select_from(EpisodeRow))
        assert scheduled and all(target == 50 for target in scheduled)
        assert (robot.grasps, agent.collected, stored) == (4, 4, 4)


def test_an_episode_refused_for_consent_keeps_no_image_on_the_robot(tmp_path: Path, endpoint: str) -> None:
    """The coordinator refuses every episode of a home it has no consent for; the agent keeps the
    record of each refusal (its reason) but not the image, read from the ack's typed refusal."""
    config = CoordinatorConfig(data_dir=tmp_path / "coord", listen=[endpoint])  # consent required
    outbox_path = tmp_path / "r0" / "outbox.db"
    with Coordinator(config):
        agent = Agent(
            AgentConfig(
                robot_id="r0",
                connect=[endpoint],
                outbox_path=outbox_path,
                collect=True,
                max_episodes=3,
                heartbeat_s=0.2,
                grasp_interval_s=0.02,
            ),
            ScriptedRobot("r0", home_id="home-unknown"),
        )
        stop = threading.Event()
        thread = threading.Thread(target=agent.run, args=(stop,))
        thread.start()
        try:
            wait_for(lambda: agent.outbox.refused_count() == 3, 30, "the three episodes refused")
        finally:
            stop.set()
            thread.join(timeout=30)
    with sqlite3.connect(outbox_path) as db:
        refused = db.execute("SELECT reason, length(payload) FROM refused").fetchall()
    assert len(refused) == 3
    assert all(reason.startswith("no_consent: ") and size == 0 for reason, size in refused), refused
