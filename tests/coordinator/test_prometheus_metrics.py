"""The coordinator's /metrics, /healthz and /readyz over real HTTP, with real Zenoh, SQLite and an agent.

What a scrape shows is checked against what was sent and what the store and the blob folder hold;
a worker made to die, or to hang, makes /readyz (and `coordinator/status`) say not ready.
"""

from __future__ import annotations

import datetime as dt
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh
from sqlalchemy import select
from support.episodes import make_episode, make_heartbeat
from support.metrics_scrape import get_json, scrape, value
from support.ports import free_port
from support.processes import REPO
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.admin import roster
from fleet.admin.fleet_file import Consent, FleetSpec, HomeSpec, RobotSpec
from fleet.coordinator.alerts import RULES
from fleet.coordinator.health_http import probe
from fleet.coordinator.retraining import RetrainConfig
from fleet.coordinator.scheduler import SchedulerConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import AckStatus, Battery, Keys, RobotState, decode, encode
from fleet.protocol.messages import Ack
from fleet.protocol.session import zenoh_config
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.schema import CollectionSession, Model, RobotRow

KEYS = Keys()
UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def _closed_now() -> list[list]:
    """Opening hours that do not include the present UTC hour."""
    hour = dt.datetime.now(dt.UTC).hour
    return [[None, (hour + 2) % 24, (hour + 2) % 24 + 1]]


def _seed(data: Path, now: float) -> None:
    """Two homes (home-b closed now), three robots, two sessions, three models."""
    engine = open_engine(sqlite_url(data / "fleet.db"))
    sessions = session_factory(engine)
    consent = Consent(by="owner", at=now - 10, expires=now + 3 * 86400)
    roster.apply(
        sessions,
        FleetSpec(
            homes=(
                HomeSpec(id="home-a", consent=consent),
                HomeSpec(id="home-b", hours=_closed_now(), consent=Consent(by="owner", at=now - 10)),
            ),
            robots=(
                RobotSpec(id="r1", home="home-a"),
                RobotSpec(id="r2", home="home-b"),
                RobotSpec(id="r3", home="home-a"),
            ),
        ),
    )
    with sessions.begin() as db:
        for sid, status in (("s-ended", "ended"), ("s-active", "active")):
            db.add(
                CollectionSession(
                    session_id=sid,
                    robot_id="r3",
                    home_id="home-a",
                    status=status,
                    starts_at=now,
                    ends_at=now + 1800,
                    target_grasps=60,
                    created_at=now,
                )
            )
        for version, status, made, promoted, seq in (
            ("m0", "retired", now - 300, now - 290, 1),
            ("m1", "promoted", now - 200, now - 190, 2),
            ("m2", "rejected", now - 50, None, None),
        ):
            db.add(
                Model(
                    version=version,
                    created_at=made,
                    sha256="0" * 64,
                    path=str(data / "models" / f"{version}.json"),
                    manifest={},
                    status=status,
                    promoted_at=promoted,
                    promotion_seq=seq,
                )
            )
    engine.dispose()


def _ask(client: zenoh.Session, robot: str, payload: bytes) -> Ack | None:
    [reply] = list(client.get(KEYS.episodes(robot), payload=payload, timeout=10.0))
    return decode(Ack, reply.ok.payload.to_bytes()) if reply.ok is not None else None


