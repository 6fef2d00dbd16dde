"""Mutual TLS, access control and signed models, with real TLS sessions on loopback.

A coordinator runs with a fleet CA (robots r1 and r2 registered, viewer "ops" issued); each
client presents its own certificate, so the router knows who it is and what it may touch.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from sqlalchemy import func, select
from support.episodes import make_episode, make_heartbeat
from support.ports import free_port
from support.scripted_robot import ScriptedRobot
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from agent.link import AgentLink
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Ack, AckStatus, Command, CommandKind, Keys, decode, encode
from fleet.protocol.errors import CredentialsError
from fleet.protocol.session import TlsFiles, zenoh_config
from fleet.security.credentials import FleetCA
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.schema import EpisodeRow, Model, RobotRow
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save

KEYS = Keys()


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[tuple[Coordinator, FleetCA, str]]:
    ca = FleetCA(tmp_path / "coord" / "credentials")
    ca.init(["127.0.0.1", "localhost"])
    engine = open_engine(sqlite_url(tmp_path / "coord" / "fleet.db"))
    with session_factory(engine).begin() as db:
        db.add_all([RobotRow(robot_id=r, first_seen=0.0) for r in ("r1", "r2")])
    engine.dispose()
    for robot in ("r1", "r2", "r3"):  # r3 holds a valid certificate but is not registered
        ca.issue("robot", robot)
    ca.issue("viewer", "ops")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = CoordinatorConfig(
        require_consent=False, data_dir=tmp_path / "coord", listen=[endpoint], credentials=ca.root, tick_s=0.2
    )
    with Coordinator(config) as coordinator:
        yield coordinator, ca, endpoint


def _session(ca: FleetCA, kind: str, name: str, endpoint: str) -> zenoh.Session:
    return zenoh.open(
        zenoh_config(
            "client",
            connect=[endpoint],
            tls=TlsFiles.from_bundle(ca.bundle(kind, name)),
            connect_timeout_ms=3000,
        )
    )


def _link(ca: FleetCA, robot: str, endpoint: str, commands: list | None = None) -> AgentLink:
    link = AgentLink(
        robot,
        KEYS,
        [endpoint],
        on_command=(commands.append if commands is not None else lambda c: None),
        tls=TlsFiles.from_bundle(ca.bundle("robot", robot)),
    )
    link.start()
    return link


@contextlib.contextmanager
def _heard_by_the_coordinator(c: Coordinator) -> Iterator[set[str]]:
    """The keys of heartbeats and commands that reach the coordinator's own session (the router's)."""
    heard: set[str] = set()
    subs = [
        c.zenoh.declare_subscriber(KEYS.all_robots(leaf), lambda s: heard.add(str(s.key_expr)))
        for leaf in ("heartbeat", "commands")
    ]
    try:
        yield heard
    finally:
        for sub in subs:
            sub.undeclare()


def _stored(c: Coordinator, robot: str | None = None) -> int:
    with c.db() as db:
        q = select(func.count()).select_from(EpisodeRow)
        return db.scalar(q if robot is None else q.where(EpisodeRow.robot_id == robot))


def test_only_a_robot_with_valid_registered_credentials_gets_in(fleet, tmp_path: Path) -> None:
    c, ca, endpoint = fleet
    good = _link(ca, "r1", endpoint)
    try:
        assert good.wait_connected(10)
        [ack] = good.deliver([encode(make_episode("r1", seed=1))], timeout_s=5)
        assert ack.status is AckStatus.STORED
    finally:
        good.close()
    # A certificate from another CA: the TLS handshake fails, no session opens.
    stranger = FleetCA(tmp_path / "stranger")
    stranger.init(["127.0.0.1"])
    stranger.issue("robot", "r1")
    with pytest.raises(zenoh.ZError):
        zenoh.open(
            zenoh_config(
                "client",
                connect=[endpoint],
                tls=TlsFiles.from_bundle(stranger.bundle("robot", "r1")),
                connect_timeout_ms=2000,
            )
        )
    # No certificate at all, on plain TCP to the TLS port.
    with pytest.raises(zenoh.ZError):
        zenoh.open(
            zenoh_config("client", connect=[endpoint.replace("tls/", "tcp/")], connect_timeout_ms=2000)
        )
    # Our CA, but not in the registry: connected, yet the router lets nothing of it through.
    unregistered = _link(ca, "r3", endpoint)
    try:
        assert unregistered.wait_connected(10)
        [answer] = unregistered.deliver([encode(make_episode("r3", seed=2))], timeout_s=2)
        assert isinstance(answer, str)
    finally:
        unregistered.close()
    assert _stored(c) == 1 and _stored(c, "r3") == 0


def test_a_robot_cannot_act_as_another_nor_read_its_commands(fleet) -> None:
    c, ca, endpoint = fleet
    r2_commands: list[Command] = []
    r2 = _link(ca, "r2", endpoint, r2_commands)
    spied: list[zenoh.Sample] = []
    r1_commands: list[zenoh.Sample] = []
    with _session(ca, "robot", "r1", endpoint) as r1, _heard_by_the_coordinator(c) as heard:
        spy = r1.declare_subscriber(KEYS.commands("r2"), spied.append)
        own = r1.declare_subscriber(KEYS.commands("r1"), r1_commands.append)
        assert r2.wait_connected(10)
        # r1 delivers an episode that claims to be r2's, on r2's key: no one answers, nothing stored.
        replies = list(r1.get(KEYS.episodes("r2"), payload=encode(make_episode("r2", seed=3)), timeout=2.0))
        assert replies == []
        # ...and on its own key, with r2 inside: refused for the mismatch.
        [reply] = list(r1.get(KEYS.episodes("r1"), payload=encode(make_episode("r2", seed=4)), timeout=5.0))
        ack = decode(Ack, reply.ok.payload.to_bytes())
        assert ack.status is AckStatus.REJECTED and ack.reason.startswith("robot_mismatch")
        # A heartbeat in r2's name does not reach the coordinator; r1's own one, sent after it on
        # the same link, does (so the spoof would have arrived first).
        r1.put(KEYS.heartbeat("r2"), encode(make_heartbeat("r2", home_id="spoofed")))
        r1.put(KEYS.heartbeat("r1"), encode(make_heartbeat("r1", home_id="marker")))
        wait_for(lambda: KEYS.heartbeat("r1") in heard, 10, "r1's own heartbeat at the coordinator")
        assert KEYS.heartbeat("r2") not in heard
        # The coordinator's command to r2 reaches r2 and not r1; one to r1, sent after it, reaches r1.
        command = Command(command_id="c1", robot_id="r2", kind=CommandKind.CHARGE, time=time.time())
        wait_for(lambda: (c.send(command), r2_commands)[1], 10, "r2 to receive its command", interval=0.3)
        c.send(Command(command_id="c2", robot_id="r1", kind=CommandKind.CHARGE, time=time.time()))
        wait_for(lambda: r1_commands, 10, "r1 to receive its own command")
        assert spied == []
        spy.undeclare()
        own.undeclare()
    r2.close()
    assert _stored(c, "r2") == 0


def test_a_viewer_reads_and_cannot_publish(fleet) -> None:
    c, ca, endpoint = fleet
    seen: list[str] = []
    with _session(ca, "viewer", "ops", endpoint) as viewer, _heard_by_the_coordinator(c) as heard:
        sub = viewer.declare_subscriber(KEYS.all_robots("stored"), lambda s: seen.append(str(s.key_expr)))
        r1 = _link(ca, "r1", endpoint)
        try:
            assert r1.wait_connected(10)
            wait_for(
                lambda: (
                    r1.deliver([encode(make_episode("r1", seed=int(time.monotonic() * 1000) % 10_000))], 5),
                    seen,
                )[1],
                20,
                "the viewer to see a stored episode",
                interval=0.5,
            )
        finally:
            r1.close()
        before = _stored(c)
        assert (
            list(viewer.get(KEYS.episodes("r1"), payload=encode(make_episode("r1", seed=99)), timeout=2.0))
            == []
        )
        viewer.put(KEYS.heartbeat("r1"), encode(make_heartbeat("r1", home_id="from-viewer")))
        viewer.put(
            KEYS.commands("r2"),
            encode(Command(command_id="x", robot_id="r2", kind=CommandKind.CHARGE, time=0.0)),
        )
        # What it may ask: the coordinator's status. Asked after the puts on the same link, its
        # answer comes once the router has dealt with them.
        [status] = list(viewer.get(KEYS.coordinator_status, timeout=5.0))
        assert status.ok is not None
        assert KEYS.heartbeat("r1") not in heard and KEYS.commands("r2") not in heard
        sub.undeclare()
    assert _stored(c) == before


def test_credentials_refuse_plain_endpoints_and_impostor_names(tmp_path: Path) -> None:
    ca = FleetCA(tmp_path / "cred")
    ca.init([])
    for bad in ("coordinator", "viewer-ops"):
        with pytest.raises(CredentialsError):
            ca.issue("robot", bad)
    with pytest.raises(CredentialsError):
        ca.init([])  # never overwrites a CA
    config = CoordinatorConfig(
        require_consent=False,
        data_dir=tmp_path / "coord",
        listen=[f"tcp/127.0.0.1:{free_port()}"],
        credentials=ca.root,
    )
    with pytest.raises(CredentialsError):
        Coordinator(config).open()


def _register(c: Coordinator, folder: Path, version: str) -> Path:
    manifest = save(
        RobustGrasp(ModelConfig(robot_ids=["r1"])), folder, version, metrics={"heldout_logloss": 0.5}
    )
    c.registry.register(manifest)
    c.registry.promote(version)
    return manifest


def test_a_tampered_model_is_refused_and_the_agent_keeps_its_model(
    fleet, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    c, ca, endpoint = fleet
    stop = threading.Event()
    config = AgentConfig(
        robot_id="r1",
        connect=[endpoint],
        outbox_path=tmp_path / "r1" / "outbox.db",
        heartbeat_s=0.2,
        credentials=ca.bundle("robot", "r1"),
    )
    agent = Agent(config, ScriptedRobot("r1"))
    thread = threading.Thread(target=agent.run, args=(stop,))
    thread.start()
    try:
        _register(c, tmp_path / "models", "v1")
        wait_for(lambda: agent.policy.version == "v1", 60, "the agent on the signed v1")
        # v2 on disk is changed after signing, and its row's hash rewritten to match: the
        # hash check passes, the signature does not.
        manifest = _register(c, tmp_path / "models", "v2")
        weights = next(manifest.parent.glob("v2*.safetensors"))
        data = bytearray(weights.read_bytes())
        data[-1] ^= 0xFF
        weights.write_bytes(bytes(data))
        with c.db.begin() as db:
            db.get(Model, "v2").sha256 = hashlib.sha256(bytes(data)).hexdigest()
        failures = agent.models.failures
        # Refused and done (a model that loaded would be handed over before the fetch ends).
        wait_for(
            lambda: agent.models.failures > failures and not agent.models.busy, 30, "the agent to refuse v2"
        )
        assert agent.policy.version == "v1"
        assert any("v2 refused" in r.getMessage() and "signature" in r.getMessage() for r in caplog.records)
    finally:
        stop.set()
        thread.join(timeout=30)


def test_a_robot_cannot_declare_another_robots_presence(fleet) -> None:
    """Liveliness tokens are filtered like puts (zenoh 1.x): r1's token under r2's key never
    reaches the coordinator, while its own, declared after it on the same link, does."""
    c, ca, endpoint = fleet
    wait_for(lambda: "control" in c.holds, 10, "the control lease")

    def online(robot: str) -> bool:
        with c.db() as db:
            return bool(db.get(RobotRow, robot).online)

    with _session(ca, "robot", "r1", endpoint) as r1:
        spoof = r1.liveliness().declare_token(KEYS.alive("r2"))
        own = r1.liveliness().declare_token(KEYS.alive("r1"))
        wait_for(lambda: online("r1"), 10, "r1's own token at the coordinator")
        assert not online("r2")
        spoof.undeclare()
        own.undeclare()


def test_a_plain_endpoint_with_credentials_is_one_line_of_error(tmp_path: Path) -> None:
    import subprocess
    import sys

    ca = FleetCA(tmp_path / "cred")
    ca.init([])
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "fleet",
            "coordinator",
            "up",
            "--credentials",
            str(ca.root),
            "--data-dir",
            str(tmp_path / "d"),
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (
        result.returncode == 1
        and "every endpoint must be tls/" in result.stderr
        and "Traceback" not in result.stderr
    ), result.stderr


def test_issuing_a_robot_says_what_admits_it(tmp_path: Path) -> None:
    """A new store, a store with no coordinator running, one with a coordinator holding the
    control lease: `fleet credentials robot` says which it is, not always "restart"."""
    import subprocess
    import sys

    from fleet.store.database import open_engine, session_factory, sqlite_url
    from fleet.store.leases import LeaseKeeper

    data = tmp_path / "d"
    FleetCA(data / "credentials").init([])

    def issue(robot_id: str) -> str:
        result = subprocess.run(
            [sys.executable, "-m", "fleet", "credentials", "robot", robot_id, "--data-dir", str(data)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 0, result.stderr
        return result.stdout

    assert "registered in a new store" in issue("r1")
    assert "the coordinator admits it when it starts" in issue("r2")
    engine = open_engine(sqlite_url(data / "fleet.db"))
    lease = LeaseKeeper(session_factory(engine), "control", "a-coordinator", ttl_s=60.0)
    assert lease.acquire()
    assert "restart the running coordinator" in issue("r3")
    lease.release()
    engine.dispose()
