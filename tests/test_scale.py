"""Beyond one machine: a mesh of two routers, and two ingest workers sharing one PostgreSQL.

Real `fleet router up`, `fleet coordinator up` and `fleet agent` processes on loopback.
"""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
import sqlalchemy as sa
import zenoh
from support.ports import free_port
from support.processes import Processes
from support.waiting import wait_for

from fleet.protocol import Keys
from fleet.protocol.session import zenoh_config

DRIVER = "support.scripted_robot:make_robot"


def _scalar(url: str, sql: str) -> object:
    engine = sa.create_engine(url)
    try:
        with engine.connect() as c:
            return c.execute(sa.text(sql)).scalar()
    except sa.exc.DBAPIError:  # tables not there yet
        return None
    finally:
        engine.dispose()


def _count(url: str) -> int:
    return _scalar(url, "SELECT COUNT(*) FROM episodes") or 0


def _stored_by_worker(router: str) -> list[bool]:
    """Whether each coordinator process stored something, from their status replies."""
    with zenoh.open(zenoh_config("client", connect=[router])) as s:
        replies = s.get(
            Keys().coordinator_status,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=5.0,
        )
        return [json.loads(r.ok.payload.to_bytes())["stored"] > 0 for r in replies if r.ok is not None]


def _agent(
    procs: Processes, tmp_path: Path, endpoint: str, robot: str, n: int, interval: float
) -> subprocess.Popen:
    return procs.fleet(
        robot,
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
def test_agents_on_a_home_router_reach_a_coordinator_on_the_central_one(
    procs: Processes, tmp_path: Path
) -> None:
    central, home = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    url = f"sqlite:///{tmp_path / 'coord' / 'fleet.db'}"
    procs.fleet("central", "router", "up", "--listen", central)
    procs.fleet("home", "router", "up", "--listen", home, "--connect", central)
    procs.fleet(
        "coordinator",
        "coordinator",
        "up",
        "--no-require-consent",
        "--data-dir",
        str(tmp_path / "coord"),
        "--connect",
        central,
        "--retrain-after",
        "0",
    )
    agents = [_agent(procs, tmp_path, home, f"r{i}", n=50, interval=0.02) for i in range(3)]
    for i, agent in enumerate(agents):
        assert agent.wait(timeout=120) == 0, procs.log_of(f"r{i}")
    assert _count(url) == 150
    assert _scalar(url, "SELECT COUNT(DISTINCT episode_id) FROM episodes") == 150
    # Presence crossed the mesh too.
    wait_for(
        lambda: _scalar(url, "SELECT COUNT(*) FROM robots WHERE last_heartbeat IS NOT NULL") == 3,
        20,
        "heartbeats of all three robots",
    )


@pytest.mark.slow
def test_two_ingest_workers_on_postgresql_one_killed_mid_stream(
    procs: Processes, tmp_path: Path, postgres
) -> None:
    url = postgres.new_database()
    router = f"tcp/127.0.0.1:{free_port()}"
    procs.fleet("router", "router", "up", "--listen", router)
    common = [
        "coordinator",
        "up",
        "--no-require-consent",
        "--db",
        url,
        "--connect",
        router,
        "--retrain-after",
        "0",
        "--schedule",
        "--target-grasps",
        "1000",
    ]
    first = procs.fleet("worker-a", *common, "--data-dir", str(tmp_path / "shared"), "--shard", "0/2")
    wait_for(
        lambda: _scalar(url, "SELECT holder FROM leases WHERE name = 'control'"),
        30,
        "worker A to take the control lease",
    )
    leader = _scalar(url, "SELECT holder FROM leases WHERE name = 'control'")
    second = procs.fleet("worker-b", *common, "--data-dir", str(tmp_path / "shared"), "--shard", "1/2")
    wait_for(lambda: "coordinator up" in procs.log_of("worker-b"), 30, "worker B up")
    n = 200
    agents = [_agent(procs, tmp_path, router, f"r{i}", n=n, interval=0.03) for i in range(3)]
    wait_for(lambda: _count(url) >= 100, 60, "100 episodes stored")
    # Both workers take deliveries: r0 and r2 are worker A's shard, r1 worker B's.
    assert sorted(_stored_by_worker(router)) == [True, True]
    first.send_signal(signal.SIGKILL)
    first.wait()
    assert _count(url) < 3 * n, "the kill came too late to test anything"
    for i, agent in enumerate(agents):
        assert agent.wait(timeout=120) == 0, procs.log_of(f"r{i}")
    assert _count(url) == 3 * n
    assert _scalar(url, "SELECT COUNT(DISTINCT episode_id) FROM episodes") == 3 * n
    # Both workers wrote into the one blob store they share: every row's image is there.
    engine = sa.create_engine(url)
    with engine.connect() as c:
        shas = [row[0] for row in c.execute(sa.text("SELECT image_sha256 FROM episodes"))]
    engine.dispose()
    assert all((tmp_path / "shared" / "blobs" / sha[:2] / sha).exists() for sha in shas)
    # The scheduler's lease moved to the survivor once the dead leader's expired.
    wait_for(
        lambda: _scalar(url, "SELECT holder FROM leases WHERE name = 'control'") not in (None, leader),
        30,
        "the lease to move to worker B",
    )
    assert str(second.pid) in _scalar(url, "SELECT holder FROM leases WHERE name = 'control'")
    assert "took the control lease" in procs.log_of("worker-b")


def test_the_deploy_router_configs_open_a_router() -> None:
    """deploy/zenoh/*.json5 are what zenohd reads; they must be valid Zenoh router configs."""
    deploy = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
    configs = sorted(deploy.glob("*.json5"))
    assert [p.name for p in configs] == ["central-router.json5", "home-router.json5"]
    for path in configs:
        config = zenoh.Config.from_json5(path.read_text())
        assert json.loads(config.get_json("mode")) == "router"
        assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
        port = free_port()
        config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        config.insert_json5("connect/endpoints", "[]")
        with zenoh.open(config) as router:
            assert router.zid()