def test_a_scrape_shows_what_was_sent_and_what_the_store_holds(tmp_path: Path, endpoint: str) -> None:
    data, now = tmp_path / "coord", time.time()
    _seed(data, now)
    url = f"127.0.0.1:{free_port()}"
    agent_url = f"127.0.0.1:{free_port()}"
    config = CoordinatorConfig(
        data_dir=data,
        listen=[endpoint],
        metrics_listen=url,
        figures_ttl_s=0.2,
        scheduler=SchedulerConfig(max_active=0, min_battery=0.25),
        retrain=RetrainConfig(after_episodes=None, calibrate_after=None),
        tick_s=0.2,
    )
    agent = Agent(
        AgentConfig(
            robot_id="r1",
            connect=[endpoint],
            outbox_path=tmp_path / "r1" / "outbox.db",
            collect=True,
            max_episodes=3,
            heartbeat_s=0.2,
            metrics_listen=agent_url,
        ),
        ScriptedRobot("r1", home_id="home-a"),
    )
    stop = threading.Event()
    with Coordinator(config) as coordinator, zenoh.open(zenoh_config("client", connect=[endpoint])) as client:
        wait_for(lambda: "control" in coordinator.holds, 5, "the control lease")
        thread = threading.Thread(target=agent.run, args=(stop,))
        thread.start()
        try:
            token = client.liveliness().declare_token(KEYS.alive("r2"))
            low = make_heartbeat(
                "r2",
                time=now,
                home_id="home-b",
                pending_episodes=7,
                battery=Battery(base=0.15, computer=0.5),
                state=RobotState.COLLECTING,
            )
            client.put(KEYS.heartbeat("r2"), encode(low))
            chosen = make_episode("r1", seed=11, model_version="m1", success=True)
            assert _ask(client, "r1", encode(chosen)).status is AckStatus.STORED
            assert _ask(client, "r1", encode(chosen)).status is AckStatus.DUPLICATE
            assert _ask(client, "r1", b"not msgpack").status is AckStatus.REJECTED
            wait_for(lambda: agent.acknowledged == 3, 30, "the agent's three episodes acknowledged")

            def robots_recorded() -> bool:
                with coordinator.db() as db:
                    rows = {r.robot_id: r for r in db.scalars(select(RobotRow))}
                return (
                    rows["r1"].online
                    and rows["r1"].pending_episodes == 0
                    and rows["r2"].pending_episodes == 7
                )

            wait_for(robots_recorded, 10, "both robots' presence in the store")
            wait_for(lambda: coordinator.models.pushes >= 1, 10, "the current model announced to a robot")
            base = f"http://{url}"
            got = scrape(base)
            blobs = [f for f in (data / "blobs").glob("??/*") if not f.name.startswith(".")]
            agent_got = scrape(f"http://{agent_url}")
            token.undeclare()
        finally:
            stop.set()
            thread.join(timeout=30)
        assert get_json(f"{base}/healthz") == (200, {"alive": True})
        assert get_json(f"{base}/readyz") == (
            200,
            {"ready": True, "problems": [], "leases": ["control", "trainer"]},
        )

    # This process's counters: what was delivered, and how it was answered.
    assert value(got, "fleet_episodes_stored_total", robot="r1") == 4
    assert value(got, "fleet_episodes_duplicate_total") == 1
    assert value(got, "fleet_episodes_refused_total", reason="not_msgpack") == 1
    assert value(got, "fleet_ack_latency_seconds_count") == 6
    assert value(got, "fleet_ack_latency_seconds_bucket", le="+Inf") == 6
    assert 0 < value(got, "fleet_ack_latency_seconds_sum") < 6 * 5.0
    assert value(got, "fleet_heartbeats_total") >= 2
    assert value(got, "fleet_model_pushes_total") >= 1
    assert value(got, "fleet_coordinator_ready") == 1
    assert value(got, "fleet_coordinator_lease_held", lease="control") == 1
    assert value(got, "fleet_training_running") == 0
    # The fleet's figures, from the store.
    assert value(got, "fleet_store_up") == 1
    assert value(got, "fleet_robot_online", robot="r1", home="home-a") == 1
    assert value(got, "fleet_robot_online", robot="r3", home="home-a") == 0
    assert value(got, "fleet_robot_battery_ratio", robot="r2", home="home-b", battery="base") == 0.15
    assert value(got, "fleet_robot_state", robot="r2", home="home-b", state="collecting") == 1
    assert value(got, "fleet_robot_state", robot="r2", home="home-b", state="idle") == 0
    assert value(got, "fleet_robot_pending_episodes", robot="r2", home="home-b") == 7
    assert value(got, "fleet_robot_episodes", robot="r1", home="home-a") == 4
    assert value(got, "fleet_robot_model_info", robot="r1", home="home-a", version="random") == 1
    assert value(got, "fleet_robot_live_grasps", robot="r1", model="random") == 3
    assert value(got, "fleet_robot_live_grasps", robot="r1", model="m1") == 1
    assert value(got, "fleet_robot_live_success_ratio", robot="r1", model="m1") == 1.0
    assert value(got, "fleet_home_open", home="home-a") == 1
    assert value(got, "fleet_home_open", home="home-b") == 0
    assert value(got, "fleet_home_consent_collect", home="home-a") == 1
    assert value(got, "fleet_home_consent_expiry_timestamp_seconds", home="home-a") == now + 3 * 86400
    assert value(got, "fleet_home_consent_expiry_timestamp_seconds", home="home-b") is None  # no end
    assert value(got, "fleet_home_episodes", home="home-a") == 4
    assert value(got, "fleet_sessions", state="active") == 1
    assert value(got, "fleet_sessions", state="ended") == 1
    assert value(got, "fleet_models", status="promoted") == 1
    assert value(got, "fleet_models", status="rejected") == 1
    assert value(got, "fleet_model_promotions_total") == 2
    assert value(got, "fleet_model_current_info", version="m1") == 1
    assert value(got, "fleet_model_promoted_timestamp_seconds") == now - 190
    assert value(got, "fleet_model_last_rejected_timestamp_seconds", version="m2") == now - 50
    assert value(got, "fleet_battery_charge_threshold_ratio") == 0.25
    assert value(got, "fleet_blob_store_files") == len(blobs) >= 4  # images, and a shared depth image
    assert value(got, "fleet_blob_store_bytes") == sum(f.stat().st_size for f in blobs)
    assert 0 < value(got, "fleet_blob_store_disk_used_ratio") < 1
    assert time.time() - 60 < value(got, "fleet_episodes_last_received_timestamp_seconds") <= time.time()
    # The agent's own.
    assert value(agent_got, "fleet_agent_grasps_total", robot="r1") == 3
    assert value(agent_got, "fleet_agent_acknowledged_total", robot="r1") == 3
    assert value(agent_got, "fleet_agent_outbox_episodes", robot="r1") == 0
    assert value(agent_got, "fleet_agent_link_up", robot="r1") == 1
    assert value(agent_got, "fleet_agent_model_info", robot="r1", version="random") == 1
    assert value(agent_got, "fleet_agent_battery_ratio", robot="r1", battery="base") == 1.0
    # Labels: robots, homes, models, states, reasons; never an episode or session id.
    labels = {v for samples in (got, agent_got) for _, ls in samples for _, v in ls}
    assert not any(UUID.fullmatch(v) or v.startswith("s-") for v in labels), labels
    # Every metric the alert rules and the Grafana dashboard name is one that is exported.
    exported = {name for name, _ in got} | {name for name, _ in agent_got}
    dashboard = json.loads((REPO / "deploy" / "grafana" / "fleet-dashboard.json").read_text())
    exprs = [t["expr"] for p in dashboard["panels"] for t in p["targets"]] + [r.expr for r in RULES]
    named = {name for e in exprs for name in re.findall(r"\bfleet_[a-z_]+", e)}
    assert named - exported == set(), named - exported


