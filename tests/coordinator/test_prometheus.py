"""A real Prometheus server (Debian's `prometheus`) scrapes a live coordinator with simulated agents.

Prometheus runs privately on loopback with a temporary config and storage, a 1 s scrape and
evaluation interval, and the fleet's offline rule with a 2 s `for:`. An agent process is killed:
Prometheus' own API says the alert fires; the agent comes back: the alert is gone. Skipped where
Prometheus is not installed (`make prometheus` installs it where it can).
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import urllib.parse
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from support.ports import free_port
from support.processes import REPO, Processes
from support.waiting import wait_for

from fleet.admin import roster
from fleet.coordinator.alerts import RULES, rules_file
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.store.database import open_engine, session_factory, sqlite_url

PROMETHEUS = shutil.which("prometheus")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        PROMETHEUS is None,
        reason="Prometheus is not installed (make test installs it: apt-get install prometheus)",
    ),
]
OFFLINE = next(rule for rule in RULES if rule.name == "FleetRobotOffline")


class Prometheus:
    """Prometheus' HTTP API (/api/v1) on loopback."""

    def __init__(self, url: str) -> None:
        self.url = url

    def api(self, path: str, **params: str) -> dict:
        query = f"?{urllib.parse.urlencode(params)}" if params else ""
        with urllib.request.urlopen(f"{self.url}/api/v1/{path}{query}", timeout=10) as reply:
            answer = json.loads(reply.read())
        assert answer["status"] == "success", answer
        return answer["data"]

    def value(self, expr: str) -> float | None:
        result = self.api("query", query=expr)["result"]
        return float(result[0]["value"][1]) if result else None

    def alerts(self, name: str) -> list[tuple[str, dict[str, str]]]:
        """(state, labels) of each active alert of the rule `name`: pending or firing."""
        return [
            (a["state"], a["labels"])
            for a in self.api("alerts")["alerts"]
            if a["labels"]["alertname"] == name
        ]


@contextmanager
def prometheus(root: Path, target: str, rules: str) -> Iterator[Prometheus]:
    root.mkdir()
    (root / "rules.yml").write_text(rules)
    config = {
        "global": {"scrape_interval": "1s", "evaluation_interval": "1s"},
        "rule_files": [str(root / "rules.yml")],
        "scrape_configs": [{"job_name": "fleet-coordinator", "static_configs": [{"targets": [target]}]}],
    }
    (root / "prometheus.yml").write_text(json.dumps(config))  # JSON is YAML
    port = free_port()
    with open(root / "prometheus.log", "wb") as log:
        proc = subprocess.Popen(
            [
                PROMETHEUS,
                f"--config.file={root / 'prometheus.yml'}",
                f"--storage.tsdb.path={root / 'data'}",
                f"--web.listen-address=127.0.0.1:{port}",
                "--log.level=warn",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    server = Prometheus(f"http://127.0.0.1:{port}")

    def ready() -> bool:
        assert proc.poll() is None, (root / "prometheus.log").read_text()
        try:
            with urllib.request.urlopen(f"{server.url}/-/ready", timeout=2) as reply:
                return reply.status == 200
        except OSError:
            return False

    try:
        wait_for(ready, 30, "Prometheus to start", interval=0.2)
        yield server
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _agent(procs: Processes, tmp_path: Path, endpoint: str, robot: str) -> subprocess.Popen:
    return procs.fleet(
        robot,
        "agent",
        "--robot-id",
        robot,
        "--connect",
        endpoint,
        "--driver",
        "support.scripted_robot:make_robot",
        "--driver-options",
        json.dumps({"home_id": "home-a"}),
        "--outbox",
        str(tmp_path / robot / "outbox.db"),
    )


def test_prometheus_fires_the_offline_alert_when_an_agent_dies_and_resolves_it(
    tmp_path: Path, endpoint: str, procs: Processes
) -> None:
    data = tmp_path / "coord"
    engine = open_engine(sqlite_url(data / "fleet.db"))
    roster.apply(session_factory(engine), roster.simulated_fleet({"r1": "home-a", "r2": "home-a"}))
    engine.dispose()
    target = f"127.0.0.1:{free_port()}"
    config = CoordinatorConfig(data_dir=data, listen=[endpoint], metrics_listen=target, figures_ttl_s=0.5)
    rules = rules_file((OFFLINE,), for_s={OFFLINE.name: 2})
    with Coordinator(config), prometheus(tmp_path / "prometheus", target, rules) as prom:
        agents = {robot: _agent(procs, tmp_path, endpoint, robot) for robot in ("r1", "r2")}
        wait_for(lambda: prom.value("sum(fleet_robot_online)") == 2, 45, "both robots online in Prometheus")
        assert prom.value('up{job="fleet-coordinator"}') == 1
        # Both were offline before their agents started, so a rule evaluated then may still show the
        # alert pending; the next evaluation with both online clears it.
        wait_for(lambda: prom.alerts(OFFLINE.name) == [], 15, "no offline alert with both robots online")

        agents["r1"].send_signal(signal.SIGKILL)
        agents["r1"].wait()
        offline = {"alertname": OFFLINE.name, "robot": "r1", "home": "home-a", "severity": "warning"}
        fired = wait_for(lambda: prom.alerts(OFFLINE.name), 30, "the offline alert")
        assert [labels for _, labels in fired] == [
            {**offline, "instance": target, "job": "fleet-coordinator"}
        ]
        wait_for(lambda: prom.alerts(OFFLINE.name)[0][0] == "firing", 10, "the alert to fire (for: 2s)")

        _agent(procs, tmp_path, endpoint, "r1")
        wait_for(lambda: prom.alerts(OFFLINE.name) == [], 45, "the alert to resolve when r1 is back")
        assert prom.value("sum(fleet_robot_online)") == 2

        # Every expression of the Grafana dashboard parses and runs in this Prometheus.
        dashboard = json.loads((REPO / "deploy" / "grafana" / "fleet-dashboard.json").read_text())
        for panel in dashboard["panels"]:
            for t in panel["targets"]:
                prom.api("query", query=t["expr"])  # asserts status success
