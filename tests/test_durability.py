"""Killing processes: nothing acknowledged is lost, everything ends up stored exactly once.

Real `fleet coordinator up` and `fleet agent` processes on a loopback port, SIGKILLed mid-stream.
"""

from __future__ import annotations

import signal
import sqlite3
from pathlib import Path

import pytest
import sqlalchemy as sa
from support.processes import Processes
from support.waiting import wait_for

DRIVER = "support.scripted_robot:make_robot"


def _count(url: str, sql: str = "SELECT COUNT(*) FROM episodes") -> int:
    """A count in the coordinator's store (SQLite or PostgreSQL); 0 before its tables exist."""
    engine = sa.create_engine(url)
    try:
        with engine.connect() as con:
            return con.execute(sa.text(sql)).scalar()
    except sa.exc.DBAPIError:  # not created yet
        return 0
    finally:
        engine.dispose()


def _outbox(path: Path) -> int:
    if not path.exists():
        return 0
    with sqlite3.connect(path, timeout=30) as con:
        try:
            return con.execute("SELECT COUNT(*) FROM pending").fetchone()[0]
        except sqlite3.OperationalError:
            return 0


def _coordinator(procs: Processes, tmp_path: Path, endpoint: str, name: str, store_url: str):
    return procs.fleet(
        name,
        "coordinator",
        "up",
        "--no-require-consent",
        "--data-dir",
        str(tmp_path / "coord"),
        "--db",
        store_url,
        "--listen",
        endpoint,
    )


def _agent(
    procs: Processes,
    tmp_path: Path,
    endpoint: str,
    robot: str,
    n: int,
    interval: float,
    name: str | None = None,
):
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
        "--collect",
        "--max-episodes",
        str(n),
        "--exit-when-done",
        "--grasp-interval",
        str(interval),
    )


@pytest.mark.slow
def test_coordinator_killed_and_restarted_mid_stream_loses_nothing(
    procs: Processes, tmp_path: Path, endpoint: str, store_url: str
) -> None:
    db = store_url
    coordinator = _coordinator(procs, tmp_path, endpoint, "coordinator-1", store_url)
    agents = [_agent(procs, tmp_path, endpoint, f"r{i}", n=60, interval=0.05) for i in range(3)]
    wait_for(lambda: _count(db) >= 30, 60, "30 episodes stored before the kill")
    coordinator.send_signal(signal.SIGKILL)
    coordinator.wait()
    stored_before_restart = _count(db)
    assert stored_before_restart < 180, "the kill came too late to test anything"
    _coordinator(procs, tmp_path, endpoint, "coordinator-2", store_url)
    for agent in agents:
        assert agent.wait(timeout=90) == 0, procs.log_of("r0")
    assert _count(db) == 180
    assert _count(db, "SELECT COUNT(DISTINCT episode_id) FROM episodes") == 180
    assert all(_outbox(tmp_path / f"r{i}" / "outbox.db") == 0 for i in range(3))


@pytest.mark.slow
def test_agent_killed_with_unacknowledged_episodes_redelivers_on_restart(
    procs: Processes, tmp_path: Path, endpoint: str, store_url: str
) -> None:
    db = store_url
    outbox = tmp_path / "r1" / "outbox.db"
    agent = _agent(
        procs, tmp_path, endpoint, "r1", n=1000, interval=0.01, name="r1-first"
    )  # no coordinator yet
    wait_for(lambda: _outbox(outbox) >= 20, 60, "20 episodes waiting in the outbox")
    agent.send_signal(signal.SIGKILL)
    agent.wait()
    waiting = _outbox(outbox)
    _coordinator(procs, tmp_path, endpoint, "coordinator", store_url)
    # Restarted with nothing more to collect: it only delivers what the first run left behind.
    restarted = _agent(procs, tmp_path, endpoint, "r1", n=0, interval=0.0, name="r1-second")
    assert restarted.wait(timeout=60) == 0, procs.log_of("r1-second")
    assert _count(db) == waiting
    assert _outbox(outbox) == 0


def test_agent_stops_cleanly_on_sigterm_keeping_its_outbox(
    procs: Processes, tmp_path: Path, endpoint: str
) -> None:
    outbox = tmp_path / "r1" / "outbox.db"
    agent = _agent(procs, tmp_path, endpoint, "r1", n=1000, interval=0.01)
    wait_for(lambda: _outbox(outbox) >= 5, 60, "episodes in the outbox")
    agent.send_signal(signal.SIGTERM)
    assert agent.wait(timeout=20) == 0
    assert "left in the outbox" in procs.log_of("r1")
    assert _outbox(outbox) >= 5
