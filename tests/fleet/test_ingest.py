"""Ingest over real Zenoh on loopback into a real store (SQLite, and PostgreSQL), with in-process agents."""

from __future__ import annotations

import threading
from pathlib import Path

import msgpack
import zenoh
from sqlalchemy import func, select
from support.episodes import make_episode
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Ack, AckStatus, Keys, Refusal, decode, encode
from fleet.protocol.session import zenoh_config
from fleet.store.database import open_engine, session_factory
from fleet.store.queries import fleet_overview
from fleet.store.schema import BatteryReading, EpisodeRow, RobotRow


def _coordinator(tmp_path: Path, endpoint: str, store_url: str) -> Coordinator:
    return Coordinator(
        CoordinatorConfig(
            require_consent=False, data_dir=tmp_path / "coord", db_url=store_url, listen=[endpoint]
        )
    )


def _episode_count(c: Coordinator) -> int:
    with c.db() as db:
        return db.scalar(select(func.count()).select_from(EpisodeRow))


def _run_agents(
    tmp_path: Path, endpoint: str, n_agents: int, per_agent: int, interval_s: float = 0.0
) -> list[Agent]:
    agents = [
        Agent(
            AgentConfig(
                robot_id=f"r{i}",
                connect=[endpoint],
                outbox_path=tmp_path / f"r{i}" / "outbox.db",
                collect=True,
                max_episodes=per_agent,
                exit_when_done=True,
                heartbeat_s=0.2,
                grasp_interval_s=interval_s,
            ),
            ScriptedRobot(f"r{i}", home_id=f"home-{i % 2}", seed=i),
        )
        for i in range(n_agents)
    ]
    stop = threading.Event()
    threads = [threading.Thread(target=a.run, args=(stop,)) for a in agents]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    stop.set()
    assert not any(t.is_alive() for t in threads), "an agent did not finish"
    return agents


def test_several_agents_all_episodes_arrive_once(tmp_path: Path, endpoint: str, store_url: str) -> None:
    with _coordinator(tmp_path, endpoint, store_url) as c:
        agents = _run_agents(tmp_path, endpoint, n_agents=4, per_agent=25)
        assert [a.acknowledged for a in agents] == [25] * 4
        assert _episode_count(c) == 100
        assert c.stats()["stored"] == 100
        with c.db() as db:
            per_robot = dict(
                db.execute(select(EpisodeRow.robot_id, func.count()).group_by(EpisodeRow.robot_id)).all()
            )
            blobs = list(db.scalars(select(EpisodeRow.image_sha256)))
        assert per_robot == {f"r{i}": 25 for i in range(4)}
        assert all(c.blobs.has(sha) for sha in blobs)


def test_heartbeats_and_presence_are_stored(tmp_path: Path, endpoint: str, store_url: str) -> None:
    with _coordinator(tmp_path, endpoint, store_url) as c:
        _run_agents(tmp_path, endpoint, n_agents=2, per_agent=5, interval_s=0.1)

        def robots_offline() -> bool:
            with c.db() as db:
                robots = list(db.scalars(select(RobotRow)))
                return len(robots) == 2 and not any(r.online for r in robots)

        wait_for(robots_offline, 10, "both robots offline after their agents exit")
        with c.db() as db:
            r0 = db.get(RobotRow, "r0")
            assert r0.home_id == "home-0" and r0.battery_base == 1.0 and r0.state == "offline"
            assert db.scalar(select(func.count()).select_from(BatteryReading)) > 0


def _query(session: zenoh.Session, key: str, payload: bytes) -> Ack | str:
    for reply in session.get(key, payload=payload, timeout=5.0):
        if reply.ok is not None:
            return decode(Ack, reply.ok.payload.to_bytes())
        return reply.err.payload.to_string()
    return "no reply"


def test_duplicates_are_acknowledged_and_stored_once(tmp_path: Path, endpoint: str, store_url: str) -> None:
    keys = Keys()
    episode = make_episode("r1")
    with (
        _coordinator(tmp_path, endpoint, store_url) as c,
        zenoh.open(zenoh_config("client", connect=[endpoint])) as s,
    ):
        first = _query(s, keys.episodes("r1"), encode(episode))
        second = _query(s, keys.episodes("r1"), encode(episode))
        assert (first.status, second.status) == (AckStatus.STORED, AckStatus.DUPLICATE)
        assert _episode_count(c) == 1


def test_bad_input_is_refused_with_reason_while_valid_traffic_continues(
    tmp_path: Path, endpoint: str, store_url: str
) -> None:
    keys = Keys()
    good = encode(make_episode("r9"))
    data = msgpack.unpackb(good)
    data["battery"]["base"] = float("nan")
    nan = msgpack.packb(data, use_bin_type=True)
    bad = {
        "not_msgpack": (keys.episodes("r9"), b"\x00\xc1\xc1"),
        "not_finite": (keys.episodes("r9"), nan),
        "robot_mismatch": (keys.episodes("r8"), good),
        "oversized": (keys.episodes("r9"), b"\x00" * (9 * 1024 * 1024)),
    }
    with (
        _coordinator(tmp_path, endpoint, store_url) as c,
        zenoh.open(zenoh_config("client", connect=[endpoint])) as s,
    ):
        collector = threading.Thread(target=_run_agents, args=(tmp_path, endpoint, 2, 30))
        collector.start()
        for reason, (key, payload) in bad.items():
            ack = _query(s, key, payload)
            assert ack.refusal is Refusal(reason) and ack.reason.startswith(f"{reason}: "), ack
        s.put(keys.heartbeat("r9"), b"garbage")
        collector.join(timeout=60)
        assert _query(s, keys.episodes("r9"), good).status is AckStatus.STORED
        assert _episode_count(c) == 61
        wait_for(
            lambda: c.decoder.rejected.snapshot().get("not_msgpack", 0) == 2, 5, "the bad heartbeat counted"
        )
        rejected = c.decoder.rejected.snapshot()
        assert {k: rejected[k] for k in bad} == {
            "not_msgpack": 2,
            "not_finite": 1,
            "robot_mismatch": 1,
            "oversized": 1,
        }
    # The counts outlive the process, for `fleet status`.
    engine = open_engine(store_url)
    overview = fleet_overview(session_factory(engine))
    engine.dispose()
    assert overview.rejections["not_finite"] == 1 and overview.rejections["not_msgpack"] == 2


def test_fleet_status_shows_robots_homes_and_refusals(tmp_path: Path, endpoint: str, store_url: str) -> None:
    import subprocess
    import sys

    with _coordinator(tmp_path, endpoint, store_url):
        _run_agents(tmp_path, endpoint, n_agents=2, per_agent=3)
    out = subprocess.run(
        [sys.executable, "-m", "fleet", "status", "--data-dir", str(tmp_path / "coord"), "--db", store_url],
        capture_output=True,
        text=True,
        env={"COLUMNS": "200", "PATH": ""},
        check=True,
    ).stdout
    assert "r0" in out and "r1" in out and "home-0" in out and "home-1" in out