def test_a_dead_ingest_worker_makes_the_coordinator_not_ready(tmp_path: Path, endpoint: str) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    config = CoordinatorConfig(
        require_consent=False,
        data_dir=tmp_path,
        listen=[endpoint],
        metrics_listen=url.removeprefix("http://"),
    )
    with Coordinator(config) as coordinator, zenoh.open(zenoh_config("client", connect=[endpoint])) as client:
        assert get_json(f"{url}/readyz")[0] == 200

        def crash(batch: object) -> object:  # a fault injected where a decoder bug would strike
            raise RuntimeError("injected fault")

        coordinator.ingest._validate = crash
        list(client.get(KEYS.episodes("r1"), payload=encode(make_episode("r1")), timeout=1.0))
        status, verdict = wait_for(
            lambda: (r := get_json(f"{url}/readyz"))[0] == 503 and r, 5, "/readyz to answer 503"
        )
        assert verdict["ready"] is False
        assert any("ingest-validate died: RuntimeError: injected fault" in p for p in verdict["problems"])
        # Alive all the same (run_coordinator is what stops the process), and the same verdict
        # in /metrics and in the coordinator/status query that `fleet status --connect` reads.
        assert get_json(f"{url}/healthz") == (200, {"alive": True})
        assert value(scrape(url), "fleet_coordinator_ready") == 0
        [reply] = list(client.get(KEYS.coordinator_status, timeout=5.0))
        assert json.loads(reply.ok.payload.to_bytes())["problems"] == verdict["problems"]
        cli = subprocess.run(
            [sys.executable, "-m", "fleet", "coordinator", "ready", "--url", url],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert cli.returncode == 3 and "ingest-validate died" in cli.stdout, cli.stdout + cli.stderr


def test_a_stuck_writer_makes_it_not_ready_and_ready_again(tmp_path: Path, endpoint: str) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    config = CoordinatorConfig(
        require_consent=False,
        data_dir=tmp_path,
        listen=[endpoint],
        metrics_listen=url.removeprefix("http://"),
    )
    with Coordinator(config) as coordinator, zenoh.open(zenoh_config("client", connect=[endpoint])) as client:
        writer = coordinator.ingest.workers[1]
        assert writer.name == "ingest-write"
        writer.stall_s = 1.0  # 30 s in service; shortened so the test waits seconds
        release = threading.Event()
        store_batch = coordinator.ingest.store.store_batch

        def hang(episodes: list) -> list:  # a database that stopped answering
            release.wait(30)
            return store_batch(episodes)

        coordinator.ingest.store.store_batch = hang
        replies = client.get(KEYS.episodes("r1"), payload=encode(make_episode("r1")), timeout=20.0)
        wait_for(lambda: not probe(url)[0], 5, "/readyz to say not ready")
        assert any("ingest-write has made no progress" in p for p in probe(url)[1]), probe(url)
        release.set()
        assert decode(Ack, next(iter(replies)).ok.payload.to_bytes()).status is AckStatus.STORED
        wait_for(lambda: probe(url) == (True, []), 5, "/readyz to say ready again")


def test_a_taken_metrics_address_refuses_to_start_unless_it_is_the_default(tmp_path: Path) -> None:
    taken = f"127.0.0.1:{free_port()}"
    common = dict(require_consent=False, data_dir=tmp_path, metrics_listen=taken)
    with Coordinator(CoordinatorConfig(listen=[f"tcp/127.0.0.1:{free_port()}"], **common)) as first:
        assert first.http is not None and probe(first.http.url) == (True, [])
        # The CLI's default address, taken by another coordinator on this host: run without it.
        optional = CoordinatorConfig(
            listen=[f"tcp/127.0.0.1:{free_port()}"], metrics_listen_optional=True, **common
        )
        with Coordinator(optional) as second:
            assert second.http is None and second.problems() == []
        # An address asked for explicitly: refused.
        explicit = Coordinator(CoordinatorConfig(listen=[f"tcp/127.0.0.1:{free_port()}"], **common))
        try:
            explicit.open()
        except OSError as exc:
            assert exc.errno == 98  # EADDRINUSE
        else:
            explicit.close()
            raise AssertionError("a coordinator started on a taken --metrics-listen address")
