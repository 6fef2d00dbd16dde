"""An agent's own /metrics over real HTTP: its link and its outbox, as the coordinator comes and goes."""

from __future__ import annotations

import threading
from pathlib import Path

from support.metrics_scrape import scrape, value
from support.ports import free_port
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig


def test_the_agent_reports_its_link_going_down_and_its_outbox_filling(tmp_path: Path, endpoint: str) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    agent = Agent(
        AgentConfig(
            robot_id="r1",
            connect=[endpoint],
            outbox_path=tmp_path / "r1" / "outbox.db",
            collect=True,
            grasp_interval_s=0.05,
            heartbeat_s=0.2,
            metrics_listen=url.removeprefix("http://"),
        ),
        ScriptedRobot("r1"),
    )
    stop = threading.Event()
    thread = threading.Thread(target=agent.run, args=(stop,))
    coordinator = Coordinator(
        CoordinatorConfig(require_consent=False, data_dir=tmp_path / "coord", listen=[endpoint])
    ).open()
    try:
        thread.start()
        wait_for(lambda: agent.acknowledged >= 3, 30, "episodes acknowledged")
        got = scrape(url)
        assert value(got, "fleet_agent_link_up", robot="r1") == 1
        assert value(got, "fleet_agent_acknowledged_total", robot="r1") >= 3
        assert value(got, "fleet_agent_state", robot="r1", state="collecting") == 1
        coordinator.close()  # the router goes with it
        wait_for(lambda: value(scrape(url), "fleet_agent_link_up", robot="r1") == 0, 10, "the link down")
        wait_for(
            lambda: value(scrape(url), "fleet_agent_outbox_episodes", robot="r1") >= 3,
            10,
            "the outbox to fill",
        )
        got = scrape(url)
        assert (
            value(got, "fleet_agent_grasps_total", robot="r1")
            >= value(got, "fleet_agent_acknowledged_total", robot="r1") + 3
        )
    finally:
        stop.set()
        thread.join(timeout=30)
        coordinator.close()
    assert not thread.is_alive()
