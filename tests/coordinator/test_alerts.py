"""The alert rules: the file in deploy/ is the declared one, Prometheus' own engine (promtool) and the
Python checks fire on the same conditions, and `--alert-url` delivers them once each, then resolved,
through apprise to a real HTTP server.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from support.ports import free_port
from support.processes import REPO
from support.waiting import wait_for

from fleet.admin import roster
from fleet.admin.fleet_file import Consent, FleetSpec, HomeSpec
from fleet.coordinator.alerts import RULES, AlertNotifier, Rule, Seen, rules_file
from fleet.coordinator.figures import (
    BlobFigures,
    FleetFigures,
    HomeFigures,
    ModelFigures,
    RobotFigures,
)
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.store.database import open_engine, session_factory, sqlite_url

RULES_FILE = REPO / "deploy" / "prometheus" / "fleet-alert-rules.yml"
PROMTOOL = shutil.which("promtool")
needs_promtool = pytest.mark.skipif(
    PROMTOOL is None, reason="promtool is not installed (make test installs it: apt-get install prometheus)"
)
BY_NAME = {rule.name: rule for rule in RULES}


def test_the_rules_file_in_deploy_is_the_one_the_code_declares() -> None:
    assert RULES_FILE.read_text() == rules_file(), "run: fleet coordinator alert-rules > " + str(RULES_FILE)


@needs_promtool
def test_promtool_accepts_the_rules_file_and_the_prometheus_config() -> None:
    for args in (
        ["check", "rules", str(RULES_FILE)],
        ["check", "config", str(RULES_FILE.parent / "prometheus.yml")],
    ):
        done = subprocess.run([PROMTOOL, *args], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and "SUCCESS" in done.stdout + done.stderr, done.stdout + done.stderr


# Scenarios for Prometheus' engine: (input series, minutes from 0, alert name, labels expected to fire).
SCENARIOS = [
    (
        {
            'fleet_robot_online{robot="r1",home="h1"}': "0x10",
            'fleet_robot_online{robot="r2",home="h2"}': "0x10",  # its home is closed
            'fleet_robot_online{robot="r3",home="h1"}': "1x10",
            'fleet_home_open{home="h1"}': "1x10",
            'fleet_home_open{home="h2"}': "0x10",
        },
        [(4, "FleetRobotOffline", []), (6, "FleetRobotOffline", [{"robot": "r1", "home": "h1"}])],
    ),
    (
        {
            'fleet_robot_battery_ratio{robot="r1",home="h1",battery="base"}': "0.1x10",
            'fleet_robot_battery_ratio{robot="r1",home="h1",battery="computer"}': "0.5x10",
            'fleet_robot_battery_ratio{robot="r2",home="h1",battery="base"}': "0.1x10",  # not collecting
            'fleet_robot_battery_ratio{robot="r3",home="h1",battery="base"}': "0.5x10",
            'fleet_robot_state{robot="r1",home="h1",state="collecting"}': "1x10",
            'fleet_robot_state{robot="r2",home="h1",state="collecting"}': "0x10",
            'fleet_robot_state{robot="r3",home="h1",state="collecting"}': "1x10",
            "fleet_battery_charge_threshold_ratio": "0.2x10",
        },
        [(2, "FleetRobotBatteryLow", [{"robot": "r1", "home": "h1"}])],
    ),
    (
        {
            'fleet_robot_pending_episodes{robot="r1",home="h1"}': "5x10",
            'fleet_robot_online{robot="r1",home="h1"}': "1x10",
            "fleet_episodes_last_received_timestamp_seconds": "0x10",
        },
        [(7, "FleetIngestStalled", []), (9, "FleetIngestStalled", [{}])],
    ),
    (
        {
            'fleet_robot_pending_episodes{robot="r1",home="h1"}': "5x10",
            'fleet_robot_online{robot="r1",home="h1"}': "1x10",
            "fleet_episodes_last_received_timestamp_seconds": "0+60x10",  # still storing
        },
        [(9, "FleetIngestStalled", [])],
    ),
    (
        {
            'fleet_robot_pending_episodes{robot="r1",home="h1"}': "0+2x12",  # steadily up
            'fleet_robot_pending_episodes{robot="r2",home="h1"}': "5 0 5 0 5 0 5 0 5 0 5 0 5",
            'fleet_robot_pending_episodes{robot="r3",home="h1"}': "8 10 3 12 14 16 18 20 22 24 26 28 30",
        },
        [(11, "FleetOutboxBacklogGrowing", [{"robot": "r1", "home": "h1"}])],
    ),
    (
        {
            'fleet_model_last_rejected_timestamp_seconds{version="m2"}': "200x5",
            "fleet_model_promoted_timestamp_seconds": "100x5",
        },
        [(1, "FleetModelRejected", [{"version": "m2"}])],
    ),
    (
        {
            'fleet_model_last_rejected_timestamp_seconds{version="m2"}': "200x5",
            "fleet_model_promoted_timestamp_seconds": "300x5",  # promoted since
        },
        [(1, "FleetModelRejected", [])],
    ),
    (
        {'fleet_model_last_rejected_timestamp_seconds{version="m1"}': "200x5"},  # none promoted ever
        [(1, "FleetModelRejected", [{"version": "m1"}])],
    ),
    (
        {
            'fleet_home_consent_expiry_timestamp_seconds{home="h1"}': f"{5 * 86400}x5",
            'fleet_home_consent_expiry_timestamp_seconds{home="h2"}': f"{30 * 86400}x5",
        },
        [(1, "FleetConsentExpiring", [{"home": "h1"}])],
    ),
    (
        {"fleet_blob_store_disk_used_ratio": "0.95x10"},
        [(4, "FleetBlobDiskFull", []), (6, "FleetBlobDiskFull", [{}])],
    ),
    (
        {'fleet_coordinator_ready{instance="a"}': "0x5", 'fleet_coordinator_ready{instance="b"}': "1x5"},
        [(2, "FleetCoordinatorNotReady", [{"instance": "a"}])],
    ),
]


def _expected(name: str, labels: dict[str, str]) -> dict:
    rule = BY_NAME[name]
    return {
        "exp_labels": {**labels, "severity": rule.severity},
        "exp_annotations": {"summary": rule.summary.format(**labels)},
    }


@needs_promtool
def test_prometheus_engine_fires_each_rule_on_its_condition(tmp_path: Path) -> None:
    tests = [
        {
            "interval": "1m",
            "input_series": [{"series": s, "values": v} for s, v in series.items()],
            "alert_rule_test": [
                {
                    "eval_time": f"{minute}m",
                    "alertname": name,
                    "exp_alerts": [_expected(name, x) for x in fired],
                }
                for minute, name, fired in checks
            ],
        }
        for series, checks in SCENARIOS
    ]
    assert {name for _, checks in SCENARIOS for _, name, _ in checks} == set(BY_NAME)  # every rule
    spec = tmp_path / "fleet-alerts.test.yml"
    spec.write_text(
        json.dumps({"rule_files": [str(RULES_FILE)], "evaluation_interval": "1m", "tests": tests})
    )
    done = subprocess.run([PROMTOOL, "test", "rules", str(spec)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "SUCCESS" in done.stdout + done.stderr, done.stdout + done.stderr


def _robot(
    robot_id: str, home: str = "h1", *, online: bool = True, state: str = "idle", **kw
) -> RobotFigures:  # noqa: ANN003
    fields = dict(battery_base=1.0, battery_computer=1.0, pending_episodes=0) | kw
    return RobotFigures(
        robot_id, home, online, state, episodes=0, model_version=None, last_seen=None, **fields
    )


def _home(home_id: str, *, open: bool = True, expires: float | None = None) -> HomeFigures:  # noqa: A002
    return HomeFigures(home_id, open, True, expires, 0)


def _figures(
    robots: list[RobotFigures] = (),
    homes: list[HomeFigures] = (),
    *,
    models: ModelFigures | None = None,
    last_received: float = 0.0,
    disk: float = 0.5,
) -> FleetFigures:
    return FleetFigures(
        at=0.0,
        read_s=0.0,
        robots=list(robots),
        homes=list(homes),
        live=[],
        sessions={},
        models=models or ModelFigures({}, 0, None, None),
        last_received_at=last_received,
        blobs=BlobFigures(0, 0, disk, 1 << 30),
    )


def _fires(name: str, seen: Seen, now: float = 1000.0) -> list[dict[str, str]]:
    return BY_NAME[name].check(seen, now)


def test_the_python_checks_fire_on_the_same_conditions() -> None:
    """The scenarios above, at their last evaluation, as the figures the coordinator reads."""
    offline = [_robot("r1", online=False), _robot("r2", "h2", online=False), _robot("r3")]
    assert _fires(
        "FleetRobotOffline", Seen(_figures(offline, [_home("h1"), _home("h2", open=False)]), [])
    ) == [{"robot": "r1", "home": "h1"}]
    batteries = [
        _robot("r1", state="collecting", battery_base=0.1, battery_computer=0.5),
        _robot("r2", battery_base=0.1, battery_computer=0.1),
        _robot("r3", state="collecting", battery_base=0.5, battery_computer=0.5),
    ]
    assert _fires("FleetRobotBatteryLow", Seen(_figures(batteries), [], 0.2)) == [
        {"robot": "r1", "home": "h1"}
    ]
    assert _fires("FleetRobotBatteryLow", Seen(_figures(batteries), [], None)) == []  # no scheduler
    waiting = [_robot("r1", pending_episodes=5)]
    assert _fires("FleetIngestStalled", Seen(_figures(waiting, last_received=0.0), []), now=540) == [{}]
    assert _fires("FleetIngestStalled", Seen(_figures(waiting, last_received=480.0), []), now=540) == []
    series = {"r1": [2 * i for i in range(13)], "r2": [5 * (i % 2 == 0) for i in range(13)]}
    series["r3"] = [8, 10, 3, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30]
    history = [(60.0 * i, {r: v[i] for r, v in series.items()}) for i in range(12)]
    now_pending = [_robot(r, pending_episodes=v[11]) for r, v in series.items()]
    assert _fires("FleetOutboxBacklogGrowing", Seen(_figures(now_pending), [], None, history), now=660) == [
        {"robot": "r1", "home": "h1"}
    ]
    for current, fired in (
        (("m1", 100.0), [{"version": "m2"}]),
        (("m1", 300.0), []),
        (None, [{"version": "m2"}]),
    ):
        models = ModelFigures({}, 1, current, ("m2", 200.0))
        assert _fires("FleetModelRejected", Seen(_figures(models=models), [])) == fired
    homes = [_home("h1", expires=1000 + 5 * 86400), _home("h2", expires=1000 + 30 * 86400), _home("h3")]
    assert _fires("FleetConsentExpiring", Seen(_figures(homes=homes), [])) == [{"home": "h1"}]
    assert _fires("FleetBlobDiskFull", Seen(_figures(disk=0.95), [])) == [{}]
    assert _fires("FleetBlobDiskFull", Seen(_figures(disk=0.5), [])) == []
    assert _fires("FleetCoordinatorNotReady", Seen(None, ["worker x died"])) == [{}]
    assert _fires("FleetCoordinatorNotReady", Seen(None, [])) == []


class _Receiver(ThreadingHTTPServer):
    """What apprise's json:// target posts: one JSON object per notification."""

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", free_port()), _Handler)
        self.posts: list[dict] = []

    def titles(self) -> list[str]:
        return [p["title"] for p in self.posts]


