"""Canary rollout, live: a real coordinator, real Zenoh on loopback, four scripted agents whose grasps
succeed at a rate set by the model they run. Only the canaries get the candidate; a better one is
promoted fleet-wide once its first look shows it, a worse one is rolled back and the canaries return
to the current model; the decision with its figures is in the events, `fleet models list` and the
metrics."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families
from sqlalchemy import func, select
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.canary import CanaryConfig
from fleet.coordinator.metrics import registry_for
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Event, Keys, decode
from fleet.protocol.session import zenoh_config
from fleet.store.schema import EpisodeRow, RobotRow
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save

HOMES = {"r0": "home-a", "r1": "home-a", "r2": "home-b", "r3": "home-b"}
KNOWN = ["r0", "r2"]  # the robots v1's noise network was trained on


def _model(folder: Path, version: str, baseline: float | None = None) -> Path:
    metrics = {
        "heldout_logloss": 0.5,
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
    return save(RobustGrasp(ModelConfig(robot_ids=KNOWN)), folder, version, metrics=metrics)


@dataclass
class LiveFleet:
    coordinator: Coordinator
    agents: dict[str, Agent]
    events: list[Event] = field(default_factory=list)

    def versions(self) -> dict[str, str | None]:
        with self.coordinator.db() as db:
            return {r.robot_id: r.model_version for r in db.scalars(select(RobotRow))}

    def grasps(self, version: str, robots: list[str]) -> int:
        with self.coordinator.db() as db:
            return db.scalar(
                select(func.count()).where(
                    EpisodeRow.model_version == version, EpisodeRow.robot_id.in_(robots)
                )
            )

    def event(self, kind: str) -> Event | None:
        return next((e for e in self.events if e.kind == kind), None)


@pytest.fixture
def live(request: pytest.FixtureRequest, tmp_path: Path, endpoint: str) -> Iterator[LiveFleet]:
    """v1 promoted and grasped with by all four robots; each test then judges its v2. The success
    rate of a grasp by model version (None: random) is the test's parameter."""
    rates: dict[str | None, float] = request.param
    config = CoordinatorConfig(
        require_consent=False,
        data_dir=tmp_path / "coord",
        listen=[endpoint],
        tick_s=0.2,
        figures_ttl_s=0.0,
        canary=CanaryConfig(share=0.5, min_grasps=30, max_grasps=90, every_s=0.3),
    )
    stop = threading.Event()
    threads: list[threading.Thread] = []
    with (
        Coordinator(config) as c,
        zenoh.open(zenoh_config("client", connect=[endpoint])) as listener,
    ):
        fleet = LiveFleet(c, {})
        subscriber = listener.declare_subscriber(
            Keys().all_events, lambda s: fleet.events.append(decode(Event, s.payload.to_bytes()))
        )
        try:
            for i, (robot_id, home) in enumerate(HOMES.items()):
                robot = ScriptedRobot(robot_id, home, size=32, seed=i)
                agent = Agent(
                    AgentConfig(
                        robot_id=robot_id,
                        connect=[endpoint],
                        outbox_path=tmp_path / robot_id / "outbox.db",
                        heartbeat_s=0.2,
                        collect=True,
                    ),
                    robot,
                )
                robot.success_rate = lambda a=agent: rates[a.policy.version]
                fleet.agents[robot_id] = agent
                threads.append(threading.Thread(target=agent.run, args=(stop,)))
                threads[-1].start()
            c.registry.register(_model(tmp_path / "models", "v1"))
            assert c.registry.judge("v1", 0.0, canary=True).promoted, "the first model goes straight out"
            wait_for(lambda: set(fleet.versions().values()) == {"v1"}, 30, "all four on v1")
            wait_for(lambda: all(fleet.grasps("v1", [r]) >= 10 for r in HOMES), 30, "10 grasps each on v1")
            c.registry.register(_model(tmp_path / "models", "v2", baseline=0.6))
            yield fleet
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=30)
            subscriber.undeclare()


