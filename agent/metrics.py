"""An agent's own metrics for Prometheus, when asked for them:

    fleet agent --robot-id r1 --metrics-listen 127.0.0.1:9465

What the coordinator cannot see from afar: the outbox as it is now (not as of the last heartbeat),
whether the link to a router is up at this moment, what this process collected and had
acknowledged. A custom Collector reads them from the agent at each scrape, into a registry of its
own; prometheus_client's own HTTP server serves it on a daemon thread.
"""

from __future__ import annotations

import urllib.parse
from collections.abc import Iterator
from typing import TYPE_CHECKING
from wsgiref.simple_server import WSGIServer

from prometheus_client import CollectorRegistry, start_http_server
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from fleet.protocol import RobotState

if TYPE_CHECKING:
    from agent.agent import Agent


class AgentCollector(Collector):
    def __init__(self, agent: Agent) -> None:
        self.agent = agent

    def collect(self) -> Iterator[Metric]:
        a = self.agent
        robot = [a.config.robot_id]
        status = a.status()

        def one(family: GaugeMetricFamily | CounterMetricFamily, value: float) -> Metric:
            family.add_metric(robot, value)
            return family

        yield one(
            GaugeMetricFamily(
                "fleet_agent_outbox_episodes", "Episodes waiting for an ack.", labels=["robot"]
            ),
            status.pending_episodes,
        )
        yield one(
            GaugeMetricFamily(
                "fleet_agent_outbox_refused_episodes",
                "Episodes the coordinator refused (kept).",
                labels=["robot"],
            ),
            a.outbox.refused_count(),
        )
        yield one(
            CounterMetricFamily("fleet_agent_grasps", "Grasps this process made.", labels=["robot"]),
            a.collected,
        )
        yield one(
            CounterMetricFamily(
                "fleet_agent_acknowledged",
                "Episodes the coordinator acknowledged to this process.",
                labels=["robot"],
            ),
            a.acknowledged,
        )
        yield one(
            GaugeMetricFamily("fleet_agent_link_up", "1 while a router is reachable.", labels=["robot"]),
            1 if a.link.linked else 0,
        )
        model = GaugeMetricFamily(
            "fleet_agent_model_info", "The model the policy runs (random: none).", labels=["robot", "version"]
        )
        model.add_metric([*robot, status.model_version or "random"], 1)
        yield model
        battery = GaugeMetricFamily("fleet_agent_battery_ratio", "Charge, 0..1.", labels=["robot", "battery"])
        battery.add_metric([*robot, "base"], status.battery.base)
        battery.add_metric([*robot, "computer"], status.battery.computer)
        yield battery
        state = GaugeMetricFamily("fleet_agent_state", "1 for the robot's state.", labels=["robot", "state"])
        for s in RobotState:
            state.add_metric([*robot, s.value], 1 if status.state is s else 0)
        yield state


def serve_metrics(listen: str, agent: Agent) -> WSGIServer:
    """Serve the agent's metrics on HOST:PORT; the caller shuts the server down."""
    parts = urllib.parse.urlsplit(f"//{listen}")
    if not parts.hostname or parts.port is None:
        raise ValueError(f"--metrics-listen wants HOST:PORT, not {listen!r}")
    registry = CollectorRegistry(auto_describe=False)
    registry.register(AgentCollector(agent))
    server, _thread = start_http_server(parts.port, addr=parts.hostname, registry=registry)
    return server
