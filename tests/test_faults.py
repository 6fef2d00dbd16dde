"""Faults with real processes: a router outage, a coordinator killed during a model promotion, an
agent killed mid-session, a full blob disk. After each, every acknowledged episode is stored
exactly once and the state is consistent.
"""

from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest
from support.ports import free_port
from support.processes import Processes
from support.waiting import wait_for

DRIVER = "support.scripted_robot:make_robot"
# How long the router stays down (the issue asks for 30 s; FLEET_TEST_OUTAGE_S shortens it locally).
OUTAGE_S = float(os.environ.get("FLEET_TEST_OUTAGE_S", "30"))


def _query(db: Path, sql: str) -> list[tuple]:
    if not db.exists():
        return []
    with sqlite3.connect(db, timeout=30) as con:
        try:
            return con.execute(sql).fetchall()
        except sqlite3.OperationalError:  # tables not created yet
            return []


def _count(db: Path, sql: str = "SELECT COUNT(*) FROM episodes") -> int:
    rows = _query(db, sql)
    return rows[0][0] if rows else 0


def _pending(outbox: Path) -> int:
    return _count(outbox, "SELECT COUNT(*) FROM pending")


def _agent(
    procs: Processes, tmp_path: Path, endpoint: str, robot: str, *args: str, name: str | None = None
) -> subprocess.Popen:
    return procs.fleet(
        name or robot,
        "agent",
        "--robot-id",
        robot,
        "--connect",
        endpoint,
        "--driver",
        DRIVER,
        "--outbox",
        str(tmp_path / robot / "outbox.db"),
        *args,
    )


def _exactly_once(db: Path, expected: int) -> None:
    assert _count(db) == expected
    assert _count(db, "SELECT COUNT(DISTINCT episode_id) FROM episodes") == expected


@pytest.mark.slow
def test_router_down_for_a_while_agents_keep_collecting_then_drain(procs: Processes, tmp_path: Path) -> None:
    db = tmp_path / "coord" / "fleet.db"
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = procs.fleet("router-1", "router", "up", "--listen", router_ep)
    procs.fleet(
        "coordinator",
        "coordinator",
        "up",
        "--no-require-consent",
        "--data-dir",
        str(tmp_path / "coord"),
        "--connect",
        router_ep,
    )
    n = 400
    agents = [
        _agent(
            procs,
            tmp_path,
            router_ep,
            f"r{i}",
            "--collect",
            "--max-episodes",
            str(n),
            "--exit-when-done",
            "--grasp-interval",
            "0.05",
        )
        for i in range(2)
    ]
    wait_for(lambda: _count(db) >= 20, 60, "episodes flowing through the router")
    router.send_signal(signal.SIGTERM)
    assert router.wait(timeout=20) == 0
    during = _count(db)
    down_at = time.monotonic()

    def outage_over_with_outboxes_filled() -> bool:
        assert _count(db) == during, "nothing gets through while the router is down"
        waiting = [_pending(tmp_path / f"r{i}" / "outbox.db") for i in range(2)]
        return time.monotonic() - down_at >= OUTAGE_S and min(waiting) > 0

    # The robots keep collecting into their outboxes for the whole outage.
    wait_for(
        outage_over_with_outboxes_filled,
        OUTAGE_S + 30,
        f"a {OUTAGE_S:g} s outage with episodes waiting in both outboxes",
        interval=0.5,
    )
    procs.fleet("router-2", "router", "up", "--listen", router_ep)
    for i, agent in enumerate(agents):
        assert agent.wait(timeout=180) == 0, procs.log_of(f"r{i}")
    _exactly_once(db, 2 * n)
    assert all(_pending(tmp_path / f"r{i}" / "outbox.db") == 0 for i in range(2))


@pytest.mark.slow
def test_agent_killed_mid_session_resumes_it_and_nothing_is_lost(
    procs: Processes, tmp_path: Path, endpoint: str
) -> None:
    db = tmp_path / "coord" / "fleet.db"
    target = 40
    procs.fleet(
        "coordinator",
        "coordinator",
        "up",
        "--no-require-consent",
        "--data-dir",
        str(tmp_path / "coord"),
        "--listen",
        endpoint,
        "--schedule",
        "--target-grasps",
        str(target),
        "--retrain-after",
        "0",
    )
    first = _agent(procs, tmp_path, endpoint, "r1", "--grasp-interval", "0.05", name="r1-first")
    wait_for(
        lambda: _count(db, "SELECT COUNT(*) FROM episodes WHERE session_id IS NOT NULL") >= 10,
        60,
        "10 episodes of a session stored",
    )
    first.send_signal(signal.SIGKILL)
    first.wait()
    [(session_id,)] = _query(db, "SELECT session_id FROM sessions")
    _agent(procs, tmp_path, endpoint, "r1", "--grasp-interval", "0.05", name="r1-second")
    wait_for(
        lambda: (
            _query(db, f"SELECT status, end_reason FROM sessions WHERE session_id = '{session_id}'")
            == [("ended", "target reached")]
        ),
        90,
        "the session to reach its target",
    )
    # The restarted agent carried on with the same session: exactly its target, not one more.
    wait_for(
        lambda: _count(db, f"SELECT COUNT(*) FROM episodes WHERE session_id = '{session_id}'") == target,
        30,
        "the session's episodes stored",
    )
    assert "resuming session " + session_id in procs.log_of("r1-second")
    procs.stop_all()
    stored = _count(db)
    _exactly_once(db, stored)
    assert _count(db, f"SELECT COUNT(*) FROM episodes WHERE session_id = '{session_id}'") == target