def _canaries_on_v2_alone(fleet: LiveFleet) -> list[str]:
    started = wait_for(lambda: fleet.event("canary_started"), 20, "the canary's start")
    canaries = started.data["robots"]
    assert len(canaries) == 2 and started.data["base"] == "v1"
    assert {r in KNOWN for r in canaries} == {True, False}, "one robot v1's noise network knows, one not"
    assert {HOMES[r] for r in canaries} == {"home-a", "home-b"}, "one per home"
    others = [r for r in HOMES if r not in canaries]
    wait_for(lambda: all(fleet.versions()[r] == "v2" for r in canaries), 30, "the canaries on v2")
    assert all(fleet.versions()[r] == "v1" for r in others), "only the canaries get the candidate"
    return canaries


def _models_list(fleet: LiveFleet) -> str:
    env = dict(os.environ, COLUMNS="2000")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "fleet",
            "models",
            "list",
            "--data-dir",
            str(fleet.coordinator.config.data_dir),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=True,
    ).stdout
    return next(line for line in out.splitlines() if " v2 " in line)


def _metrics(fleet: LiveFleet) -> dict[tuple[str, frozenset], float]:
    text = generate_latest(registry_for(fleet.coordinator)).decode()
    return {
        (s.name, frozenset(s.labels.items())): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


@pytest.mark.slow
@pytest.mark.parametrize("live", [{None: 0.2, "v1": 0.2, "v2": 0.9}], indirect=True)
def test_a_better_model_reaches_the_canaries_first_then_the_whole_fleet(live: LiveFleet) -> None:
    verdict = live.coordinator.registry.judge("v2", 0.0, canary=True)
    assert verdict.canary and live.coordinator.registry.get("v2").status == "canary"
    canaries = _canaries_on_v2_alone(live)
    promoted = wait_for(lambda: live.event("canary_promoted"), 60, "the canary's promotion")
    figures = promoted.data["figures"]
    assert figures["candidate"]["trials"] >= 30 and figures["look"] >= 1
    assert all(c["lower"] > 0 for c in figures["comparisons"]), figures
    assert "shown better than the same robots before" in promoted.data["reason"]
    wait_for(lambda: set(live.versions().values()) == {"v2"}, 30, "the whole fleet on v2")
    v2 = live.coordinator.registry.current()
    assert v2.version == "v2" and v2.note.startswith(f"canary on {', '.join(canaries)}")
    others = [r for r in HOMES if r not in canaries]
    with live.coordinator.db() as db:
        first = db.scalar(
            select(func.min(EpisodeRow.received_at)).where(
                EpisodeRow.model_version == "v2", EpisodeRow.robot_id.in_(others)
            )
        )
    assert first is None or first > v2.promoted_at, "no other robot grasped with v2 before its promotion"
    line = _models_list(live)
    assert "promoted on" in line and "shown better" in line and "candidate " in line and "points [" in line
    m = _metrics(live)
    assert m[("fleet_canary_active", frozenset())] == 0
    assert m[("fleet_canaries", frozenset({("status", "promoted")}))] == 1
    assert m[("fleet_canary_success_ratio", frozenset({("group", "candidate")}))] > 0.6
    assert m[("fleet_canary_difference_lower", frozenset({("versus", "others")}))] > 0


@pytest.mark.slow
@pytest.mark.parametrize("live", [{None: 0.2, "v1": 0.7, "v2": 0.0}], indirect=True)
def test_a_worse_model_is_rolled_back_and_the_canaries_return_to_the_current_one(live: LiveFleet) -> None:
    live.coordinator.registry.judge("v2", 0.0, canary=True)
    canaries = _canaries_on_v2_alone(live)
    rolled_back = wait_for(lambda: live.event("canary_rolled_back"), 60, "the canary's roll-back")
    assert rolled_back.data["reason"].startswith("shown worse than"), rolled_back.data
    assert rolled_back.data["figures"]["candidate"]["successes"] == 0
    wait_for(lambda: set(live.versions().values()) == {"v1"}, 30, "the canaries back on v1")
    registry = live.coordinator.registry
    assert registry.current().version == "v1" and registry.get("v2").status == "rejected"
    assert registry.get("v1").promotion_seq > registry.get("v2").promotion_seq, "a record above the canary's"
    assert live.grasps("v2", [r for r in HOMES if r not in canaries]) == 0
    line = _models_list(live)
    assert "rejected" in line and "rolled back on" in line and "shown worse" in line
    m = _metrics(live)
    assert m[("fleet_canaries", frozenset({("status", "rolled_back")}))] == 1
    assert m[("fleet_canary_difference_upper", frozenset({("versus", "same_robots")}))] < 0