class _Handler(BaseHTTPRequestHandler):
    server: _Receiver

    def do_POST(self) -> None:  # noqa: N802
        self.server.posts.append(json.loads(self.rfile.read(int(self.headers["Content-Length"]))))
        self.send_response(200)
        self.send_header("Content-Length", "0")
        self.end_headers()

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002
        pass


@pytest.fixture
def receiver() -> Iterator[_Receiver]:
    server = _Receiver()
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


def test_a_rule_fires_after_its_duration_once_then_resolves(receiver: _Receiver) -> None:
    state = {"problems": ["worker ingest-write died"]}
    check = BY_NAME["FleetCoordinatorNotReady"].check
    rule = Rule(
        "TestNotReady", "fleet_coordinator_ready == 0", 0.5, "critical", "not ready", check, "process"
    )
    notifier = AlertNotifier(
        [f"json://127.0.0.1:{receiver.server_port}"], lambda: Seen(None, state["problems"]), rules=(rule,)
    )
    notifier.evaluate()
    assert receiver.posts == []  # holding, but not yet for 0.5 s
    # Once the condition has held for 0.5 s it fires, and more rounds send it no second time.
    wait_for(lambda: (notifier.evaluate(), receiver.posts)[1], 5, "the alert firing after its for:")
    for _ in range(3):
        notifier.evaluate()
    assert receiver.titles() == ["[FIRING] TestNotReady"]
    assert receiver.posts[0]["type"] == "failure" and receiver.posts[0]["message"] == "not ready"
    state["problems"] = []
    notifier.evaluate()
    notifier.evaluate()
    assert receiver.titles() == ["[FIRING] TestNotReady", "[RESOLVED] TestNotReady"]
    assert receiver.posts[1]["type"] == "success"