@pytest.mark.slow
def test_coordinator_killed_during_a_model_promotion(procs: Processes, tmp_path: Path, endpoint: str) -> None:
    from fleet.coordinator.model_registry import ModelRegistry
    from fleet.store.database import open_engine, session_factory, sqlite_url
    from learner.config import ModelConfig
    from learner.networks import RobustGrasp
    from learner.weights import save

    data = tmp_path / "coord"
    db = data / "fleet.db"
    coordinator = procs.fleet(
        "coordinator-1",
        "coordinator",
        "up",
        "--no-require-consent",
        "--data-dir",
        str(data),
        "--listen",
        endpoint,
        "--retrain-after",
        "0",
    )
    n = 300
    agents = [
        _agent(
            procs,
            tmp_path,
            endpoint,
            f"r{i}",
            "--collect",
            "--max-episodes",
            str(n),
            "--exit-when-done",
            "--grasp-interval",
            "0.05",
        )
        for i in range(2)
    ]
    wait_for(lambda: _count(db) >= 20, 60, "episodes flowing")
    engine = open_engine(sqlite_url(db))
    registry = ModelRegistry(session_factory(engine))
    for version in ("v1", "v2"):
        registry.register(
            save(
                RobustGrasp(ModelConfig(robot_ids=["r0", "r1"])),
                data / "models",
                version,
                metrics={"heldout_logloss": 0.5},
            )
        )
    registry.promote("v1")
    wait_for(
        lambda: _query(db, "SELECT DISTINCT model_version FROM robots") == [("v1",)], 60, "both robots on v1"
    )
    # Promote v2 and kill the coordinator while it is telling the robots.
    subprocess.run(
        procs.command("models", "promote", "v2", "--data-dir", str(data)), check=True, capture_output=True
    )
    wait_for(
        lambda: "that model v2 is available" in " ".join(procs.log_of("coordinator-1").split()),
        30,
        "the coordinator to start telling the robots about v2",
    )
    coordinator.send_signal(signal.SIGKILL)
    coordinator.wait()
    procs.fleet(
        "coordinator-2",
        "coordinator",
        "up",
        "--no-require-consent",
        "--data-dir",
        str(data),
        "--listen",
        endpoint,
        "--retrain-after",
        "0",
    )
    # Each grasp is chosen by the model's planner: with both cores busy (a long experiment beside
    # the suite) that took 0.5 s a grasp, and the last 250 grasps more than 120 s.
    for i, agent in enumerate(agents):
        assert agent.wait(timeout=300) == 0, procs.log_of(f"r{i}")
    # One model promoted, the one the operator chose; both robots run it; nothing lost or doubled.
    assert _query(db, "SELECT version FROM models WHERE status = 'promoted'") == [("v2",)]
    wait_for(
        lambda: _query(db, "SELECT DISTINCT model_version FROM robots") == [("v2",)], 60, "both robots on v2"
    )
    _exactly_once(db, 2 * n)
    engine.dispose()


def _mount_tmpfs(path: Path, size: str) -> None:
    path.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {result.stderr.strip()}")


@pytest.mark.slow
def test_blob_disk_full_gives_a_clear_error_and_loses_nothing(
    procs: Processes, tmp_path: Path, endpoint: str
) -> None:
    data = tmp_path / "coord"
    db = data / "fleet.db"
    blobs = data / "blobs"
    _mount_tmpfs(blobs, "600k")
    try:
        procs.fleet(
            "coordinator",
            "coordinator",
            "up",
            "--no-require-consent",
            "--data-dir",
            str(data),
            "--listen",
            endpoint,
            "--retrain-after",
            "0",
        )
        n = 120
        agents = [
            _agent(
                procs,
                tmp_path,
                endpoint,
                f"r{i}",
                "--collect",
                "--max-episodes",
                str(n),
                "--exit-when-done",
                "--grasp-interval",
                "0.02",
            )
            for i in range(2)
        ]
        wait_for(
            lambda: "the blob disk is full" in " ".join(procs.log_of("coordinator").split()),
            60,
            "the disk to fill",
        )
        # The last bytes of room may still take a small image or two; then nothing more fits.
        counts = [_count(db)]

        def stopped_growing() -> bool:
            counts.append(_count(db))
            return len(counts) >= 3 and counts[-1] == counts[-3]

        wait_for(stopped_growing, 30, "the store to stop growing on the full disk", interval=1.0)
        full = counts[-1]
        assert 0 < full < 2 * n
        assert sum(_pending(tmp_path / f"r{i}" / "outbox.db") for i in range(2)) > 0
        # Every row stored so far names a blob that is really on disk, whole.
        for (sha,) in _query(db, "SELECT image_sha256 FROM episodes"):
            path = blobs / sha[:2] / sha
            assert path.exists() and hashlib.sha256(path.read_bytes()).hexdigest() == sha
        # The operator makes room: the agents' outboxes drain, each episode stored once.
        subprocess.run(["mount", "-o", "remount,size=64m", str(blobs)], check=True)
        for i, agent in enumerate(agents):
            assert agent.wait(timeout=120) == 0, procs.log_of(f"r{i}")
        _exactly_once(db, 2 * n)
        assert not list(blobs.glob("*/.*.tmp")), "no half-written blob is left behind"
    finally:
        procs.stop_all()
        subprocess.run(["umount", "-l", str(blobs)], capture_output=True)