def test_a_coordinator_sends_an_alert_through_apprise_once_then_resolved(
    tmp_path: Path, endpoint: str, receiver: _Receiver
) -> None:
    """A home whose owner's consent ends in 3 days; then the consent is renewed."""
    data, now = tmp_path / "coord", time.time()
    engine = open_engine(sqlite_url(data / "fleet.db"))
    sessions = session_factory(engine)

    def consent_until(expires: float) -> None:
        home = HomeSpec(id="home-1", consent=Consent(by="owner", at=now - 10, expires=expires))
        roster.apply(sessions, FleetSpec(homes=(home,)))

    consent_until(now + 3 * 86400)
    config = CoordinatorConfig(
        data_dir=data,
        listen=[endpoint],
        alert_urls=[f"json://127.0.0.1:{receiver.server_port}"],
        alert_every_s=0.2,
        figures_ttl_s=0.1,
    )
    try:
        with Coordinator(config) as coordinator:
            firing = "[FIRING] FleetConsentExpiring"
            wait_for(lambda: firing in receiver.titles(), 10, "the consent alert")
            post = receiver.posts[0]
            assert post["type"] == "warning" and "home home-1's owner ends within 7 days" in post["message"]
            # De-duplication is about what does not happen: five more rounds, no second message.
            done = coordinator.alerts.rounds + 5
            wait_for(lambda: coordinator.alerts.rounds >= done, 10, "five more alert rounds")
            assert receiver.titles() == [firing] and coordinator.alerts.worker.problems() == []
            consent_until(now + 365 * 86400)
            wait_for(lambda: len(receiver.posts) == 2, 10, "the resolved message")
            assert receiver.titles() == [firing, "[RESOLVED] FleetConsentExpiring"]
            assert receiver.posts[1]["type"] == "success"
    finally:
        engine.dispose()
